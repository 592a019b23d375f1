//! Writer: round trips through the reader, fills the derived highD columns as highD defines
//! them, writes atomically and refuses recordings it cannot represent.

use std::fs;
use std::path::Path;

use mmntp_data::highd::{
    read_highd_with, write_highd_with, HighdReadOptions, HighdRecordingMeta, HighdWriteOptions,
};
use mmntp_data::{
    read_highd, write_highd, DataError, DrivingDirection, Recording, SourceFormat, Track,
    VehicleClass,
};

fn fixture() -> Recording {
    read_highd(
        concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/highd"),
        "01",
    )
    .unwrap()
}

/// The rows of a written CSV as `column name -> cell` lookups.
fn table(path: &Path) -> Vec<std::collections::BTreeMap<String, String>> {
    let text = fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    lines
        .map(|l| {
            header
                .iter()
                .map(|h| h.to_string())
                .zip(l.split(',').map(String::from))
                .collect()
        })
        .collect()
}

#[test]
fn fixture_round_trips_exactly() {
    let original = fixture();
    let dir = tempfile::tempdir().unwrap();
    let meta = HighdRecordingMeta {
        location_id: 2,
        month: "09.2017".into(),
        week_day: "Tue".into(),
        start_time: "08:38".into(),
        speed_limit: None,
    };
    write_highd(dir.path(), &original, &meta).unwrap();
    let read = read_highd_with(dir.path(), "01", HighdReadOptions::default()).unwrap();
    // Every fixture value has two decimals, so printing with two decimals loses nothing.
    assert_eq!(read.recording, original);
    assert_eq!(read.meta, meta);
    // Only the three files: the temporary files were renamed away.
    let mut names: Vec<String> = fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    names.sort();
    assert_eq!(
        names,
        ["01_recordingMeta.csv", "01_tracks.csv", "01_tracksMeta.csv"]
    );
}

