//! Decimation, the common frame's signs, the SV selection rules and the 18 features, on
//! hand-made recordings with hand-worked expectations.

use crate::pipeline_fixture;

use mmntp_data::features::{decimation_factor, to_common, to_image};
use mmntp_data::{DataError, DrivingDirection, Neighbour, RecordingIndex, FEATURES};
use pipeline_fixture::{recording, Vehicle, LOWER_2, UPPER_2};

use DrivingDirection::{Lower, Upper};

#[test]
fn decimation_keeps_every_fifth_frame_at_25_hz_and_every_second_at_10_hz() {
    // Frames 3..=27 at 25 Hz: the multiples of 5 are 5, 10, 15, 20, 25.
    let v = Vehicle::straight(1, Lower, 3, 25, 25.0, (10.0, 23.0), (30.0, 0.0));
    let rec = recording("d25", 25.0, &UPPER_2, &LOWER_2, vec![v]);
    let index = RecordingIndex::new(&rec, 5.0).unwrap();
    let steps = index.steps(&rec.tracks[0]);
    assert_eq!(steps.frame, vec![5, 10, 15, 20, 25]);
    assert_eq!(steps.row, vec![2, 7, 12, 17, 22]);

    // Frames 0..=6 at 10 Hz: 0, 2, 4, 6.
    let v = Vehicle::straight(1, Lower, 0, 7, 10.0, (10.0, 23.0), (30.0, 0.0));
    let rec = recording("d10", 10.0, &UPPER_2, &LOWER_2, vec![v]);
    let index = RecordingIndex::new(&rec, 5.0).unwrap();
    assert_eq!(index.steps(&rec.tracks[0]).frame, vec![0, 2, 4, 6]);
}

#[test]
fn frame_rate_that_is_not_a_multiple_of_5_hz_is_an_error() {
    let mut rec = recording("odd", 25.0, &UPPER_2, &LOWER_2, vec![]);
    assert_eq!(decimation_factor(&rec, 5.0).unwrap(), 5);
    rec.frame_rate = 12.0;
    let err = decimation_factor(&rec, 5.0).unwrap_err();
    assert!(matches!(err, DataError::FrameRate { .. }), "{err}");
    assert!(err.to_string().contains("odd") && err.to_string().contains("12"));
    rec.frame_rate = 2.0; // slower than the step rate
    assert!(decimation_factor(&rec, 5.0).is_err());
}

#[test]
fn both_directions_map_to_one_frame_by_a_rotation() {
    // Direction 1 drives towards -x: moving from x = 100 to x = 70 is +30 m along travel.
    assert_eq!(to_common(Upper, 100.0, 14.0), (14.0, -100.0));
    assert_eq!(
        to_common(Upper, 70.0, 14.0).1 - to_common(Upper, 100.0, 14.0).1,
        30.0
    );
    // Direction 2 is rotated by 180 degrees first: (x, y) -> (-x, -y), then as direction 1.
    assert_eq!(to_common(Lower, 100.0, 27.0), (-27.0, 100.0));
    assert_eq!(
        to_common(Lower, 130.0, 27.0).1 - to_common(Lower, 100.0, 27.0).1,
        30.0
    );
    // A rotation keeps handedness: the driver's left is +lat in both directions. Direction 1's
    // left (heading -x, y down) is +y; direction 2's left (heading +x) is -y.
    assert!(to_common(Upper, 0.0, 15.0).0 > to_common(Upper, 0.0, 10.0).0);
    assert!(to_common(Lower, 0.0, 23.0).0 > to_common(Lower, 0.0, 27.0).0);
    for dir in [Upper, Lower] {
        let (lat, long) = to_common(dir, 123.5, -7.25);
        assert_eq!(to_image(dir, lat, long), (123.5, -7.25));
    }
}

/// Lateral centre per step of the lane change used below: 10.5 (lane id 2) to 14.5 (lane id
/// 3) across the marking at 12.5, frames = steps at 5 Hz.
const LLC_Y: [f64; 20] = [
    10.5, 10.5, 10.5, 10.5, 10.5, 10.5, 11.0, 11.5, 12.0, 13.0, 13.5, 14.0, 14.5, 14.5, 14.5, 14.5,
    14.5, 14.5, 14.5, 14.5,
];

