//! Windows at track ends, per-window arrays (history, targets, SV boxes, road bounds,
//! coordinates back to the image) and manoeuvre vectors.

use crate::pipeline_fixture;

use mmntp_data::dataset::windows_of;
use mmntp_data::labels::change_periods;
use mmntp_data::{DrivingDirection, ManoeuvreVector, Neighbour, SvSlot, WindowConfig};
use pipeline_fixture::{recording, Vehicle, LOWER_2, UPPER_2};
use proptest::prelude::*;

use DrivingDirection::{Lower, Upper};

#[test]
fn window_counts_at_track_ends() {
    // 25 Hz, one window needs 15 + 25 + 5 = 45 steps (frames that are multiples of 5).
    // Frames 0..=249: steps 0, 5, .., 245 = 50 steps -> 50 - 45 + 1 = 6 windows.
    // Frames 1..=225: steps 5..=225 = 45 steps -> 1 window. Frames 1..=224: 44 -> none.
    let rec = recording(
        "ends",
        25.0,
        &UPPER_2,
        &LOWER_2,
        vec![
            Vehicle::straight(1, Lower, 0, 250, 25.0, (10.0, 23.0), (30.0, 0.0)),
            Vehicle::straight(2, Lower, 1, 225, 25.0, (10.0, 27.0), (30.0, 0.0)),
            Vehicle::straight(3, Upper, 1, 224, 25.0, (400.0, 10.5), (-30.0, 0.0)),
        ],
    );
    let config = WindowConfig::default();
    let set = windows_of(&[rec], &config).unwrap();
    assert_eq!(set.track_id, vec![1, 1, 1, 1, 1, 1, 2]);
    // Window k of track 1 observes steps k..k+15: its last observed step k+14 is frame
    // 5 (k + 14); track 2's only window ends its observation at its 15th step, frame 75.
    assert_eq!(set.last_observed_frame, vec![70, 75, 80, 85, 90, 95, 75]);
    // Stride 2 over track 1's 50 steps: (50 - 45) / 2 + 1 = 3 windows.
    let strided = WindowConfig {
        stride: 2,
        ..WindowConfig::default()
    };
    assert_eq!(strided.windows_in(50), 3);
    assert_eq!(strided.windows_in(44), 0);
}

/// TV 1 (direction 2) at centre (10, 23) moving at 30 m/s, 60 frames at 5 Hz; vehicle 2
/// 30 m ahead in the same lane, only for frames 0..=19 (then it has left the recording).
fn follow_scene() -> mmntp_data::Recording {
    let mut tv = Vehicle::straight(1, Lower, 0, 60, 5.0, (10.0, 23.0), (30.0, 0.0));
    tv.set_neighbour_all(Neighbour::Preceding, 2);
    let mut pv = Vehicle::straight(2, Lower, 0, 20, 5.0, (40.0, 23.0), (30.0, 0.0));
    pv.length = 4.0;
    pv.width = 1.8;
    pv.set_neighbour_all(Neighbour::Following, 1);
    recording("follow", 5.0, &UPPER_2, &LOWER_2, vec![tv, pv])
}

#[test]
fn history_targets_boxes_and_bounds_of_a_window() {
    let set = windows_of(&[follow_scene()], &WindowConfig::default()).unwrap();
    // TV: 60 steps -> 16 windows; vehicle 2: 20 steps -> none.
    assert_eq!(set.len(), 16);
    let w = 0;
    // 30 m/s for 0.2 s: 6 m along travel (+x is along travel in direction 2), 0 lateral.
    // The first observed step has no predecessor: velocity x step = the same 6 m.
    for pair in set.history(w).chunks(2).chain(set.target(w).chunks(2)) {
        assert!(
            pair[0].abs() < 1e-5 && (pair[1] - 6.0).abs() < 1e-4,
            "{pair:?}"
        );
    }
    // Last observed step 14: TV centre x = 10 + 30 * 14 / 5 = 94, y = 23.
    assert_eq!(set.last_observed_frame[w], 14);
    assert!((set.origin_x[w] - 94.0).abs() < 1e-9 && set.origin_y[w] == 23.0);
    assert_eq!(set.sv_ids(w)[SvSlot::Pv as usize], 2);
    // pv exists for frames 15..=19 = future steps 0..=4, then it is absent. Boxes are
    // relative to the TV's last observed centre (x 94), so at future step k (frame 15 + k)
    // pv's centre x = 40 + 6 (15 + k) is 30 + 6 (k + 1) m ahead. Length 4, width 1.8.
    for step in 0..25 {
        let b = set.sv_box(w, step, SvSlot::Pv as usize);
        if step < 5 {
            let b = b.unwrap();
            let ahead = 30.0 + 6.0 * (step as f32 + 1.0);
            assert!(b[0].abs() < 1e-5 && (b[1] - ahead).abs() < 1e-4, "{b:?}");
            assert_eq!((b[2], b[3]), (4.0, 1.8));
        } else {
            assert!(b.is_none(), "step {step}");
        }
        assert!(set.sv_box(w, step, SvSlot::Fv as usize).is_none());
    }
    // Lower markings 21, 25, 29 -> lat -29 (right edge), -21 (left edge); TV lat = -23.
    assert_eq!(set.road_bounds(w), [-6.0, 2.0]);
    // A predicted position 1 m left, 6 m ahead: direction 2 drives +x, left is -y.
    assert_eq!(set.to_image(w, 1.0, 6.0), (100.0, 22.0));
}

