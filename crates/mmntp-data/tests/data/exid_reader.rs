//! exiD reader on a hand-made recording and Lanelet2 map (`tests/fixtures/exid/`, made by
//! `make_fixture.py` there; no exiD data is shipped).
//!
//! The fixture road, in the local frame (UTM minus 352000 / 5651000, y up): a straight
//! motorway heading 30 degrees left of east, points `P(s, d) = (10, 20) + s t + d n` with
//! `t = (cos 30, sin 30)`, `n = (-sin 30, cos 30)`:
//! - lanelets 100 (s 0-50) and 110 (s 50-100): d from 0 (left bound) to -3.5;
//! - lanelet 101 (s 0-100): d from -3.5 to -7 (its ways stored backwards);
//! - lanelet 200: the opposite carriageway, d from 5 to 8.5, driven towards -s.
//!
//! Tracks (frames 0-4, 25 Hz, 25 m/s = 1 m per frame):
//! - trackId 0: lanelet 100, d = -1.75, s = 20 + k, 4.5 x 1.8 m car; leadId 3,
//!   rightAlongsideId 1, every other neighbour -1;
//! - trackId 1: lanelet 101, d = -5.25, s = 21 + k, 12 x 2.5 m truck; leftAlongsideId 0;
//! - trackId 2: lanelet 200, d = 6.75, s = 60 - k, van;
//! - trackId 3: d = -1.75, s = 48 + k: lanelet 100, then "100;110" at s = 50, then 110.

use std::path::{Path, PathBuf};

use mmntp_data::{
    read_exid, read_exid_files, DataError, DrivingDirection, ExidNeighbours, ExidOptions,
    ExidReference, Neighbour, VehicleClass,
};

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/exid")
}

fn with_map() -> ExidOptions {
    ExidOptions {
        map: Some(fixtures().join("tiny_map.osm")),
        ..Default::default()
    }
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() < tol
}

// 4-decimal CSV positions and 11-decimal map coordinates: agreement to 1 mm.
const MM: f64 = 1e-3;

#[test]
fn positions_map_to_the_road_frame() {
    let reading = read_exid(fixtures(), "01", &with_map()).unwrap();
    let rec = &reading.recording;
    assert_eq!(rec.name, "01");
    assert_eq!(rec.frame_rate, 25.0);
    // Lanelet 100 has the most rows (5 + 2), and 110 continues it.
    assert_eq!(
        reading.reference,
        ExidReference::MapLanelets(vec![100, 110])
    );
    assert_eq!(reading.lower_lanes, vec![vec![100, 110], vec![101]]);
    assert_eq!(reading.upper_lanes, vec![vec![200]]);
    // Marking d values: upper 8.5, 5; lower 0, -3.5, -7. Image y = 8.5 - d.
    for (got, want) in [
        (&rec.upper_lane_markings, vec![0.0, 3.5]),
        (&rec.lower_lane_markings, vec![8.5, 12.0, 15.5]),
    ] {
        assert_eq!(got.len(), want.len());
        for (g, w) in got.iter().zip(&want) {
            assert!(close(*g, *w, MM), "{got:?} vs {want:?}");
        }
    }
    assert_eq!(reading.track_ids, vec![0, 1, 2, 3]);
    let ids: Vec<u32> = rec.tracks.iter().map(|t| t.id).collect();
    assert_eq!(ids, vec![1, 2, 3, 4]);

    let car = &rec.tracks[0];
    assert_eq!(car.direction, DrivingDirection::Lower);
    assert_eq!(car.class, VehicleClass::Car);
    assert!(close(car.length, 4.5, 1e-12) && close(car.width, 1.8, 1e-12));
    for k in 0..5 {
        // Centre (s, d) = (20 + k, -1.75): corner x = s - 4.5/2, y = 8.5 + 1.75 - 1.8/2.
        assert!(
            close(car.x[k], 20.0 + k as f64 - 2.25, MM),
            "x {}",
            car.x[k]
        );
        assert!(close(car.y[k], 9.35, MM), "y {}", car.y[k]);
        // 25 m/s along the road, none across.
        assert!(close(car.x_velocity[k], 25.0, MM) && close(car.y_velocity[k], 0.0, MM));
    }
    // Upper carriageway (lane id 2) ids, then the lower one from 2 + 2 markings = 4.
    assert_eq!(car.lane_id, vec![4; 5]);
    assert_eq!(rec.tracks[1].lane_id, vec![5; 5]);
    assert_eq!(rec.tracks[1].class, VehicleClass::Truck);

    let van = &rec.tracks[2];
    assert_eq!(van.direction, DrivingDirection::Upper);
    assert_eq!(van.class, VehicleClass::Car);
    assert_eq!(van.lane_id, vec![2; 5]);
    // Centre y = 8.5 - 6.75 = 1.75, moving towards -x.
    assert!(close(van.y[0] + van.width / 2.0, 1.75, MM));
    assert!(close(van.x_velocity[0], -25.0, MM));
    // Passing from lanelet 100 to 110 is no lane change.
    assert_eq!(rec.tracks[3].lane_id, vec![4; 5]);
    assert_eq!(rec.lane_index(DrivingDirection::Lower, 4), Some(0));
    assert_eq!(rec.lane_index(DrivingDirection::Upper, 2), Some(0));
}

