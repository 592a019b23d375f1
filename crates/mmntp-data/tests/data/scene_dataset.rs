//! A prepared dataset's scene boxes (`SvTracks::scene_boxes`, from `surroundings.bin`): every
//! vehicle around a window, as `SceneIndex` gives them from the recordings, after a save and
//! a load; and datasets of an older format refused, naming the file.

use crate::pipeline_fixture;

use mmntp_data::dataset::{META_FILE, SURROUNDINGS_FILE};
use mmntp_data::scene::{SceneBox, SceneIndex};
use mmntp_data::split::SplitConfig;
use mmntp_data::{
    prepare, DataError, Dataset, DrivingDirection, Neighbour, PrepareConfig, WindowConfig,
    FORMAT_VERSION,
};
use pipeline_fixture::{recording, Vehicle, LOWER_2, UPPER_2};

/// Everything in train, nothing balanced away: every window of every track is kept.
fn keep_all() -> PrepareConfig {
    PrepareConfig {
        windows: WindowConfig::default(),
        split: SplitConfig {
            train: 1.0,
            val: 0.0,
            test: 0.0,
            balance: false,
            ..SplitConfig::default()
        },
    }
}

/// Axis-aligned overlap of two `[lat, long, length, width]` boxes (touching does not count).
fn overlap(a: [f32; 4], b: [f32; 4]) -> bool {
    (a[1] - b[1]).abs() < (a[2] + b[2]) / 2.0 && (a[0] - b[0]).abs() < (a[3] + b[3]) / 2.0
}

#[test]
fn a_vehicle_outside_the_eight_svs_collides_in_a_loaded_dataset() {
    // 25 Hz, steps every 5 frames. TV 1 (lower carriageway, +x at 30 m/s) from centre
    // (10, 23); its window ending at frame 70 has origin x = 10 + 30 * 2.8 = 94 and predicted
    // step t at frame 75 + 5 t, when the TV's true centre is (lat 0, long 6 (t + 1)).
    // Vehicle 2 is its one SV, 30 m ahead at the same speed. Vehicle 7 appears at frame 100
    // (step 5) at x = 132 in the TV's lane at the same speed: long 38 + 6 (t - 5), 2 m ahead
    // of the TV's true centre, so the two 5 m x 2 m boxes overlap at every step from 5 on.
    // It is in no SV slot (it was not there at the last observed step): the eight-SV boxes
    // see no collision, the scene boxes do.
    let mut tv = Vehicle::straight(
        1,
        DrivingDirection::Lower,
        0,
        250,
        25.0,
        (10.0, 23.0),
        (30.0, 0.0),
    );
    tv.set_neighbour_all(Neighbour::Preceding, 2);
    let lower = DrivingDirection::Lower;
    let rec = recording(
        "collide",
        25.0,
        &UPPER_2,
        &LOWER_2,
        vec![
            tv,
            Vehicle::straight(2, lower, 0, 250, 25.0, (40.0, 23.0), (30.0, 0.0)),
            Vehicle::straight(7, lower, 100, 150, 25.0, (132.0, 23.0), (30.0, 0.0)),
        ],
    );
    let dir = tempfile::tempdir().unwrap();
    prepare(&[rec], &keep_all())
        .unwrap()
        .save(dir.path())
        .unwrap();
    let data = Dataset::load(dir.path()).unwrap();
    let set = &data.train;
    let w = (0..set.len())
        .find(|&w| set.track_id[w] == 1 && set.last_observed_frame[w] == 70)
        .expect("the window of vehicle 1 ending at frame 70");
    let boxes = data
        .surroundings
        .scene_boxes(set, w)
        .expect("recording covered");
    assert_eq!(boxes.len(), 25);
    let tv_box = |t: usize| [0.0f32, 6.0 * (t as f32 + 1.0), 5.0, 2.0];
    for (t, step) in boxes.iter().enumerate() {
        let ahead = 36.0 + 6.0 * t as f32;
        assert!(
            step.iter()
                .any(|b| (b[1] - ahead).abs() < 1e-3 && b[0].abs() < 1e-3),
            "step {t}: vehicle 2 missing from {step:?}"
        );
        let svs: Vec<[f32; 4]> = (0..8).filter_map(|s| set.sv_box(w, t, s)).collect();
        assert_eq!(svs.len(), 1, "step {t}");
        assert!(!svs.iter().any(|&b| overlap(b, tv_box(t))), "step {t}");
        let colliding: Vec<&SceneBox> = step.iter().filter(|&&b| overlap(b, tv_box(t))).collect();
        if t < 5 {
            assert_eq!(step.len(), 1, "step {t}: {step:?}");
            assert!(colliding.is_empty(), "step {t}");
        } else {
            assert_eq!(step.len(), 2, "step {t}: {step:?}");
            let b = colliding.first().expect("vehicle 7 overlaps the TV");
            assert!(
                (b[1] - (38.0 + 6.0 * (t as f32 - 5.0))).abs() < 1e-3,
                "{b:?}"
            );
        }
    }
}

