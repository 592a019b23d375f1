//! The hand-made highD fixture (`tests/fixtures/highd/01_*`): four vehicles, both driving
//! directions, one left and one right lane change. Every file has its columns in a shuffled
//! order and `tracks.csv` is ordered frame by frame rather than track by track, so passing
//! proves the reader goes by header names and does not assume grouped rows.

use std::path::PathBuf;

use mmntp_data::highd::{read_highd_with, HighdReadOptions};
use mmntp_data::{
    find_highd_recordings, read_highd, DrivingDirection, Neighbour, SourceFormat, VehicleClass,
};

fn fixtures() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/highd"))
}

#[test]
fn recording_meta_and_lane_markings() {
    let read = read_highd_with(fixtures(), "01", HighdReadOptions::default()).unwrap();
    let rec = &read.recording;
    assert_eq!(rec.name, "01");
    assert_eq!(rec.source, SourceFormat::HighD);
    assert_eq!(rec.frame_rate, 25.0);
    assert_eq!(rec.upper_lane_markings, vec![8.5, 12.5, 16.5]);
    assert_eq!(rec.lower_lane_markings, vec![21.0, 25.0, 29.0]);
    assert_eq!(read.meta.location_id, 2);
    assert_eq!(read.meta.speed_limit, None, "-1.00 means no limit");
    assert_eq!(read.meta.month, "09.2017");
    assert_eq!(read.meta.week_day, "Tue");
    assert_eq!(read.meta.start_time, "08:38");
    assert_eq!(read.repairs, Default::default());
    assert_eq!(rec.rows(), 16);
}

#[test]
fn tracks_come_in_tracks_meta_order_with_static_attributes() {
    let rec = read_highd(fixtures(), "01").unwrap();
    let ids: Vec<u32> = rec.tracks.iter().map(|t| t.id).collect();
    assert_eq!(ids, vec![3, 1, 4, 2]);
    let truck = &rec.tracks[3];
    // highD `width` 12.00 is the length along x, `height` 2.50 the width across.
    assert_eq!((truck.length, truck.width), (12.0, 2.5));
    assert_eq!(truck.class, VehicleClass::Truck);
    assert_eq!(truck.direction, DrivingDirection::Upper);
    assert_eq!(rec.tracks[0].direction, DrivingDirection::Lower);
    assert_eq!(rec.tracks[0].class, VehicleClass::Car);
}

#[test]
fn left_lane_change_on_the_lower_carriageway() {
    let rec = read_highd(fixtures(), "01").unwrap();
    let t = &rec.tracks[0];
    assert_eq!(t.id, 3);
    assert_eq!(t.frame, vec![1, 2, 3, 4]);
    assert_eq!(t.x, vec![130.0, 131.1, 132.2, 133.3]);
    assert_eq!(t.y, vec![24.11, 24.07, 24.03, 23.99]);
    assert_eq!(t.x_velocity, vec![27.5; 4]);
    assert_eq!(t.y_velocity, vec![-1.0; 4]);
    assert_eq!(t.x_acceleration, vec![-0.2; 4]);
    assert_eq!(t.y_acceleration, vec![0.05; 4]);
    assert_eq!(t.lane_id, vec![6, 6, 5, 5]);
    // Moving +x, the driver's left is the top of the image: the lane index (from the top)
    // drops from 1 to 0, i.e. towards the median.
    assert_eq!(rec.lane_index(DrivingDirection::Lower, 6), Some(1));
    assert_eq!(rec.lane_index(DrivingDirection::Lower, 5), Some(0));
    // Vehicle 1 follows in lane 6; once 3 is in lane 5, 1 is its right follower.
    let following: Vec<u32> = t
        .neighbours
        .iter()
        .map(|n| n[Neighbour::Following as usize])
        .collect();
    let right_following: Vec<u32> = t
        .neighbours
        .iter()
        .map(|n| n[Neighbour::RightFollowing as usize])
        .collect();
    assert_eq!(following, vec![1, 1, 0, 0]);
    assert_eq!(right_following, vec![0, 0, 1, 1]);
    let one = &rec.tracks[1];
    let preceding: Vec<u32> = one
        .neighbours
        .iter()
        .map(|n| n[Neighbour::Preceding as usize])
        .collect();
    let left_preceding: Vec<u32> = one
        .neighbours
        .iter()
        .map(|n| n[Neighbour::LeftPreceding as usize])
        .collect();
    assert_eq!(preceding, vec![3, 3, 0, 0]);
    assert_eq!(left_preceding, vec![0, 0, 3, 3]);
}

#[test]
fn right_lane_change_on_the_upper_carriageway() {
    let rec = read_highd(fixtures(), "01").unwrap();
    let t = &rec.tracks[2];
    assert_eq!(t.id, 4);
    assert_eq!(t.x, vec![320.0, 318.68, 317.36, 316.04]);
    assert_eq!(
        t.x_velocity,
        vec![-33.0; 4],
        "negative along image x for direction 1"
    );
    assert_eq!(t.lane_id, vec![3, 3, 2, 2]);
    // Moving -x, the driver's right is the top of the image: lane index 1 -> 0 is rightwards.
    assert_eq!(rec.lane_index(DrivingDirection::Upper, 3), Some(1));
    assert_eq!(rec.lane_index(DrivingDirection::Upper, 2), Some(0));
    let right_preceding: Vec<u32> = t
        .neighbours
        .iter()
        .map(|n| n[Neighbour::RightPreceding as usize])
        .collect();
    let preceding: Vec<u32> = t
        .neighbours
        .iter()
        .map(|n| n[Neighbour::Preceding as usize])
        .collect();
    assert_eq!(right_preceding, vec![2, 2, 0, 0]);
    assert_eq!(preceding, vec![0, 0, 2, 2]);
    let truck = &rec.tracks[3];
    let left_following: Vec<u32> = truck
        .neighbours
        .iter()
        .map(|n| n[Neighbour::LeftFollowing as usize])
        .collect();
    assert_eq!(left_following, vec![4, 4, 0, 0]);
}

#[test]
fn finds_the_complete_recordings_in_a_directory() {
    assert_eq!(
        find_highd_recordings(fixtures()).unwrap(),
        vec!["01".to_string()]
    );
    let dir = tempfile::tempdir().unwrap();
    for name in [
        "07_tracks.csv",
        "07_tracksMeta.csv",
        "07_recordingMeta.csv",
        "08_tracks.csv",
        "notes.txt",
    ] {
        std::fs::write(dir.path().join(name), "x\n").unwrap();
    }
    // 08 lacks its meta files, so it is not a recording.
    assert_eq!(
        find_highd_recordings(dir.path()).unwrap(),
        vec!["07".to_string()]
    );
}