/// Labels of that lane change, worked by hand (labels.rs explains the rule):
/// lane from the right: steps 0-8 lane 0, steps 9- lane 1 (y >= 12.5), crossing c = 9, LLC.
/// Slopes over the step and the next 4: s0 (10.5 x5) = 0, s1 (s1..s5 all 10.5) = 0,
/// s2..s11 > 0 (each window holds a rise; s11 = 14, 14.5, 14.5, 14.5, 14.5), s12.. = 0.
/// start = last step before 9 with slope <= 0 = 1; first step >= 9 with slope <= 0 is 12, so
/// end = 11: steps [1, 11) are LLC.
const LLC_LABELS: [u8; 20] = [0, 2, 2, 2, 2, 2, 2, 2, 2, 2, 2, 0, 0, 0, 0, 0, 0, 0, 0, 0];

fn lane_changer(id: u32, dir: DrivingDirection, ys: &[f64]) -> Vehicle {
    let sx = if dir == Upper { -1.0 } else { 1.0 };
    let centres: Vec<(f64, f64)> = ys
        .iter()
        .enumerate()
        .map(|(i, &y)| (200.0 + sx * 1.2 * i as f64, y))
        .collect();
    Vehicle::new(id, dir, 0, &centres)
}

fn labels_of(rec: &mmntp_data::Recording, track: usize) -> (Vec<u8>, Vec<f64>) {
    let index = RecordingIndex::new(rec, 5.0).unwrap();
    let config = mmntp_data::WindowConfig::default();
    let samples = mmntp_data::windows::track_samples(&index, &rec.tracks[track], &config);
    (samples.labels, samples.steps.lat)
}

#[test]
fn a_left_lane_change_is_llc_with_positive_lateral_motion_in_both_directions() {
    // Direction 1: y grows 10.5 -> 14.5, lane id 2 -> 3 (towards the median = left).
    // Direction 2: the same manoeuvre rotated by 180 degrees about y = 18.75: y = 37.5 - y1
    // shrinks 27 -> 23, lane id 6 -> 5, again towards the median, again left.
    let lower_y: Vec<f64> = LLC_Y.iter().map(|y| 37.5 - y).collect();
    let rec = recording(
        "llc",
        5.0,
        &UPPER_2,
        &LOWER_2,
        vec![
            lane_changer(1, Upper, &LLC_Y),
            lane_changer(2, Lower, &lower_y),
        ],
    );
    assert_eq!(rec.tracks[0].lane_id[0], 2);
    assert_eq!(rec.tracks[0].lane_id[19], 3);
    assert_eq!(rec.tracks[1].lane_id[0], 6);
    assert_eq!(rec.tracks[1].lane_id[19], 5);
    for track in 0..2 {
        let (labels, lat) = labels_of(&rec, track);
        assert_eq!(labels, LLC_LABELS, "track {track}");
        assert_eq!(lat[19] - lat[0], 4.0, "track {track}: +4 m lateral = left");
    }
}

#[test]
fn a_right_lane_change_is_rlc_frame_by_frame() {
    // The mirror image in time of the lateral profile: y = 25 - y_llc goes 14.5 -> 10.5
    // (lane id 3 -> 2: towards the right in direction 1). The crossing (y < 12.5) is again at
    // step 9 and every slope has the opposite sign, so the same steps [1, 11) are RLC.
    let ys: Vec<f64> = LLC_Y.iter().map(|y| 25.0 - y).collect();
    let rec = recording(
        "rlc",
        5.0,
        &UPPER_2,
        &LOWER_2,
        vec![lane_changer(1, Upper, &ys)],
    );
    let (labels, lat) = labels_of(&rec, 0);
    let expected: Vec<u8> = LLC_LABELS
        .iter()
        .map(|&m| if m == 2 { 1 } else { 0 })
        .collect();
    assert_eq!(labels, expected);
    assert_eq!(lat[19] - lat[0], -4.0);
}

