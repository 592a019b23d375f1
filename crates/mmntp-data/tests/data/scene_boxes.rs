//! Every vehicle around a window's target at each predicted step (`SceneIndex`), worked by
//! hand on straight constant-speed traffic.

use crate::pipeline_fixture;

use mmntp_data::dataset::windows_of;
use mmntp_data::scene::SceneIndex;
use mmntp_data::{DrivingDirection, Neighbour, WindowConfig};
use pipeline_fixture::{recording, Vehicle, LOWER_2, UPPER_2};

use DrivingDirection::{Lower, Upper};

fn has(boxes: &[[f32; 4]], expected: [f32; 4]) -> bool {
    boxes
        .iter()
        .any(|b| b.iter().zip(&expected).all(|(a, e)| (a - e).abs() < 1e-3))
}

#[test]
fn scene_boxes_hold_every_vehicle_present_not_only_the_eight_svs() {
    // 25 Hz, steps every 5 frames. TV 1 (lower carriageway, +x at 30 m/s) from centre
    // (10, 23); window 0 observes frames 0..=70, so its origin is x = 10 + 30 * 2.8 = 94 and
    // predicted step t is frame 75 + 5 t, when the TV's true long is 6 (t + 1).
    // Vehicle 2: its preceding vehicle (the one SV), 30 m ahead at the same speed: long
    // 36 + 6 t, lat 0. Vehicle 5: same direction, one lane to the right (y 27, lat -4),
    // appears at frame 100 (step 5) at x = 150: long 56 at step 5, never an SV.
    // Vehicle 6: other carriageway (y 10.5, lat -(10.5 - 23) = 12.5), -x at 30 m/s from
    // x = 200: at frame 75 + 5 t it is at x = 110 - 6 t, long 16 - 6 t, which is
    // 10 - 12 t from the TV's true long: within 100 m up to step 9 (-98), not at step 10.
    let mut tv = Vehicle::straight(1, Lower, 0, 250, 25.0, (10.0, 23.0), (30.0, 0.0));
    tv.set_neighbour_all(Neighbour::Preceding, 2);
    let rec = recording(
        "scene",
        25.0,
        &UPPER_2,
        &LOWER_2,
        vec![
            tv,
            Vehicle::straight(2, Lower, 0, 250, 25.0, (40.0, 23.0), (30.0, 0.0)),
            Vehicle::straight(5, Lower, 100, 150, 25.0, (150.0, 27.0), (30.0, 0.0)),
            Vehicle::straight(6, Upper, 0, 250, 25.0, (200.0, 10.5), (-30.0, 0.0)),
        ],
    );
    let config = WindowConfig::default();
    let recordings = [rec];
    let windows = windows_of(&recordings, &config).unwrap();
    let w = (0..windows.len())
        .find(|&w| windows.track_id[w] == 1 && windows.last_observed_frame[w] == 70)
        .expect("window 0 of vehicle 1");
    let scene = SceneIndex::new(&recordings, &config).unwrap();
    let boxes = scene.boxes(&windows, w).unwrap();
    assert_eq!(boxes.len(), 25);
    // Step 0: vehicles 2 and 6; vehicle 5 has not appeared; the TV itself never is listed.
    assert_eq!(boxes[0].len(), 2, "{:?}", boxes[0]);
    assert!(has(&boxes[0], [0.0, 36.0, 5.0, 2.0]));
    assert!(has(&boxes[0], [12.5, 16.0, 5.0, 2.0]));
    assert_eq!(boxes[4].len(), 2);
    // Step 5: vehicle 5 too.
    assert_eq!(boxes[5].len(), 3);
    assert!(has(&boxes[5], [-4.0, 56.0, 5.0, 2.0]));
    assert!(has(&boxes[5], [0.0, 66.0, 5.0, 2.0]));
    // Vehicle 6 within range at step 9 (long 16 - 54 = -38), out of it at step 10.
    assert!(has(&boxes[9], [12.5, -38.0, 5.0, 2.0]));
    assert_eq!(boxes[10].len(), 2);
    assert!(!boxes[10].iter().any(|b| b[0] > 10.0));
    // The eight-SV boxes of the same window hold vehicle 2 only, at the same place.
    for (t, step) in boxes.iter().enumerate() {
        let svs: Vec<[f32; 4]> = (0..8).filter_map(|s| windows.sv_box(w, t, s)).collect();
        assert_eq!(svs.len(), 1);
        assert!(has(step, svs[0]), "step {t}: {:?}", svs[0]);
    }
}

#[test]
fn scene_boxes_match_the_sv_boxes_on_a_generated_highway() {
    // Independent of the hand case: on a generated two-way highway every SV box a window
    // stores is among its scene boxes at the same step (or out of range), and the scene has
    // more vehicles than the eight SVs somewhere.
    let recordings = [pipeline_fixture::highway("h", 3, 80, 120.0, 25.0)];
    let config = WindowConfig::default();
    let windows = windows_of(&recordings, &config).unwrap();
    let scene = SceneIndex::new(&recordings, &config).unwrap();
    let mut more = 0usize;
    for w in (0..windows.len()).step_by(7) {
        let boxes = scene.boxes(&windows, w).unwrap();
        let mut truth_long = 0.0f32;
        for (t, step) in boxes.iter().enumerate() {
            truth_long += windows.target(w)[2 * t + 1];
            let svs: Vec<[f32; 4]> = (0..8).filter_map(|s| windows.sv_box(w, t, s)).collect();
            for sv in &svs {
                if (sv[1] - truth_long).abs() < 99.0 {
                    assert!(has(step, *sv), "window {w} step {t}: {sv:?}");
                }
            }
            more += (step.len() > svs.len()) as usize;
        }
    }
    assert!(more > 0);
}