/// The boxes of each step in one order, compared by their bits.
fn sorted_bits(boxes: Vec<Vec<SceneBox>>) -> Vec<Vec<[u32; 4]>> {
    boxes
        .into_iter()
        .map(|step| {
            let mut bits: Vec<[u32; 4]> = step.iter().map(|b| b.map(f32::to_bits)).collect();
            bits.sort_unstable();
            bits
        })
        .collect()
}

#[test]
fn loaded_scene_boxes_are_those_of_the_recordings_bit_for_bit() {
    let recordings = [
        pipeline_fixture::highway("a", 3, 60, 90.0, 25.0),
        pipeline_fixture::highway("b", 4, 50, 80.0, 25.0),
    ];
    let config = PrepareConfig::default();
    let dir = tempfile::tempdir().unwrap();
    prepare(&recordings, &config)
        .unwrap()
        .save(dir.path())
        .unwrap();
    let data = Dataset::load(dir.path()).unwrap();
    let scene = SceneIndex::new(&recordings, &config.windows).unwrap();
    let (mut checked, mut beyond_svs) = (0usize, 0usize);
    for set in [&data.train, &data.val, &data.test] {
        for w in (0..set.len()).step_by(5) {
            let from_data = data.surroundings.scene_boxes(set, w).unwrap();
            let from_recordings = scene.boxes(set, w).unwrap();
            beyond_svs += from_data
                .iter()
                .enumerate()
                .filter(|(t, step)| {
                    step.len() > (0..8).filter(|&s| set.sv_box(w, *t, s).is_some()).count()
                })
                .count();
            assert_eq!(
                sorted_bits(from_data),
                sorted_bits(from_recordings),
                "window {w}"
            );
            checked += 1;
        }
    }
    assert!(checked > 50, "{checked} windows");
    assert!(beyond_svs > 0, "no step with more vehicles than the SVs");
}

#[test]
fn a_dataset_of_the_previous_format_is_refused_naming_the_file() {
    let recordings = [pipeline_fixture::highway("a", 3, 40, 60.0, 25.0)];
    let dir = tempfile::tempdir().unwrap();
    prepare(&recordings, &PrepareConfig::default())
        .unwrap()
        .save(dir.path())
        .unwrap();
    let advice = "prepared by an older mmntp: run mmntp prepare again";
    // meta.json of format 5.
    let meta = dir.path().join(META_FILE);
    let json = std::fs::read_to_string(&meta).unwrap();
    let old = json.replacen(
        &format!("\"format_version\": {FORMAT_VERSION}"),
        &format!("\"format_version\": {}", FORMAT_VERSION - 1),
        1,
    );
    assert_ne!(old, json);
    std::fs::write(&meta, &old).unwrap();
    let err = Dataset::load(dir.path()).unwrap_err();
    assert!(
        matches!(&err, DataError::FormatVersion { path, .. } if path == &meta),
        "{err}"
    );
    let text = err.to_string();
    assert!(
        text.contains("meta.json") && text.contains(advice),
        "{text}"
    );
    // A format-5 surroundings.bin beside a current meta.json: named too.
    std::fs::write(&meta, &json).unwrap();
    let surroundings = dir.path().join(SURROUNDINGS_FILE);
    let mut bytes = std::fs::read(&surroundings).unwrap();
    bytes[8..12].copy_from_slice(&(FORMAT_VERSION - 1).to_le_bytes());
    std::fs::write(&surroundings, bytes).unwrap();
    let text = Dataset::load(dir.path()).unwrap_err().to_string();
    assert!(
        text.contains(SURROUNDINGS_FILE) && text.contains(advice),
        "{text}"
    );
}