#[test]
fn written_files_use_highd_column_order_and_derived_values() {
    let dir = tempfile::tempdir().unwrap();
    let paths = write_highd(dir.path(), &fixture(), &HighdRecordingMeta::default()).unwrap();
    let header = fs::read_to_string(&paths.tracks)
        .unwrap()
        .lines()
        .next()
        .unwrap()
        .to_string();
    assert_eq!(header, "frame,id,x,y,width,height,xVelocity,yVelocity,xAcceleration,yAcceleration,frontSightDistance,backSightDistance,dhw,thw,ttc,precedingXVelocity,precedingId,followingId,leftPrecedingId,leftAlongsideId,leftFollowingId,rightPrecedingId,rightAlongsideId,rightFollowingId,laneId");

    let rows = table(&paths.tracks);
    let row = |id: &str, frame: &str| {
        rows.iter()
            .find(|r| r["id"] == id && r["frame"] == frame)
            .unwrap()
    };
    // Vehicle 1 (length 4.50, moving +x) at frame 1: x 100.00, preceding 3 at x 130.00.
    // dhw = 130.00 - (100.00 + 4.50) = 25.50; thw = 25.50 / 30.00 = 0.85;
    // ttc = 25.50 / (30.00 - 27.50) = 10.20; precedingXVelocity = 27.50.
    let r = row("1", "1");
    assert_eq!(
        (r["dhw"].as_str(), r["thw"].as_str(), r["ttc"].as_str()),
        ("25.50", "0.85", "10.20")
    );
    assert_eq!(r["precedingXVelocity"], "27.50");
    // Section = x extent of all boxes: from 100.00 (vehicle 1, frame 1) to
    // 320.00 + 4.20 = 324.20 (vehicle 4, frame 1). Centre 102.25, moving +x:
    // front 324.20 - 102.25 = 221.95, back 102.25 - 100.00 = 2.25.
    assert_eq!(
        (
            r["frontSightDistance"].as_str(),
            r["backSightDistance"].as_str()
        ),
        ("221.95", "2.25")
    );
    // Vehicle 4 (moving -x) behind the truck (x 298.20, length 12) at frame 3, x 317.36:
    // dhw = 317.36 - (298.20 + 12.00) = 7.16; thw = 7.16 / 33 = 0.217 -> 0.22;
    // ttc = 7.16 / (33.00 - 22.50) = 0.682 -> 0.68; precedingXVelocity -22.50.
    let r = row("4", "3");
    assert_eq!(
        (r["dhw"].as_str(), r["thw"].as_str(), r["ttc"].as_str()),
        ("7.16", "0.22", "0.68")
    );
    assert_eq!(r["precedingXVelocity"], "-22.50");
    // Centre 317.36 + 2.10 = 319.46, moving -x: front 319.46 - 100.00, back 324.20 - 319.46.
    assert_eq!(
        (
            r["frontSightDistance"].as_str(),
            r["backSightDistance"].as_str()
        ),
        ("219.46", "4.74")
    );
    // No preceding vehicle: zeros.
    let r = row("2", "1");
    assert_eq!(
        (
            r["dhw"].as_str(),
            r["thw"].as_str(),
            r["ttc"].as_str(),
            r["precedingXVelocity"].as_str()
        ),
        ("0.00", "0.00", "0.00", "0.00")
    );

    let meta = table(&paths.tracks_meta);
    let m = |id: &str| meta.iter().find(|r| r["id"] == id).unwrap();
    // Vehicle 4: dhw 7.16 (frame 3) and 317.36-1.32 - (297.30 + 12) = 6.74 (frame 4);
    // min thw 6.74 / 33 = 0.204; min ttc 6.74 / 10.5 = 0.642; one lane change (3 -> 2);
    // travelled |316.04 - 320.00| = 3.96; speeds are magnitudes.
    let v4 = m("4");
    assert_eq!(
        (
            v4["minDHW"].as_str(),
            v4["minTHW"].as_str(),
            v4["minTTC"].as_str()
        ),
        ("6.74", "0.20", "0.64")
    );
    assert_eq!(
        (
            v4["numLaneChanges"].as_str(),
            v4["traveledDistance"].as_str()
        ),
        ("1", "3.96")
    );
    assert_eq!(
        (v4["minXVelocity"].as_str(), v4["meanXVelocity"].as_str()),
        ("33.00", "33.00")
    );
    assert_eq!(
        (
            v4["class"].as_str(),
            v4["drivingDirection"].as_str(),
            v4["numFrames"].as_str()
        ),
        ("Car", "1", "4")
    );
    // The truck never has a preceding vehicle: highD's -1.
    let v2 = m("2");
    assert_eq!(
        (
            v2["minDHW"].as_str(),
            v2["minTHW"].as_str(),
            v2["minTTC"].as_str()
        ),
        ("-1.00", "-1.00", "-1.00")
    );
    assert_eq!(
        (
            v2["width"].as_str(),
            v2["height"].as_str(),
            v2["class"].as_str()
        ),
        ("12.00", "2.50", "Truck")
    );

    let rec = &table(&paths.recording_meta)[0];
    // 4 frames at 25 Hz = 0.16 s; 16 rows = 0.64 s driven; distances 3.30 + 3.60 + 3.96 + 2.70.
    assert_eq!(
        (
            rec["id"].as_str(),
            rec["frameRate"].as_str(),
            rec["duration"].as_str()
        ),
        ("1", "25", "0.16")
    );
    assert_eq!(
        (
            rec["totalDrivenTime"].as_str(),
            rec["totalDrivenDistance"].as_str()
        ),
        ("0.64", "13.56")
    );
    assert_eq!(
        (
            rec["numVehicles"].as_str(),
            rec["numCars"].as_str(),
            rec["numTrucks"].as_str()
        ),
        ("4", "3", "1")
    );
    assert_eq!(
        (
            rec["upperLaneMarkings"].as_str(),
            rec["lowerLaneMarkings"].as_str()
        ),
        ("8.50;12.50;16.50", "21.00;25.00;29.00")
    );
    assert_eq!(rec["speedLimit"], "-1.00");
}