#[test]
fn to_image_in_direction_1() {
    let tv = Vehicle::straight(1, Upper, 0, 45, 5.0, (400.0, 10.5), (-30.0, 0.0));
    let rec = recording("up", 5.0, &UPPER_2, &LOWER_2, vec![tv]);
    let set = windows_of(&[rec], &WindowConfig::default()).unwrap();
    // Last observed step 14: x = 400 - 84 = 316. 1 m left (+y), 6 m ahead (-x).
    let (x, y) = set.to_image(0, 1.0, 6.0);
    assert!((x - 310.0).abs() < 1e-9 && (y - 11.5).abs() < 1e-12);
    // Upper markings 8.5, 12.5, 16.5 are lat 8.5 .. 16.5; TV lat 10.5.
    assert_eq!(set.road_bounds(0), [-2.0, 6.0]);
    // The recorded velocity at the last observed step: x velocity -30 m/s in direction 1
    // (long = -x) is 30 m/s along travel.
    assert_eq!(set.recorded_velocity(0), Some([0.0, 30.0]));
}

#[test]
fn recorded_velocity_is_the_recordings_own_except_for_ngsim() {
    // Direction 2 (long = +x, lat = -y): the track's recorded velocity (25, -1.5) m/s in
    // image axes, unlike the positions' finite differences, is lat 1.5, long 25.
    let mut tv = Vehicle::straight(1, Lower, 0, 45, 5.0, (10.0, 23.0), (30.0, 0.0));
    tv.velocity = Some(vec![(25.0, -1.5); 45]);
    let mut rec = recording("v", 5.0, &UPPER_2, &LOWER_2, vec![tv]);
    let set = windows_of(std::slice::from_ref(&rec), &WindowConfig::default()).unwrap();
    assert_eq!(set.recorded_velocity(0), Some([1.5, 25.0]));
    assert_eq!(set.last_velocity, vec![1.5, 25.0]);
    rec.source = mmntp_data::SourceFormat::Ngsim;
    let set = windows_of(&[rec], &WindowConfig::default()).unwrap();
    assert_eq!(set.recorded_velocity(0), None);
    assert!(set.last_velocity.iter().all(|v| v.is_nan()));
    set.check_layout().unwrap();
}

#[test]
fn manoeuvre_vector_worked_by_hand() {
    // Future labels: LK for steps 0-4, LLC for 5-19, LK for 20-24. Periods [0, 12), [12, 25).
    // U = (m[0], m[12], m[24]) = (LK, LLC, LK). Period 0 first differs at offset 5: V0 = 5/12.
    // Period 1 starts LLC, first differs at step 20 = offset 8 of 13: V1 = 8/13.
    let mut m = vec![0u8; 25];
    m[5..20].fill(2);
    let v = ManoeuvreVector::from_labels(&m, 2);
    assert_eq!(v.types, vec![0, 2, 0]);
    assert_eq!(v.change_times, vec![5.0 / 12.0, 8.0 / 13.0]);
    assert_eq!(v.to_labels(25), m);
    // No change at all: V = -1 in both periods.
    let v = ManoeuvreVector::from_labels(&[1u8; 25], 2);
    assert_eq!((v.types, v.change_times), (vec![1, 1, 1], vec![-1.0, -1.0]));
    // Two changes inside one period cannot be represented: the vector keeps the first.
    let mut m = vec![0u8; 25];
    m[2..4].fill(1);
    let v = ManoeuvreVector::from_labels(&m, 2);
    assert_eq!(
        (v.types.clone(), v.change_times.clone()),
        (vec![0, 0, 0], vec![2.0 / 12.0, -1.0])
    );
    assert_ne!(v.to_labels(25), m);
}

#[test]
fn change_periods_absorb_the_remainder_in_the_last() {
    assert_eq!(change_periods(25, 2), vec![(0, 12), (12, 13)]);
    assert_eq!(change_periods(25, 3), vec![(0, 8), (8, 8), (16, 9)]);
    assert_eq!(change_periods(25, 1), vec![(0, 25)]);
}