#[test]
fn a_vehicle_with_two_lane_changes() {
    // Left as above (steps 0-16, at 14.5 from step 12), then back right: 14.0, 13.5, 13.0,
    // 12.0, 11.5, 11.0 (steps 17-22), then 10.5 to the end (32 steps). Lanes: 0 until step
    // 8, 1 for steps 9-19, 0 from step 20.
    // Slopes: s0, s1 = 0; s2..s11 > 0; s12 (14.5 x5) = 0; s13..s22 < 0; s23.. = 0.
    // LLC (c = 9): start 1; first non-positive slope at/after 9 is s12 -> end 11: [1, 11).
    // RLC (c = 20): last non-negative slope before 20 is s12 -> start 12; first non-negative
    // at/after 20 is s23 -> end 22: [12, 22). Step 11 stays LK.
    let mut ys: Vec<f64> = LLC_Y[..17].to_vec();
    ys.extend([14.0, 13.5, 13.0, 12.0, 11.5, 11.0]);
    ys.extend([10.5; 9]);
    assert_eq!(ys.len(), 32);
    let rec = recording(
        "two",
        5.0,
        &UPPER_2,
        &LOWER_2,
        vec![lane_changer(1, Upper, &ys)],
    );
    let (labels, _) = labels_of(&rec, 0);
    let mut expected = vec![0u8; 32];
    expected[1..11].fill(2);
    expected[12..22].fill(1);
    assert_eq!(labels, expected);
}

/// The SV test scene at one frame, direction 1, three 4 m lanes (markings 8, 12, 16, 20: lane
/// ids 2 = right, 3 = middle, 4 = left). The TV (id 1) is in the middle lane at x = 200.
/// Along travel (-x), "ahead" means smaller x.
fn sv_scene(tv_neighbours: [u32; 8], others: &[(u32, f64, f64, [u32; 8])]) -> Vec<Vehicle> {
    let mut tv = Vehicle::new(1, Upper, 10, &[(200.0, 14.0)]);
    tv.neighbours[0] = tv_neighbours;
    let mut all = vec![tv];
    for &(id, x, y, n) in others {
        let mut v = Vehicle::new(id, Upper, 10, &[(x, y)]);
        v.neighbours[0] = n;
        all.push(v);
    }
    all
}

const THREE_LANES: [f64; 4] = [8.0, 12.0, 16.0, 20.0];

fn svs_of(vehicles: Vec<Vehicle>) -> [u32; 8] {
    let rec = recording("sv", 5.0, &THREE_LANES, &[], vehicles);
    let index = RecordingIndex::new(&rec, 5.0).unwrap();
    index.surrounding_vehicles(&rec.tracks[0], 0)
}

/// Neighbour ids in highD column order: preceding, following, leftPreceding, leftAlongside,
/// leftFollowing, rightPreceding, rightAlongside, rightFollowing.
#[allow(clippy::too_many_arguments)] // one argument per highD neighbour column
fn ids(p: u32, f: u32, lp: u32, la: u32, lf: u32, rp: u32, ra: u32, rf: u32) -> [u32; 8] {
    let mut n = [0; 8];
    n[Neighbour::Preceding as usize] = p;
    n[Neighbour::Following as usize] = f;
    n[Neighbour::LeftPreceding as usize] = lp;
    n[Neighbour::LeftAlongside as usize] = la;
    n[Neighbour::LeftFollowing as usize] = lf;
    n[Neighbour::RightPreceding as usize] = rp;
    n[Neighbour::RightAlongside as usize] = ra;
    n[Neighbour::RightFollowing as usize] = rf;
    n
}

#[test]
fn alongside_vehicle_takes_the_side_slot_and_side_ids_fill_the_rest() {
    // Right alongside 2, right preceding 3, right following 4: rv 2, rpv 3, rfv 4.
    // Left alongside 5 with left preceding 6 and no left following: lv 5, lpv 6, lfv 0.
    let scene = sv_scene(
        ids(7, 8, 6, 5, 0, 3, 2, 4),
        &[
            (2, 201.0, 10.0, [0; 8]),
            (3, 180.0, 10.0, [0; 8]),
            (4, 215.0, 10.0, [0; 8]),
            (5, 199.0, 18.0, [0; 8]),
            (6, 170.0, 18.0, [0; 8]),
            (7, 170.0, 14.0, [0; 8]),
            (8, 230.0, 14.0, [0; 8]),
        ],
    );
    // Order pv, fv, rv, rpv, rfv, lv, lpv, lfv.
    assert_eq!(svs_of(scene), [7, 8, 2, 3, 4, 5, 6, 0]);
}

