//! The observation of every vehicle at one frame (`at_frame`, what `mmntp predict` feeds the
//! model) against the training windows built by the pipeline (`windows_of`): at the last
//! observed frame of every window, the same raw features and the same last displacement.

use crate::pipeline_fixture;

use mmntp_data::at_frame::{eligible_frames, windows_at};
use mmntp_data::dataset::windows_of;
use mmntp_data::{DrivingDirection, RecordingIndex, WindowConfig, FEATURES};
use pipeline_fixture::{recording, straight_traffic, Vehicle, LOWER_2, UPPER_2};

use DrivingDirection::{Lower, Upper};

fn twenty_five_hz() -> mmntp_data::Recording {
    // Frames that are not on the 5 Hz grid at the start (1..) and a track one step too short
    // for a full window (1..=224), as in `pipeline_windows.rs`.
    recording(
        "ends",
        25.0,
        &UPPER_2,
        &LOWER_2,
        vec![
            Vehicle::straight(1, Lower, 0, 250, 25.0, (10.0, 23.0), (30.0, 0.0)),
            Vehicle::straight(2, Lower, 1, 225, 25.0, (10.0, 27.0), (30.0, 0.5)),
            Vehicle::straight(3, Upper, 1, 224, 25.0, (400.0, 10.5), (-30.0, 0.0)),
        ],
    )
}

#[test]
fn every_window_is_found_at_its_last_observed_frame() {
    let config = WindowConfig::default();
    for rec in [twenty_five_hz(), straight_traffic()] {
        let set = windows_of(std::slice::from_ref(&rec), &config).unwrap();
        assert!(!set.is_empty(), "{}: the fixture has windows", rec.name);
        let index = RecordingIndex::new(&rec, config.step_rate).unwrap();
        let n = config.observed * FEATURES;
        for w in 0..set.len() {
            let frame = set.last_observed_frame[w];
            let id = set.track_id[w];
            let at = windows_at(&index, &config, frame, Some(id));
            assert_eq!(at.len(), 1, "{}: vehicle {id} at frame {frame}", rec.name);
            let got: Vec<f32> = at[0].features.iter().flatten().copied().collect();
            assert_eq!(
                got,
                set.inputs[w * n..(w + 1) * n],
                "features of window {w}"
            );
            let h = set.history(w);
            assert_eq!(at[0].last_displacement, [h[h.len() - 2], h[h.len() - 1]]);
            assert_eq!(at[0].rows.len(), config.observed);
            // Without the vehicle filter the window is among all of that frame's.
            let all = windows_at(&index, &config, frame, None);
            assert!(all.iter().any(|o| o.track.id == id));
        }
    }
}

#[test]
fn a_vehicle_needs_the_observed_history_on_the_step_grid() {
    let rec = twenty_five_hz();
    let config = WindowConfig::default();
    let index = RecordingIndex::new(&rec, config.step_rate).unwrap();
    assert_eq!(index.decimation, 5);
    // Track 2 starts at frame 1: its first step is frame 5, its 15th frame 5 + 14 * 5 = 75;
    // its last row is frame 225, on the grid.
    let track = rec.tracks.iter().find(|t| t.id == 2).unwrap();
    assert_eq!(eligible_frames(track, 5, config.observed), Some((75, 225)));
    assert_eq!(windows_at(&index, &config, 70, Some(2)).len(), 0);
    assert_eq!(windows_at(&index, &config, 75, Some(2)).len(), 1);
    // Off the grid no vehicle has a step.
    assert!(windows_at(&index, &config, 76, None).is_empty());
    // At frame 75 tracks 1 (from 0), 2 and 3 (both from 1) all have 15 steps.
    let ids: Vec<u32> = windows_at(&index, &config, 75, None)
        .iter()
        .map(|o| o.track.id)
        .collect();
    assert_eq!(ids, vec![1, 2, 3]);
}
