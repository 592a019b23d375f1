//! NGSIM reader: the hand-made text fixture (worked by hand below), the real portal export,
//! and every bad-input case.

use std::path::{Path, PathBuf};

use mmntp_data::{
    read_ngsim, read_ngsim_portal_csv, read_ngsim_text, Carriageway, DataError, DrivingDirection,
    Neighbour, NgsimOptions, Recording, Track, VehicleClass,
};

const FT: f64 = 0.3048;

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/ngsim/us101_small.txt")
}

fn track(recording: &Recording, id: u32) -> &Track {
    recording
        .tracks
        .iter()
        .find(|t| t.id == id)
        .unwrap_or_else(|| panic!("no track {id}"))
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-9
}

// The fixture (us101_small.txt, frames 100-104 unless said otherwise, feet):
//   vehicle 1: lane 2, Local_X 18, Local_Y 100 + 3k, 15 x 6 ft, auto
//   vehicle 2: Local_Y 150 + 3k, Local_X 18, 22, 26, 30, 30, lanes 2, 2, 3, 3, 3
//   vehicle 3: lane 3, Local_X 30, Local_Y 105 + 3k
//   vehicle 4: lane 1, Local_X 6, Local_Y 80 + 3k, 14 x 5.5 ft
//   vehicle 5: lane 7 (on-ramp), Local_X 66, truck
//   vehicle 6: lane 5, frames 100-101 and again 200-201 (a reused id), motorcycle
// Global_X 6451137.641 places it on US-101, so the main lanes are 1-5.

#[test]
fn text_fixture_units_reference_point_and_velocity() {
    let reading = read_ngsim_text(fixture(), &NgsimOptions::default()).unwrap();
    assert_eq!(reading.location.as_deref(), Some("us-101"));
    assert_eq!(reading.main_lanes, (1, 5));
    let rec = &reading.periods[0].recording;
    assert_eq!(rec.frame_rate, 10.0);
    assert_eq!(rec.rows(), 29);
    assert!(rec.upper_lane_markings.is_empty());

    let v1 = track(rec, 1);
    assert_eq!(v1.direction, DrivingDirection::Lower);
    assert_eq!(v1.class, VehicleClass::Car);
    assert!(close(v1.length, 15.0 * FT) && close(v1.width, 6.0 * FT));
    assert_eq!(v1.frame, vec![100, 101, 102, 103, 104]);
    // Front centre (Local_Y 100, Local_X 18) -> upper-left corner: x = (100 - 15) ft,
    // y = (18 - 6/2) ft.
    assert!(close(v1.x[0], 85.0 * FT), "x {}", v1.x[0]);
    assert!(close(v1.y[0], 15.0 * FT), "y {}", v1.y[0]);
    // The box centre is back at the NGSIM lateral position and half a length behind the front.
    let (cx, cy) = v1.centre(0);
    assert!(close(cx, 92.5 * FT) && close(cy, 18.0 * FT));
    // 3 ft per 0.1 s = 30 ft/s = 9.144 m/s, everywhere (ends are one-sided but the motion
    // is linear); no lateral motion, no acceleration.
    for i in 0..5 {
        assert!(close(v1.x_velocity[i], 9.144), "v {}", v1.x_velocity[i]);
        assert!(close(v1.y_velocity[i], 0.0));
        assert!(v1.x_acceleration[i].abs() < 1e-9 && v1.y_acceleration[i].abs() < 1e-9);
    }
}

#[test]
fn lane_two_to_three_is_a_right_lane_change() {
    let reading = read_ngsim_text(fixture(), &NgsimOptions::default()).unwrap();
    let rec = &reading.periods[0].recording;
    let v2 = track(rec, 2);
    // NGSIM lanes 2,2,3,3,3 -> highD ids 3,3,4,4,4 (main lane k -> k + 1).
    assert_eq!(v2.lane_id, vec![3, 3, 4, 4, 4]);
    let before = rec.lane_index(DrivingDirection::Lower, 3).unwrap();
    let after = rec.lane_index(DrivingDirection::Lower, 4).unwrap();
    // On the lower carriageway travel is +x and image y points down, so the driver's right
    // is +y: a larger lane index and a growing y are a move to the right.
    assert!(after > before);
    assert!(v2.y[4] > v2.y[0]);
    // y velocity: 4 ft per frame laterally at frames 101 and 102 (central difference of
    // 18, 22, 26 and of 22, 26, 30) = 40 ft/s = 12.192 m/s.
    assert!(close(v2.y_velocity[1], 40.0 * FT) && close(v2.y_velocity[2], 40.0 * FT));
    // The centre crosses marking 2 (y = 24 ft) between frames 101 (22 ft) and 102 (26 ft), as
    // the lane ids do.
    let marking = rec.lower_lane_markings[2];
    assert!(v2.centre(1).1 <= marking && v2.centre(2).1 > marking);
}