#[test]
fn neighbours_from_the_file_remap_ids_and_minus_one() {
    let reading = read_exid(fixtures(), "01", &with_map()).unwrap();
    let rec = &reading.recording;
    let n = rec.tracks[0].neighbours[0];
    // leadId 3 -> 4, rightAlongsideId 1 -> 2, every -1 -> 0.
    let mut want = [0u32; 8];
    want[Neighbour::Preceding as usize] = 4;
    want[Neighbour::RightAlongside as usize] = 2;
    assert_eq!(n, want);
    assert_eq!(
        rec.tracks[1].neighbours[0][Neighbour::LeftAlongside as usize],
        1
    );
    assert_eq!(rec.tracks[2].neighbours[0], [0; 8]);
}

#[test]
fn geometric_neighbours_agree_with_the_file_here() {
    let options = ExidOptions {
        neighbours: ExidNeighbours::Geometric,
        ..with_map()
    };
    let reading = read_exid(fixtures(), "01", &options).unwrap();
    let rec = &reading.recording;
    // Frame 0: track 1 (s 20) and 4 (s 48) share the left lower lane; track 2's 12 m box
    // (s 15-27) overlaps track 1's (17.75-22.25) on its right.
    let n = rec.tracks[0].neighbours[0];
    assert_eq!(n[Neighbour::Preceding as usize], 4);
    assert_eq!(n[Neighbour::RightAlongside as usize], 2);
    assert_eq!(n[Neighbour::LeftAlongside as usize], 0);
    assert_eq!(
        rec.tracks[3].neighbours[0][Neighbour::Following as usize],
        1
    );
    // Track 2's right front: track 4 is wholly ahead of its box.
    assert_eq!(
        rec.tracks[1].neighbours[0][Neighbour::LeftPreceding as usize],
        4
    );
    // The upper carriageway's only vehicle has no neighbours.
    assert_eq!(rec.tracks[2].neighbours[0], [0; 8]);
}

#[test]
fn without_a_map_the_principal_axis_approximates_the_road() {
    let reading = read_exid(fixtures(), "01", &ExidOptions::default()).unwrap();
    assert!(matches!(
        reading.reference,
        ExidReference::PrincipalAxis { .. }
    ));
    let rec = &reading.recording;
    // Every velocity is along +-t, so the dominant axis of motion is the road direction
    // (30 degrees); the line passes through the centroid of the centres instead of the
    // map's left bound, so d is shifted by a constant and image y with it.
    if let ExidReference::PrincipalAxis { direction, .. } = reading.reference {
        let angle = direction.1.atan2(direction.0).to_degrees();
        assert!((angle - 30.0).abs() < 1e-3, "axis {angle}");
    }
    let dirs: Vec<DrivingDirection> = rec.tracks.iter().map(|t| t.direction).collect();
    use DrivingDirection::{Lower, Upper};
    assert_eq!(dirs, vec![Lower, Lower, Upper, Lower]);
    assert_eq!(reading.lower_lanes, vec![vec![100, 110], vec![101]]);
    assert_eq!(rec.tracks[0].lane_id[0], 4);
    assert_eq!(rec.tracks[1].lane_id[0], 5);
    // Lane centres from the rows (median d), edges half the 3.5 m laneWidth out.
    let m = &rec.lower_lane_markings;
    assert_eq!(m.len(), 3);
    assert!(
        close(m[1] - m[0], 3.5, 0.5) && close(m[2] - m[1], 3.5, 0.5),
        "{m:?}"
    );
    // Rearmost box edge at x = 0.
    let min_x = rec
        .tracks
        .iter()
        .flat_map(|t| t.x.iter().copied())
        .fold(f64::INFINITY, f64::min);
    assert!(close(min_x, 0.0, 1e-9));
}

// ---------------------------------------------------------------- bad input

fn copy_fixture(dir: &tempfile::TempDir) -> PathBuf {
    for f in [
        "01_tracks.csv",
        "01_tracksMeta.csv",
        "01_recordingMeta.csv",
        "tiny_map.osm",
    ] {
        std::fs::copy(fixtures().join(f), dir.path().join(f)).unwrap();
    }
    dir.path().to_path_buf()
}

fn edit(path: &Path, f: impl FnOnce(&mut Vec<String>)) {
    let mut lines: Vec<String> = std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(str::to_string)
        .collect();
    f(&mut lines);
    std::fs::write(path, lines.join("\n") + "\n").unwrap();
}