#[test]
fn window_manoeuvre_vectors_match_their_labels() {
    // A left lane change in the middle of a 60-step track: every window's (U, V) is the
    // manoeuvre vector of its own future labels.
    let ys: Vec<f64> = (0..60)
        .map(|i| match i {
            0..=24 => 10.5,
            25..=34 => 10.5 + 0.4 * (i - 24) as f64,
            _ => 14.5,
        })
        .collect();
    let centres: Vec<(f64, f64)> = ys
        .iter()
        .enumerate()
        .map(|(i, &y)| (400.0 - 6.0 * i as f64, y))
        .collect();
    let rec = recording(
        "lc",
        5.0,
        &UPPER_2,
        &LOWER_2,
        vec![Vehicle::new(1, Upper, 0, &centres)],
    );
    let set = windows_of(&[rec], &WindowConfig::default()).unwrap();
    assert_eq!(set.len(), 16);
    let mut with_change = 0;
    for w in 0..set.len() {
        let v = set.manoeuvre(w);
        assert_eq!(v, ManoeuvreVector::from_labels(set.future_labels(w), 2));
        with_change += usize::from(set.has_lane_change(w));
        assert!(
            set.future_labels(w).iter().all(|&m| m == 0 || m == 2),
            "LLC only"
        );
    }
    assert!(with_change > 0);
}

/// Label sequences with at most one change per period: per period a start label and an
/// optional change offset in `1..len`; a change leads to the label the next period starts
/// with (the only thing `(U, V)` can express).
fn one_change_per_period(periods: usize) -> impl Strategy<Value = Vec<u8>> {
    let layout = change_periods(25, periods);
    (
        proptest::collection::vec(0u8..3, periods + 1),
        proptest::collection::vec(proptest::option::of(1usize..12), periods),
    )
        .prop_map(move |(types, offsets)| {
            let mut m = vec![0u8; 25];
            for (i, &(start, len)) in layout.iter().enumerate() {
                let before = offsets[i].map_or(len, |k| k.min(len - 1));
                m[start..start + before].fill(types[i]);
                m[start + before..start + len].fill(types[i + 1]);
            }
            m
        })
}

proptest! {
    #[test]
    fn reconstruction_gives_back_sequences_with_one_change_per_period(
        m in one_change_per_period(2)
    ) {
        let v = ManoeuvreVector::from_labels(&m, 2);
        prop_assert!(v.change_times.iter().all(|&t| t == -1.0 || (t > 0.0 && t < 1.0)));
        prop_assert_eq!(v.to_labels(25), m);
    }

    #[test]
    fn reconstruction_with_three_periods(m in one_change_per_period(3)) {
        let v = ManoeuvreVector::from_labels(&m, 3);
        prop_assert_eq!(v.types.len(), 4);
        prop_assert_eq!(v.to_labels(25), m);
    }
}

#[test]
fn a_non_default_window_config_is_followed_throughout() {
    // 10 observed, 20 predicted, 2 more, 3 change periods, stride 4, on 60 steps:
    // (60 - 32) / 4 + 1 = 8 windows.
    let config = WindowConfig {
        observed: 10,
        predicted: 20,
        lookahead: 2,
        stride: 4,
        change_periods: 3,
        ..WindowConfig::default()
    };
    let set = windows_of(&[follow_scene()], &config).unwrap();
    assert_eq!(set.len(), 8);
    assert_eq!(set.inputs.len(), 8 * 10 * 18);
    assert_eq!(set.history.len(), 8 * 10 * 2);
    assert_eq!(set.targets.len(), 8 * 20 * 2);
    assert_eq!(set.labels.len(), 8 * 30);
    assert_eq!(set.man_types.len(), 8 * 4);
    assert_eq!(set.man_times.len(), 8 * 3);
    assert_eq!(set.sv_boxes.len(), 8 * 20 * 8 * 4);
    // Window k's last observed step is 4k + 9.
    assert_eq!(set.last_observed_frame, vec![9, 13, 17, 21, 25, 29, 33, 37]);
    assert!(set.check_layout().is_ok());
    let bad = WindowConfig {
        change_periods: 0,
        ..WindowConfig::default()
    };
    assert!(windows_of(&[follow_scene()], &bad).is_err());
}

#[test]
fn prepare_reports_a_bad_frame_rate_naming_the_recording() {
    let mut rec = follow_scene();
    rec.frame_rate = 12.0;
    let err = mmntp_data::prepare(&[rec], &mmntp_data::PrepareConfig::default()).unwrap_err();
    assert!(
        matches!(err, mmntp_data::DataError::FrameRate { .. }),
        "{err}"
    );
    assert!(err.to_string().contains("follow"));
}