#[test]
fn lane_markings_are_estimated_from_lane_centres() {
    let reading = read_ngsim_text(fixture(), &NgsimOptions::default()).unwrap();
    // Median lateral centres: lane 1 = 6 ft (vehicle 4), lane 2 = median(18 x5, 18, 22) = 18,
    // lane 3 = median(30 x5, 26, 30, 30) = 30, lane 5 = 54 (vehicle 6); lane 4 is empty and
    // comes from the least-squares line 6 + 12 (k - 1) = 42. Markings halfway between centres
    // and half a lane out: 0, 12, 24, 36, 48, 60 ft.
    let expected: Vec<f64> = [0.0, 12.0, 24.0, 36.0, 48.0, 60.0]
        .iter()
        .map(|f| f * FT)
        .collect();
    assert_eq!(reading.periods.len(), 1);
    let got = &reading.periods[0].recording.lower_lane_markings;
    assert_eq!(got.len(), expected.len());
    for (g, e) in got.iter().zip(&expected) {
        assert!(close(*g, *e), "{got:?} vs {expected:?}");
    }
}

#[test]
fn ramp_lanes_map_outside_the_markings() {
    let reading = read_ngsim_text(fixture(), &NgsimOptions::default()).unwrap();
    let rec = &reading.periods[0].recording;
    let v5 = track(rec, 5);
    // Lane 7 (on-ramp) is right of main lane 5 (id 6): the one id outside, 7.
    assert_eq!(v5.lane_id, vec![7; 5]);
    assert_eq!(rec.lane_index(DrivingDirection::Lower, 7), None);
    assert_eq!(v5.class, VehicleClass::Truck);
    // The ramp stays drivable: its rows' median centre is 66 ft, so the road reaches half a
    // 12 ft lane beyond it, 72 ft, past the last marking (60 ft); the left edge stays the
    // first marking.
    let edges = rec.road_edges(DrivingDirection::Lower).unwrap();
    assert!(
        close(edges[0], 0.0) && close(edges[1], 72.0 * FT),
        "{edges:?}"
    );
    // The off-road bounds of the lower carriageway (common frame, right of travel first):
    // lateral = -image y, so (-72 ft, 0).
    let road = Carriageway::new(rec, DrivingDirection::Lower).unwrap();
    let (right, left) = road.bounds();
    assert!(
        close(right, -72.0 * FT) && close(left, 0.0),
        "{:?}",
        road.bounds()
    );
    assert!(close(road.markings[0], -60.0 * FT));
}

#[test]
fn reused_vehicle_id_is_split_into_two_tracks() {
    let reading = read_ngsim_text(fixture(), &NgsimOptions::default()).unwrap();
    let rec = &reading.periods[0].recording;
    // Vehicles 1..6, vehicle 6 twice: 7 tracks; the second range gets 7 = max id + 1.
    assert_eq!(rec.tracks.len(), 7);
    let first = track(rec, 6);
    let second = track(rec, 7);
    assert_eq!(first.frame, vec![100, 101]);
    assert_eq!(second.frame, vec![200, 201]);
    let k = rec.tracks.iter().position(|t| t.id == 7).unwrap();
    assert_eq!(reading.periods[0].vehicle_ids[k], 6);
    assert_eq!(second.class, VehicleClass::Motorcycle);
}