fn set_cell(line: &str, column: usize, value: &str) -> String {
    let mut cells: Vec<&str> = line.split(',').collect();
    cells[column] = value;
    cells.join(",")
}

#[test]
fn bad_tracks_name_file_row_and_column() {
    let dir = tempfile::tempdir().unwrap();
    let root = copy_fixture(&dir);
    let tracks = root.join("01_tracks.csv");
    // xCenter (column 5, index 4) of row 3 is NaN.
    edit(&tracks, |l| l[2] = set_cell(&l[2], 4, "NaN"));
    match read_exid(&root, "01", &with_map_in(&root)) {
        Err(DataError::InvalidNumber {
            path, row, column, ..
        }) => {
            assert_eq!((path, row, column.as_str()), (tracks.clone(), 3, "xCenter"));
        }
        other => panic!("{other:?}"),
    }

    let root = copy_fixture(&dir);
    edit(&tracks, |l| l[0] = l[0].replace("laneletId", "lanelet"));
    assert!(matches!(read_exid(&root, "01", &ExidOptions::default()),
        Err(DataError::MissingColumn { ref column, .. }) if column == "laneletId"));

    let root = copy_fixture(&dir);
    edit(&tracks, |l| {
        l[4] = l[4].split(',').take(10).collect::<Vec<_>>().join(",")
    });
    assert!(matches!(
        read_exid(&root, "01", &ExidOptions::default()),
        Err(DataError::TruncatedRow {
            row: 5,
            found: 10,
            expected: 39,
            ..
        })
    ));

    // Row 6 repeats row 2 (track 0, frame 0).
    let root = copy_fixture(&dir);
    edit(&tracks, |l| {
        let dup = l[1].clone();
        l.insert(5, dup);
    });
    match read_exid(&root, "01", &ExidOptions::default()) {
        Err(DataError::DuplicateFrame {
            row,
            first_row,
            vehicle,
            frame,
            ..
        }) => {
            assert_eq!((row, first_row, vehicle, frame), (6, 2, 0, 0));
        }
        other => panic!("{other:?}"),
    }

    // A track missing from tracksMeta.
    let root = copy_fixture(&dir);
    edit(&tracks, |l| l[1] = set_cell(&l[1], 1, "9"));
    assert!(matches!(read_exid(&root, "01", &ExidOptions::default()),
        Err(DataError::InvalidValue { row: 2, ref column, .. }) if column == "trackId"));

    // leadId (column 29, index 28) naming a track that does not exist.
    let root = copy_fixture(&dir);
    edit(&tracks, |l| l[1] = set_cell(&l[1], 28, "42"));
    assert!(matches!(read_exid(&root, "01", &ExidOptions::default()),
        Err(DataError::InvalidValue { row: 2, ref column, .. }) if column == "leadId"));

    // Header only.
    let root = copy_fixture(&dir);
    edit(&tracks, |l| l.truncate(1));
    assert!(matches!(
        read_exid(&root, "01", &ExidOptions::default()),
        Err(DataError::Empty { .. })
    ));
    std::fs::write(&tracks, "").unwrap();
    assert!(matches!(
        read_exid(&root, "01", &ExidOptions::default()),
        Err(DataError::Empty { .. })
    ));
}

fn with_map_in(root: &Path) -> ExidOptions {
    ExidOptions {
        map: Some(root.join("tiny_map.osm")),
        ..Default::default()
    }
}

#[test]
fn bad_meta_and_map() {
    let dir = tempfile::tempdir().unwrap();
    let root = copy_fixture(&dir);
    let meta = root.join("01_recordingMeta.csv");
    edit(&meta, |l| l[1] = set_cell(&l[1], 12, "east"));
    assert!(matches!(read_exid(&root, "01", &ExidOptions::default()),
        Err(DataError::InvalidNumber { row: 2, ref column, .. }) if column == "xUtmOrigin"));

    let root = copy_fixture(&dir);
    let tracks_meta = root.join("01_tracksMeta.csv");
    edit(&tracks_meta, |l| l[3] = set_cell(&l[3], 5, "-1.9"));
    assert!(matches!(read_exid(&root, "01", &ExidOptions::default()),
        Err(DataError::InvalidValue { row: 4, ref column, .. }) if column == "width"));

    let root = copy_fixture(&dir);
    let map = root.join("tiny_map.osm");
    edit(&map, |l| l[2] = l[2].replace("lat=", "lat_="));
    match read_exid(&root, "01", &with_map_in(&root)) {
        Err(DataError::XmlContent {
            path,
            line,
            element,
            ..
        }) => {
            assert_eq!((path, line, element.as_str()), (map.clone(), 3, "node"));
        }
        other => panic!("{other:?}"),
    }
    edit(&map, |l| l.truncate(10));
    assert!(matches!(
        read_exid(&root, "01", &with_map_in(&root)),
        Err(DataError::Xml { .. })
    ));

    let root = copy_fixture(&dir);
    let options = ExidOptions {
        reference_lanelets: Some(vec![100, 999]),
        ..with_map_in(&root)
    };
    assert!(matches!(
        read_exid(&root, "01", &options),
        Err(DataError::Inconsistent { .. })
    ));
    let missing = read_exid_files(
        &root.join("nope.csv"),
        &root.join("01_tracksMeta.csv"),
        &meta,
        &ExidOptions::default(),
    );
    assert!(matches!(missing, Err(DataError::Io { .. })));
}