fn one_track_recording() -> Recording {
    let mut t = Track::new(7, 4.5, 1.8, VehicleClass::Car, DrivingDirection::Lower);
    for k in 0..10 {
        t.frame.push(100 + k);
        t.x.push(1.234_567 + 1.3 * k as f64);
        t.y.push(26.111_11);
        t.x_velocity.push(32.456_78);
        t.y_velocity.push(-0.004);
        t.x_acceleration.push(0.123_456);
        t.y_acceleration.push(0.0);
        t.lane_id.push(6);
        t.neighbours.push([0; 8]);
    }
    Recording {
        name: "synthetic_a".into(),
        source: SourceFormat::Synthetic,
        frame_rate: 25.0,
        upper_lane_markings: vec![8.5, 12.5, 16.5],
        lower_lane_markings: vec![21.0, 25.0, 29.0],
        lower_road_edges: None,
        tracks: vec![t],
    }
}

#[test]
fn arbitrary_values_round_trip_to_print_precision() {
    let original = one_track_recording();
    for decimals in [2u32, 4] {
        let dir = tempfile::tempdir().unwrap();
        write_highd_with(
            dir.path(),
            &original,
            &HighdRecordingMeta::default(),
            HighdWriteOptions { decimals },
        )
        .unwrap();
        let read = read_highd(dir.path(), "synthetic_a").unwrap();
        let tolerance = 0.5 * 10f64.powi(-(decimals as i32)) + 1e-12;
        let (a, b) = (&original.tracks[0], &read.tracks[0]);
        assert_eq!(
            (a.frame.clone(), a.lane_id.clone()),
            (b.frame.clone(), b.lane_id.clone())
        );
        for (x, y) in [
            (&a.x, &b.x),
            (&a.y, &b.y),
            (&a.x_velocity, &b.x_velocity),
            (&a.y_velocity, &b.y_velocity),
            (&a.x_acceleration, &b.x_acceleration),
        ] {
            assert_eq!(x.len(), y.len());
            for (u, v) in x.iter().zip(y) {
                assert!(
                    (u - v).abs() <= tolerance,
                    "{u} vs {v} at {decimals} decimals"
                );
            }
        }
    }
}

#[test]
fn writing_again_replaces_the_files() {
    let dir = tempfile::tempdir().unwrap();
    let mut rec = one_track_recording();
    write_highd(dir.path(), &rec, &HighdRecordingMeta::default()).unwrap();
    rec.tracks[0].x.iter_mut().for_each(|x| *x += 10.0);
    write_highd(dir.path(), &rec, &HighdRecordingMeta::default()).unwrap();
    let read = read_highd(dir.path(), "synthetic_a").unwrap();
    assert!((read.tracks[0].x[0] - 11.23).abs() < 1e-9);
}

#[test]
fn unwritable_recordings_are_refused_before_any_file_is_written() {
    type Breakage = Box<dyn Fn(&mut Recording)>;
    let cases: Vec<(&str, Breakage)> = vec![
        (
            "x",
            Box::new(|r: &mut Recording| r.tracks[0].x[3] = f64::NAN),
        ),
        (
            "yVelocity",
            Box::new(|r: &mut Recording| {
                r.tracks[0].y_velocity.pop();
            }),
        ),
        (
            "frame",
            Box::new(|r: &mut Recording| r.tracks[0].frame[5] = 300),
        ),
        (
            "id",
            Box::new(|r: &mut Recording| {
                let copy = r.tracks[0].clone();
                r.tracks.push(copy);
            }),
        ),
    ];
    for (column, break_it) in cases {
        let mut rec = one_track_recording();
        break_it(&mut rec);
        let dir = tempfile::tempdir().unwrap();
        match write_highd(dir.path(), &rec, &HighdRecordingMeta::default()) {
            Err(DataError::Unwritable {
                track, column: c, ..
            }) => {
                assert_eq!((track, c.as_str()), (7, column));
            }
            other => panic!("{column}: {other:?}"),
        }
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 0);
    }
}

mod property {
    use super::*;
    use proptest::prelude::*;