#[test]
fn without_alongside_the_closer_side_vehicle_and_its_own_neighbours_are_used() {
    // Right: preceding 3 is 20 m ahead (x 180), following 4 is 10 m behind (x 210): 4 is
    // closer, so rv = 4, and 4's own preceding (3) and following (9) are rpv, rfv.
    // Left: preceding 6 is 5 m ahead (x 195), following 7 is 30 m behind (x 230): lv = 6,
    // whose own preceding is none and own following is 7.
    let scene = sv_scene(
        ids(0, 0, 6, 0, 7, 3, 0, 4),
        &[
            (3, 180.0, 10.0, [0; 8]),
            (4, 210.0, 10.0, ids(3, 9, 0, 0, 0, 0, 0, 0)),
            (9, 240.0, 10.0, [0; 8]),
            (6, 195.0, 18.0, ids(0, 7, 0, 0, 0, 0, 0, 0)),
            (7, 230.0, 18.0, [0; 8]),
        ],
    );
    assert_eq!(svs_of(scene), [0, 0, 4, 3, 9, 6, 0, 7]);
}

#[test]
fn sides_are_filled_independently() {
    // Reference code: an empty right side left the left side empty too. Here the left side is
    // filled although the right one is empty (SPEC Deviation).
    let scene = sv_scene(ids(0, 0, 0, 5, 0, 0, 0, 0), &[(5, 200.0, 18.0, [0; 8])]);
    assert_eq!(svs_of(scene), [0, 0, 0, 0, 0, 5, 0, 0]);
    // And the right side with an empty left one.
    let scene = sv_scene(ids(0, 0, 0, 0, 0, 3, 0, 0), &[(3, 190.0, 10.0, [0; 8])]);
    assert_eq!(svs_of(scene), [0, 0, 3, 0, 0, 0, 0, 0]);
}

#[test]
fn ids_of_vehicles_not_in_the_frame_count_as_absent() {
    // Id 3 exists but only from frame 11; id 42 does not exist at all.
    let mut scene = sv_scene(ids(42, 0, 0, 0, 0, 0, 3, 0), &[]);
    scene.push(Vehicle::new(3, Upper, 11, &[(200.0, 10.0)]));
    assert_eq!(svs_of(scene), [0; 8]);
}

/// The feature scene (direction 1): TV id 1 at centre (200, 14) in the middle lane, moving at
/// vx = -30 (30 m/s along travel), vy = 0.5 (0.5 m/s to the left), ax = -1 (+1 along
/// travel), ay = 0.2. pv 8 at x 170 (30 m ahead), vx -28; fv 9 at x 240 (40 m behind),
/// vx -33; right side: 3 at x 180 (rpv candidate, vy 0.1, ax 0.5), 4 at x 210 (closer ->
/// rv, vy -0.3), 5 at x 230 (4's follower -> rfv); no left vehicles.
fn feature_scene() -> Vec<Vehicle> {
    let one = |id: u32, x: f64, y: f64, v: (f64, f64), a: (f64, f64), n: [u32; 8]| {
        let mut veh = Vehicle::new(id, Upper, 0, &[(x, y)]);
        veh.velocity = Some(vec![v]);
        veh.acceleration = Some(vec![a]);
        veh.neighbours[0] = n;
        veh
    };
    vec![
        one(
            1,
            200.0,
            14.0,
            (-30.0, 0.5),
            (-1.0, 0.2),
            ids(8, 9, 0, 0, 0, 3, 0, 4),
        ),
        one(8, 170.0, 14.0, (-28.0, 0.0), (0.0, 0.0), [0; 8]),
        one(9, 240.0, 14.0, (-33.0, 0.0), (0.0, 0.0), [0; 8]),
        one(3, 180.0, 10.0, (-30.0, 0.1), (0.5, 0.0), [0; 8]),
        one(
            4,
            210.0,
            10.0,
            (-30.0, -0.3),
            (0.0, 0.0),
            ids(3, 5, 0, 0, 0, 0, 0, 0),
        ),
        one(5, 230.0, 10.0, (-30.0, 0.0), (0.0, 0.0), [0; 8]),
    ]
}