#[test]
fn a_given_parallel_reference_gives_the_same_image() {
    // Lanelet 101's left bound is the line d = -3.5, parallel to the automatic reference:
    // d shifts by 3.5 everywhere and so does y0, so image coordinates do not move.
    let auto = read_exid(fixtures(), "01", &with_map()).unwrap();
    let options = ExidOptions {
        reference_lanelets: Some(vec![101]),
        ..with_map()
    };
    let given = read_exid(fixtures(), "01", &options).unwrap();
    assert_eq!(given.reference, ExidReference::MapLanelets(vec![101]));
    let (a, g) = (&auto.recording, &given.recording);
    assert_eq!(a.lower_lane_markings.len(), g.lower_lane_markings.len());
    for (x, y) in a.lower_lane_markings.iter().zip(&g.lower_lane_markings) {
        assert!(close(*x, *y, MM));
    }
    assert_eq!(a.tracks.len(), g.tracks.len());
    for (ta, tg) in a.tracks.iter().zip(&g.tracks) {
        assert_eq!(
            (ta.id, &ta.lane_id, ta.direction),
            (tg.id, &tg.lane_id, tg.direction)
        );
        for k in 0..ta.len() {
            assert!(close(ta.x[k], tg.x[k], MM) && close(ta.y[k], tg.y[k], MM));
        }
    }
}

/// Recording 02 (`curved_map.osm`): a left bend of radius 200 m, the reference being the
/// left bound of lanelets 300 -> 310 (a quarter circle sampled every 0.5 degrees, chords
/// within 2 mm of the arc). trackId 0 drives the left lane (d = -1.75) for 40 frames at
/// 25 m/s along its own path, so its reference arc length grows by 200 / 201.75 m per frame;
/// it passes from lanelet 300 into 310. trackId 1 drives the right lane (d = -5.25).
#[test]
fn frenet_coordinates_follow_a_bend() {
    let options = ExidOptions {
        map: Some(fixtures().join("curved_map.osm")),
        ..Default::default()
    };
    let reading = read_exid(fixtures(), "02", &options).unwrap();
    let rec = &reading.recording;
    // 310 has the most rows (22 of 40), 300 precedes it.
    assert_eq!(
        reading.reference,
        ExidReference::MapLanelets(vec![300, 310])
    );
    assert!(rec.upper_lane_markings.is_empty());
    let want = [0.0, 3.5, 7.0];
    assert_eq!(rec.lower_lane_markings.len(), want.len());
    for (g, w) in rec.lower_lane_markings.iter().zip(want) {
        assert!(close(*g, w, 3.0 * MM), "{:?}", rec.lower_lane_markings);
    }
    let car = &rec.tracks[0];
    assert_eq!(car.direction, DrivingDirection::Lower);
    assert_eq!(car.lane_id, vec![2; 40]);
    let step = 200.0 / 201.75;
    for k in 0..40 {
        // Constant lateral position through the bend, to the chord error.
        assert!(
            close(car.y[k] + car.width / 2.0, 1.75, 3.0 * MM),
            "frame {k}: {}",
            car.y[k]
        );
        // Projecting onto a chord instead of the arc moves s by up to |d| * (half the chord
        // angle) = 1.75 m * 0.25 degrees = 7.6 mm, and the chords are shorter than the arc by
        // theta^2 / 24 of the length (0.6 mm at s = 180).
        assert!(
            close(car.x[k], 140.0 + k as f64 * step - 2.25, 8.5 * MM),
            "frame {k}: {}",
            car.x[k]
        );
        // The velocity rotated into the interpolated tangent: all along the road (with the
        // chord's own direction it would lean by up to 0.25 degrees, 0.11 m/s across).
        assert!(
            close(car.x_velocity[k], 25.0, 0.05) && car.y_velocity[k].abs() < 0.05,
            "frame {k}: {} {}",
            car.x_velocity[k],
            car.y_velocity[k]
        );
    }
    let truck = &rec.tracks[1];
    assert_eq!(truck.lane_id, vec![3; 5]);
    assert!(close(truck.y[0] + truck.width / 2.0, 5.25, 3.0 * MM));
}