#[test]
fn neighbours_are_recomputed_geometrically() {
    let reading = read_ngsim_text(fixture(), &NgsimOptions::default()).unwrap();
    let rec = &reading.periods[0].recording;
    // Frame 100, boxes along the road (ft): v1 [85, 100] lane 2, v2 [135, 150] lane 2,
    // v3 [90, 105] lane 3, v4 [66, 80] lane 1.
    let n1 = track(rec, 1).neighbours[0];
    assert_eq!(n1[Neighbour::Preceding as usize], 2);
    assert_eq!(n1[Neighbour::Following as usize], 0);
    // Lane 1 is the driver's left of lane 2; v4 lies wholly behind.
    assert_eq!(n1[Neighbour::LeftFollowing as usize], 4);
    assert_eq!(n1[Neighbour::LeftAlongside as usize], 0);
    // v3 overlaps v1 on the right.
    assert_eq!(n1[Neighbour::RightAlongside as usize], 3);
    assert_eq!(n1[Neighbour::RightPreceding as usize], 0);
    let n3 = track(rec, 3).neighbours[0];
    assert_eq!(n3[Neighbour::LeftAlongside as usize], 1);
    assert_eq!(n3[Neighbour::LeftPreceding as usize], 2);
    let n4 = track(rec, 4).neighbours[0];
    // Nearest vehicle ahead on the right (lane 2): v1 (centre 92.5) before v2 (142.5).
    assert_eq!(n4[Neighbour::RightPreceding as usize], 1);
    assert_eq!(n4[Neighbour::Preceding as usize], 0);
    // Frame 103: v2 is in lane 3 ahead of v3, so it is v3's preceding and v1 has none.
    let n1 = track(rec, 1).neighbours[3];
    assert_eq!(n1[Neighbour::Preceding as usize], 0);
    assert_eq!(n1[Neighbour::RightPreceding as usize], 2);
    assert_eq!(
        track(rec, 3).neighbours[3][Neighbour::Preceding as usize],
        2
    );
}

#[test]
fn read_ngsim_detects_the_layout() {
    let a = read_ngsim(fixture(), &NgsimOptions::default()).unwrap();
    let b = read_ngsim_text(fixture(), &NgsimOptions::default()).unwrap();
    assert_eq!(a.periods[0].recording, b.periods[0].recording);
    // A whitespace header line (as some mirrors write) is skipped; rows keep their numbers.
    let dir = tempfile::tempdir().unwrap();
    let text = format!(
        "{}\n{}",
        mmntp_data::ngsim::TEXT_COLUMNS.join(" "),
        std::fs::read_to_string(fixture()).unwrap()
    );
    let p = write(&dir, "headed.txt", &text);
    let c = read_ngsim(&p, &NgsimOptions::default()).unwrap();
    assert_eq!(c.periods[0].recording.tracks, a.periods[0].recording.tracks);
    let broken = text.replacen(" 15.0 ", " x ", 1);
    let p = write(&dir, "headed_bad.txt", &broken);
    assert!(matches!(read_ngsim(&p, &NgsimOptions::default()),
        Err(DataError::InvalidNumber { row: 2, ref column, .. }) if column == "v_Length"));
}

// ---------------------------------------------------------------- real data

fn real(rel: &str) -> Option<PathBuf> {
    let base = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data"));
    if !base.is_dir() {
        mmntp_io::report_skip(&format!("{} is absent", base.display()));
        return None;
    }
    Some(base.join(rel))
}