/// Worked by hand from `feature_scene` (common frame: long = -x, lat = y, v_long = -vx ...):
const SCENE_FEATURES: [f64; FEATURES] = [
    1.0,  // left lane exists: middle lane of three
    1.0,  // right lane exists
    4.0,  // lane width 16 - 12
    30.0, // |long(pv) - long(tv)| = |-170 + 200|
    20.0, // rpv = 3 (4's preceding): |-180 + 200|
    40.0, // fv: |-240 + 200|
    2.0,  // left marking at lat 16, TV at 14
    4.0,  // rv = 4: |10 - 14|
    4.0,  // rfv = 5: |10 - 14|
    -2.0, // pv long velocity 28 - 30
    3.0,  // fv 33 - 30
    -0.5, // pv lat velocity 0 - 0.5
    -0.4, // rpv 0.1 - 0.5
    -0.8, // rv -0.3 - 0.5
    0.0,  // no lv: default
    1.0,  // TV long acceleration = -ax
    -1.5, // rpv long acceleration (-0.5) - TV's (1.0)
    0.2,  // TV lat acceleration = ay
];

fn features_of(rec: &mmntp_data::Recording) -> [f64; FEATURES] {
    let index = RecordingIndex::new(rec, 5.0).unwrap();
    let tv = &rec.tracks[0];
    let steps = index.steps(tv);
    let svs = index.surrounding_vehicles(tv, 0);
    index.features(tv, &steps, 0, &svs)
}

#[test]
fn the_18_features_of_a_hand_made_scene() {
    let rec = recording("f1", 5.0, &THREE_LANES, &[], feature_scene());
    let got = features_of(&rec);
    assert_eq!(got.len(), SCENE_FEATURES.len());
    for (i, (g, e)) in got.iter().zip(SCENE_FEATURES.iter()).enumerate() {
        assert!((g - e).abs() < 1e-12, "feature {i}: {g} != {e}");
    }
}

#[test]
fn direction_2_gives_the_same_features_for_the_rotated_scene() {
    // Rotate the whole scene by 180 degrees about (200, 22): x -> 400 - x, y -> 44 - y,
    // velocities and accelerations negated, markings 8, 12, 16, 20 -> 36, 32, 28, 24 (the
    // lower carriageway), direction 1 -> 2. A rotation changes nothing the driver sees.
    let mut scene = feature_scene();
    for v in &mut scene {
        v.direction = Lower;
        v.cx = v.cx.iter().map(|x| 400.0 - x).collect();
        v.cy = v.cy.iter().map(|y| 44.0 - y).collect();
        v.velocity = v
            .velocity
            .take()
            .map(|vs| vs.iter().map(|&(a, b)| (-a, -b)).collect());
        v.acceleration = v
            .acceleration
            .take()
            .map(|vs| vs.iter().map(|&(a, b)| (-a, -b)).collect());
    }
    let rec = recording("f2", 5.0, &[], &[24.0, 28.0, 32.0, 36.0], scene);
    let got = features_of(&rec);
    for (i, (g, e)) in got.iter().zip(SCENE_FEATURES.iter()).enumerate() {
        assert!((g - e).abs() < 1e-12, "feature {i}: {g} != {e}");
    }
}

#[test]
fn absent_svs_take_the_defaults() {
    // A lone TV in the rightmost lane (id 2, y 8..12) of the three-lane road, width 4 m.
    let tv = Vehicle::straight(1, Upper, 0, 1, 5.0, (200.0, 10.0), (-30.0, 0.0));
    let rec = recording("alone", 5.0, &THREE_LANES, &[], vec![tv]);
    let f = features_of(&rec);
    // left exists, right does not, width 4, 400 m to pv/rpv/fv, 2 m to the left marking (12),
    // 3 lane widths (12 m) to rv/rfv, zero relative velocities/accelerations.
    let expected = [
        1.0, 0.0, 4.0, 400.0, 400.0, 400.0, 2.0, 12.0, 12.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        0.0, 0.0,
    ];
    assert_eq!(f, expected);
}

#[test]
fn bad_tracks_and_missing_markings_are_errors_naming_recording_and_track() {
    let mut v = Vehicle::straight(7, Upper, 0, 3, 5.0, (200.0, 10.0), (-30.0, 0.0));
    v.cx[1] = f64::NAN;
    let rec = recording("nan", 5.0, &THREE_LANES, &[], vec![v]);
    let err = RecordingIndex::new(&rec, 5.0).unwrap_err();
    let text = err.to_string();
    assert!(
        text.contains("nan") && text.contains("track 7") && text.contains("frame 1"),
        "{text}"
    );

    let v = Vehicle::straight(7, Lower, 0, 3, 5.0, (200.0, 30.0), (30.0, 0.0));
    let rec = recording("nolower", 5.0, &THREE_LANES, &[], vec![v]);
    let err = RecordingIndex::new(&rec, 5.0).unwrap_err();
    assert!(matches!(err, DataError::LaneMarkings { .. }), "{err}");

    let mut rec = recording(
        "gap",
        5.0,
        &THREE_LANES,
        &[],
        vec![Vehicle::straight(
            7,
            Upper,
            0,
            3,
            5.0,
            (200.0, 10.0),
            (-30.0, 0.0),
        )],
    );
    rec.tracks[0].frame[2] = 5;
    assert!(RecordingIndex::new(&rec, 5.0).is_err());
}