    /// One track: static attributes and per-frame (x, y, vx, vy, ax, ay, lane, neighbours).
    type TrackSpec = (
        u32,
        f64,
        f64,
        bool,
        bool,
        i64,
        Vec<([f64; 6], i32, [u32; 8])>,
    );

    fn track_spec() -> impl Strategy<Value = TrackSpec> {
        let row = (
            prop::array::uniform6(-2000.0f64..2000.0),
            1i32..12,
            prop::array::uniform8(0u32..50),
        );
        (
            1u32..10_000,
            0.5f64..25.0,
            0.5f64..3.0,
            any::<bool>(),
            any::<bool>(),
            -5i64..100_000,
            prop::collection::vec(row, 1..40),
        )
    }

    fn build(specs: Vec<TrackSpec>) -> Recording {
        let mut seen = std::collections::BTreeSet::new();
        let tracks = specs
            .into_iter()
            .filter(|s| seen.insert(s.0))
            .map(|(id, length, width, truck, upper, first, rows)| {
                let class = if truck {
                    VehicleClass::Truck
                } else {
                    VehicleClass::Car
                };
                let direction = if upper {
                    DrivingDirection::Upper
                } else {
                    DrivingDirection::Lower
                };
                let mut t = Track::new(id, length, width, class, direction);
                for (k, (m, lane, n)) in rows.into_iter().enumerate() {
                    t.frame.push(first + k as i64);
                    t.x.push(m[0]);
                    t.y.push(m[1]);
                    t.x_velocity.push(m[2]);
                    t.y_velocity.push(m[3]);
                    t.x_acceleration.push(m[4]);
                    t.y_acceleration.push(m[5]);
                    // The reader rejects lane ids outside the track's carriageway: with the
                    // markings below the upper lanes are 2 and 3, the only lower lane is 5.
                    t.lane_id.push(if upper { 2 + lane % 2 } else { 5 });
                    t.neighbours.push(n);
                }
                t
            })
            .collect();
        Recording {
            name: "07".into(),
            source: SourceFormat::Synthetic,
            frame_rate: 25.0,
            upper_lane_markings: vec![8.5, 12.5, 16.5],
            lower_lane_markings: vec![21.0, 25.0],
            lower_road_edges: None,
            tracks,
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        #[test]
        fn any_recording_round_trips_to_print_precision(specs in prop::collection::vec(track_spec(), 1..6), decimals in 1u32..5) {
            let original = build(specs);
            let dir = tempfile::tempdir().unwrap();
            write_highd_with(dir.path(), &original, &HighdRecordingMeta::default(), HighdWriteOptions { decimals }).unwrap();
            let read = read_highd(dir.path(), "07").unwrap();
            let tolerance = 0.5 * 10f64.powi(-(decimals as i32)) + 1e-9;
            prop_assert_eq!(read.tracks.len(), original.tracks.len());
            prop_assert_eq!(&read.upper_lane_markings, &original.upper_lane_markings);
            for (a, b) in original.tracks.iter().zip(&read.tracks) {
                prop_assert_eq!((a.id, a.class, a.direction), (b.id, b.class, b.direction));
                prop_assert_eq!(&a.frame, &b.frame);
                prop_assert_eq!(&a.lane_id, &b.lane_id);
                prop_assert_eq!(&a.neighbours, &b.neighbours);
                prop_assert_eq!(a.neighbours.len(), a.len());
                prop_assert!((a.length - b.length).abs() <= tolerance && (a.width - b.width).abs() <= tolerance);
                for (u, v) in [(&a.x, &b.x), (&a.y, &b.y), (&a.x_velocity, &b.x_velocity), (&a.y_velocity, &b.y_velocity), (&a.x_acceleration, &b.x_acceleration), (&a.y_acceleration, &b.y_acceleration)] {
                    for (p, q) in u.iter().zip(v) {
                        prop_assert!((p - q).abs() <= tolerance, "{} vs {} at {} decimals", p, q, decimals);
                    }
                }
            }
        }
    }
}