#[test]
fn real_peachtree_portal_export() {
    let Some(path) =
        real("real/ngsim_portal_export_sample/ngsim_peachtree_portal_export_first5000.csv")
    else {
        return;
    };
    let reading = read_ngsim(&path, &NgsimOptions::default()).unwrap();
    assert_eq!(reading.location.as_deref(), Some("peachtree"));
    // README: 5000 rows, 162 distinct Vehicle_IDs, rows unsorted. The export mixes two
    // recording periods whose ids and frames overlap (vehicle 70 is in frame 397 at rows 188
    // and 1167); `Global_Time - 100 Frame_ID` separates them (checked with awk: origins
    // 1163018600 with 4017 rows / 104 vehicles and 1163030300 with 983 rows / 61 vehicles).
    assert_eq!(reading.periods.len(), 2);
    let rows: Vec<usize> = reading.periods.iter().map(|p| p.recording.rows()).collect();
    assert_eq!(rows, vec![4017, 983]);
    let per_period: Vec<usize> = reading
        .periods
        .iter()
        .map(|p| {
            let mut v = p.vehicle_ids.clone();
            v.sort_unstable();
            v.dedup();
            v.len()
        })
        .collect();
    assert_eq!(per_period, vec![104, 61]);
    let mut vehicles: Vec<u32> = reading
        .periods
        .iter()
        .flat_map(|p| p.vehicle_ids.iter().copied())
        .collect();
    vehicles.sort_unstable();
    vehicles.dedup();
    assert_eq!(vehicles.len(), 162);
    // Its first frame is 225 (awk), so it starts at Global_Time 1163018600 + 22500.
    assert_eq!(reading.periods[0].start_time_ms, 1163018600 + 100 * 225);
    for period in &reading.periods {
        let rec = &period.recording;
        // Every track came out sorted and gap-free, and ids are unique and non-zero.
        let mut ids: Vec<u32> = rec.tracks.iter().map(|t| t.id).collect();
        ids.sort_unstable();
        ids.dedup();
        assert_eq!(ids.len(), rec.tracks.len());
        assert!(!ids.contains(&0));
        for t in &rec.tracks {
            assert!(t.frame.windows(2).all(|w| w[1] == w[0] + 1));
        }
    }
    // Lane_ID in {1, 2, 11}: main lanes 1-2 (contiguous from 1), lane 11 outside (id 4).
    assert_eq!(reading.main_lanes, (1, 2));
    let lanes: std::collections::BTreeSet<i32> = reading
        .periods
        .iter()
        .flat_map(|p| {
            p.recording
                .tracks
                .iter()
                .flat_map(|t| t.lane_id.iter().copied())
        })
        .collect();
    assert_eq!(lanes.into_iter().collect::<Vec<_>>(), vec![2, 3, 4]);
    // The first row of the file: vehicle 352, frame 3380, Local_X -5.359, Local_Y 0.0,
    // 15.0 x 6.5 ft (period 1: Global_Time 1163368300 - 338000 = 1163030300).
    let period = &reading.periods[1];
    let rec = &period.recording;
    let k = (0..rec.tracks.len())
        .find(|&k| period.vehicle_ids[k] == 352 && rec.tracks[k].row_of(3380).is_some())
        .unwrap();
    let t = &rec.tracks[k];
    let i = t.row_of(3380).unwrap();
    assert!(close(t.x[i], (0.0 - 15.0) * FT));
    assert!(close(t.y[i], (-5.359 - 3.25) * FT));
    let same = read_ngsim_portal_csv(
        &path,
        &NgsimOptions {
            location: Some("PEACHTREE".into()),
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(same.periods[1].recording, reading.periods[1].recording);
}

// ---------------------------------------------------------------- bad input

const HEADER: &str = "Vehicle_ID,Frame_ID,Total_Frames,Global_Time,Local_X,Local_Y,Global_X,Global_Y,v_length,v_Width,v_Class,v_Vel,v_Acc,Lane_ID,O_Zone,D_Zone,Int_ID,Section_ID,Direction,Movement,Preceding,Following,Space_Headway,Time_Headway,Location";

fn portal_row(vehicle: u32, frame: i64, local_x: &str, location: &str) -> String {
    format!("{vehicle},{frame},10,1118846979700,{local_x},100.0,6451137.6,1873344.9,15.0,6.0,2,30.0,0.0,2,,,,,,,0,0,0.0,0.0,{location}")
}

fn write(dir: &tempfile::TempDir, name: &str, text: &str) -> PathBuf {
    let p = dir.path().join(name);
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn several_locations_need_a_choice() {
    let dir = tempfile::tempdir().unwrap();
    let text = [
        HEADER.to_string(),
        portal_row(1, 10, "18.0", "us-101"),
        portal_row(1, 11, "18.0", "us-101"),
        portal_row(1, 10, "18.0", "i-80"),
        portal_row(2, 10, "30.0", "i-80"),
    ]
    .join("\n");
    let p = write(&dir, "two.csv", &text);
    match read_ngsim(&p, &NgsimOptions::default()) {
        Err(DataError::Location {
            requested: None,
            present,
            path,
        }) => {
            assert_eq!(present, vec!["i-80".to_string(), "us-101".to_string()]);
            assert_eq!(path, p);
        }
        other => panic!("{other:?}"),
    }
    let i80 = read_ngsim(
        &p,
        &NgsimOptions {
            location: Some("i-80".into()),
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(i80.periods[0].recording.rows(), 2);
    assert_eq!(i80.main_lanes, (1, 6));
    // The same vehicle id 1 in another location is not a duplicate.
    let us = read_ngsim(
        &p,
        &NgsimOptions {
            location: Some("us-101".into()),
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(us.periods[0].recording.rows(), 2);
    let err = read_ngsim(
        &p,
        &NgsimOptions {
            location: Some("lankershim".into()),
            ..Default::default()
        },
    )
    .unwrap_err();
    assert!(
        matches!(
            err,
            DataError::Location {
                requested: Some(_),
                ..
            }
        ),
        "{err}"
    );
    assert!(err.to_string().contains("i-80, us-101"), "{err}");
}

#[test]
fn bad_cells_name_file_row_and_column() {
    let dir = tempfile::tempdir().unwrap();
    for (bad, expected) in [
        ("NaN", "finite number"),
        ("inf", "finite number"),
        ("abc", "finite number"),
        ("", "finite number"),
    ] {
        let text = [
            HEADER.to_string(),
            portal_row(1, 10, "18.0", "us-101"),
            portal_row(1, 11, bad, "us-101"),
        ]
        .join("\n");
        let p = write(&dir, "bad.csv", &text);
        match read_ngsim(&p, &NgsimOptions::default()) {
            Err(DataError::InvalidNumber {
                path,
                row,
                column,
                expected: e,
                ..
            }) => {
                assert_eq!(
                    (path, row, column.as_str(), e),
                    (p.clone(), 3, "Local_X", expected)
                );
            }
            other => panic!("{bad}: {other:?}"),
        }
    }
    // A fractional vehicle id.
    let text = [
        HEADER.to_string(),
        portal_row(1, 10, "18.0", "us-101").replacen("1,", "1.5,", 1),
    ]
    .join("\n");
    let p = write(&dir, "id.csv", &text);
    assert!(matches!(read_ngsim(&p, &NgsimOptions::default()),
        Err(DataError::InvalidNumber { row: 2, ref column, .. }) if column == "Vehicle_ID"));
}

#[test]
fn missing_column_truncated_row_empty_and_duplicate() {
    let dir = tempfile::tempdir().unwrap();
    let no_lane = HEADER.replace("Lane_ID", "Lane");
    let p = write(
        &dir,
        "a.csv",
        &[no_lane, portal_row(1, 10, "1", "us-101")].join("\n"),
    );
    assert!(matches!(read_ngsim(&p, &NgsimOptions::default()),
        Err(DataError::MissingColumn { ref column, .. }) if column == "Lane_ID"));

    let p = write(
        &dir,
        "b.csv",
        &[
            HEADER.to_string(),
            portal_row(1, 10, "1", "us-101"),
            "1,11,10,5".to_string(),
        ]
        .join("\n"),
    );
    assert!(matches!(
        read_ngsim(&p, &NgsimOptions::default()),
        Err(DataError::TruncatedRow {
            row: 3,
            found: 4,
            ..
        })
    ));

    let p = write(&dir, "c.csv", HEADER);
    assert!(matches!(
        read_ngsim(&p, &NgsimOptions::default()),
        Err(DataError::Empty { .. })
    ));
    let p = write(&dir, "d.txt", "");
    assert!(matches!(
        read_ngsim(&p, &NgsimOptions::default()),
        Err(DataError::Empty { .. })
    ));
    let p = write(&dir, "d2.txt", "\n  \n");
    assert!(matches!(
        read_ngsim_text(&p, &NgsimOptions::default()),
        Err(DataError::Empty { .. })
    ));

    // Vehicle 1 twice in frame 10, at rows 2 and 4 (rows unsorted in between).
    let p = write(
        &dir,
        "e.csv",
        &[
            HEADER.to_string(),
            portal_row(1, 10, "1", "us-101"),
            portal_row(2, 10, "1", "us-101"),
            portal_row(1, 10, "2", "us-101"),
        ]
        .join("\n"),
    );
    match read_ngsim(&p, &NgsimOptions::default()) {
        Err(DataError::DuplicateFrame {
            row,
            first_row,
            vehicle,
            frame,
            ..
        }) => {
            assert_eq!((row, first_row, vehicle, frame), (4, 2, 1, 10));
        }
        other => panic!("{other:?}"),
    }

    let p = dir.path().join("absent.txt");
    assert!(matches!(
        read_ngsim(&p, &NgsimOptions::default()),
        Err(DataError::Io { .. })
    ));
}

#[test]
fn text_layout_is_positional() {
    let dir = tempfile::tempdir().unwrap();
    let good = std::fs::read_to_string(fixture()).unwrap();
    let mut lines: Vec<String> = good.lines().map(str::to_string).collect();
    // Drop the last column of line 4.
    let cut: Vec<&str> = lines[3].split_whitespace().collect();
    lines[3] = cut[..17].join(" ");
    let p = write(&dir, "short.txt", &lines.join("\n"));
    let err = read_ngsim_text(&p, &NgsimOptions::default()).unwrap_err();
    assert!(
        matches!(
            err,
            DataError::TruncatedRow {
                row: 4,
                expected: 18,
                found: 17,
                positional: true,
                ..
            }
        ),
        "{err:?}"
    );
    assert!(err.to_string().contains("positional"), "{err}");

    // Column 6 (Local_Y) of line 2 unreadable.
    let mut lines: Vec<String> = good.lines().map(str::to_string).collect();
    let mut cells: Vec<&str> = lines[1].split_whitespace().collect();
    cells[5] = "1.2.3";
    lines[1] = cells.join(" ");
    let p = write(&dir, "bad.txt", &lines.join("\n"));
    assert!(matches!(read_ngsim_text(&p, &NgsimOptions::default()),
        Err(DataError::InvalidNumber { row: 2, ref column, .. }) if column == "Local_Y"));

    // A zero vehicle length.
    let mut lines: Vec<String> = good.lines().map(str::to_string).collect();
    let mut cells: Vec<&str> = lines[0].split_whitespace().collect();
    cells[8] = "0.0";
    lines[0] = cells.join(" ");
    let p = write(&dir, "zero.txt", &lines.join("\n"));
    assert!(matches!(read_ngsim_text(&p, &NgsimOptions::default()),
        Err(DataError::InvalidValue { row: 1, ref column, .. }) if column == "v_Length"));
}

/// Files above the 4 MiB parsing chunk are split at line ends and parsed in parallel: row
/// numbers in errors and the row count must not notice.
#[test]
fn large_files_keep_row_numbers_across_parsing_chunks() {
    let dir = tempfile::tempdir().unwrap();
    // 60 000 rows of about 130 bytes: two chunks or more in both layouts.
    let rows = 60_000;
    let mut text = String::new();
    let mut csv = String::from(HEADER);
    for i in 0..rows {
        let vehicle = i / 500 + 1;
        let frame = vehicle * 5 + i % 500;
        let local_y = 20.0 + 4.5 * (i % 500) as f64;
        let time = 1118846979700u64 + 100 * frame as u64;
        let lane = vehicle % 5 + 1;
        text += &format!("{vehicle:5} {frame:6} 500 {time} {:8.3} {local_y:9.3} 6451137.641 1873344.962 15.0 6.0 2 45.00 0.00 {lane} 0 0 0.00 0.00\n", 6.0 + 12.0 * (lane - 1) as f64);
        csv += &format!("\n{vehicle},{frame},500,{time},{},{local_y},6451137.6,1873344.9,15.0,6.0,2,45.0,0.0,{lane},,,,,,,0,0,0.0,0.0,us-101", 6.0 + 12.0 * (lane - 1) as f64);
    }
    assert!(text.len() > 5 << 20 && csv.len() > 5 << 20);
    let t = write(&dir, "big.txt", &text);
    let c = write(&dir, "big.csv", &csv);
    let a = read_ngsim_text(&t, &NgsimOptions::default()).unwrap();
    let b = read_ngsim_portal_csv(&c, &NgsimOptions::default()).unwrap();
    assert_eq!(a.periods[0].recording.rows(), rows as usize);
    assert_eq!(b.periods[0].recording.rows(), rows as usize);
    assert_eq!(a.periods[0].recording.tracks.len(), 120);

    // Break line 55 001 of the text file (a later chunk) and data row 55 001 of the CSV
    // (line 55 002, after the header).
    let mut lines: Vec<&str> = text.lines().collect();
    let bad = lines[55_000].replacen(" 15.0 ", " x15 ", 1);
    lines[55_000] = &bad;
    let t = write(&dir, "bad.txt", &lines.join("\n"));
    match read_ngsim_text(&t, &NgsimOptions::default()) {
        Err(DataError::InvalidNumber { row, column, .. }) => {
            assert_eq!((row, column.as_str()), (55_001, "v_Length"))
        }
        other => panic!("{other:?}"),
    }
    let mut lines: Vec<&str> = csv.lines().collect();
    let bad = lines[55_001].replacen(",15.0,", ",x15,", 1);
    lines[55_001] = &bad;
    let c = write(&dir, "bad.csv", &lines.join("\n"));
    match read_ngsim_portal_csv(&c, &NgsimOptions::default()) {
        Err(DataError::InvalidNumber { row, column, .. }) => {
            assert_eq!((row, column.as_str()), (55_002, "v_length"))
        }
        other => panic!("{other:?}"),
    }
}