#[test]
fn labelling_runs_on_steps_after_decimation() {
    // The same lane change recorded at 25 Hz, each step's lateral position held for its 5
    // frames (frames 0..100): the steps (frames 0, 5, ..) see exactly `LLC_Y`, so the labels
    // per step are `LLC_LABELS` although the lane id changes at frame 45.
    let ys: Vec<f64> = (0..100).map(|f| LLC_Y[f / 5]).collect();
    let rec = recording(
        "llc25",
        25.0,
        &UPPER_2,
        &LOWER_2,
        vec![lane_changer(1, Upper, &ys)],
    );
    assert_eq!(rec.tracks[0].lane_id[44], 2);
    assert_eq!(rec.tracks[0].lane_id[45], 3);
    let (labels, lat) = labels_of(&rec, 0);
    assert_eq!(lat.len(), 20);
    assert_eq!(labels, LLC_LABELS);
}

#[test]
fn lateral_slopes_worked_by_hand() {
    use mmntp_data::labels::lateral_slopes;
    // Window 5 over lat 0, 1, 2, 3, 4, 4:
    // s0: 0..4 -> 1. s1: 1, 2, 3, 4, 4 -> sum (t - 2)(y - 2.8) = 3.6 + 0.8 + 1.2 + 2.4 = 8,
    // sum (t - 2)^2 = 10 -> 0.8. s2: 2, 3, 4, 4 -> t mean 1.5, y mean 3.25:
    // (-1.5)(-1.25) + (-0.5)(-0.25) + (0.5)(0.75) + (1.5)(0.75) = 3.5, / 5 -> 0.7.
    // s3: 3, 4, 4 -> (-1)(-2/3) + (1)(1/3) = 1, / 2 -> 0.5. s4: 4, 4 -> 0. s5: one point -> 0.
    let slopes = lateral_slopes(&[0.0, 1.0, 2.0, 3.0, 4.0, 4.0], 5);
    let expected = [1.0, 0.8, 0.7, 0.5, 0.0, 0.0];
    assert_eq!(slopes.len(), expected.len());
    for (s, e) in slopes.iter().zip(expected) {
        assert!((s - e).abs() < 1e-12, "{slopes:?}");
    }
}

#[test]
fn label_ranges_at_track_ends_and_around_the_crossing() {
    use mmntp_data::labels::manoeuvre_labels;
    // Every slope points left: no non-pointing step before c = 2 (start 0) and none after
    // (end = the track's end): the whole track is LLC.
    assert_eq!(
        manoeuvre_labels(&[0, 0, 1, 1], &[1.0, 1.0, 1.0, 1.0]),
        [2, 2, 2, 2]
    );
    // Right change at c = 2; s0 (slope 0) is the last non-pointing step before it, so
    // start = 0; s3 is the first non-pointing step at/after c, so end = 2: [0, 2). The
    // crossing step itself ends up LK: the SPEC's "one step before" taken literally.
    assert_eq!(
        manoeuvre_labels(&[1, 1, 0, 0, 0], &[0.0, -1.0, -1.0, 0.0, 0.0]),
        [1, 1, 0, 0, 0]
    );
    // A crossing whose own slope points away: e = c = 2, end = 1; no non-pointing step
    // before c, start = 0: only step 0 is LLC.
    assert_eq!(manoeuvre_labels(&[0, 0, 1], &[1.0, 1.0, -1.0]), [2, 0, 0]);
    // Two left changes in a row (lanes 0 -> 1 -> 2) while moving left all along: both give
    // [0, 4), the later overwriting the earlier with the same label.
    assert_eq!(
        manoeuvre_labels(&[0, 0, 1, 1, 2, 2, 2], &[0.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0]),
        [2, 2, 2, 2, 0, 0, 0]
    );
}
