//! Split by track, balancing, statistics and determinism of `prepare` on generated highways.

use crate::pipeline_fixture;

use std::collections::{HashMap, HashSet};

use mmntp_data::dataset::encode_split;
use mmntp_data::{
    prepare, Dataset, PrepareConfig, Recording, Split, SplitConfig, SplitMethod, FEATURES, LK,
};
use pipeline_fixture::highway;

fn recordings() -> Vec<Recording> {
    vec![
        highway("a", 1, 160, 240.0, 25.0),
        highway("b", 2, 120, 180.0, 25.0),
    ]
}

fn key(set: &mmntp_data::WindowSet, w: usize) -> (u32, u32, i64) {
    (
        set.recording[w],
        set.track_id[w],
        set.last_observed_frame[w],
    )
}

fn lk_lc_future_steps(set: &mmntp_data::WindowSet) -> (usize, usize) {
    let mut lk = 0;
    let mut lc = 0;
    for w in 0..set.len() {
        for &m in set.future_labels(w) {
            if m == LK {
                lk += 1;
            } else {
                lc += 1;
            }
        }
    }
    (lk, lc)
}

#[test]
fn no_track_is_in_two_splits_and_track_fractions_are_70_10_20() {
    let recs = recordings();
    let config = PrepareConfig {
        split: SplitConfig {
            balance: false,
            ..SplitConfig::default()
        },
        ..PrepareConfig::default()
    };
    let data = prepare(&recs, &config).unwrap();
    let mut owner: HashMap<(u32, u32), Split> = HashMap::new();
    for split in Split::ALL {
        let set = data.split(split);
        for w in 0..set.len() {
            let previous = owner.insert((set.recording[w], set.track_id[w]), split);
            assert!(
                previous.is_none() || previous == Some(split),
                "track in two splits"
            );
        }
    }
    let count = |s: Split| owner.values().filter(|&&v| v == s).count() as f64;
    let n = owner.len() as f64;
    assert!(n > 200.0, "{n} tracks with windows");
    // Rounded to the nearest track.
    assert!((count(Split::Train) - 0.7 * n).abs() <= 1.0);
    assert!((count(Split::Val) - 0.1 * n).abs() <= 1.0);
    assert_eq!(
        count(Split::Train) + count(Split::Val) + count(Split::Test),
        n
    );
    // Unbalanced: every window of every track is somewhere.
    let all = mmntp_data::dataset::windows_of(&recs, &config.windows).unwrap();
    assert_eq!(
        data.train.len() + data.val.len() + data.test.len(),
        all.len()
    );

    let other_seed = PrepareConfig {
        split: SplitConfig {
            seed: 7,
            ..config.split.clone()
        },
        ..config.clone()
    };
    let other = prepare(&recs, &other_seed).unwrap();
    assert_ne!(
        other.train.track_id, data.train.track_id,
        "the seed changes the split"
    );
}

#[test]
fn balancing_keeps_all_lane_changes_and_evens_lk_and_lc_future_steps() {
    let recs = recordings();
    let balanced = prepare(&recs, &PrepareConfig::default()).unwrap();
    let unbalanced = prepare(
        &recs,
        &PrepareConfig {
            split: SplitConfig {
                balance: false,
                ..SplitConfig::default()
            },
            ..PrepareConfig::default()
        },
    )
    .unwrap();
    for split in [Split::Train, Split::Val] {
        let (b, u) = (balanced.split(split), unbalanced.split(split));
        let kept: HashSet<_> = (0..b.len()).map(|w| key(b, w)).collect();
        let lane_changes: Vec<_> = (0..u.len()).filter(|&w| u.has_lane_change(w)).collect();
        assert!(!lane_changes.is_empty(), "{split:?} has lane changes");
        for &w in &lane_changes {
            assert!(
                kept.contains(&key(u, w)),
                "{split:?} lost a lane-change window"
            );
        }
        assert!(b.len() < u.len(), "{split:?}: pure LK windows were dropped");
        // LK reaches LC and overshoots by less than one window's 25 steps (unless the
        // lane-change windows alone already hold more LK steps).
        let (lk, lc) = lk_lc_future_steps(b);
        assert!(lk >= lc && lk < lc + 25, "{split:?}: LK {lk} vs LC {lc}");
    }
    // The test split is not balanced: the same windows (only its normalised inputs differ,
    // since the training statistics do).
    assert!(balanced.test.track_id == unbalanced.test.track_id);
    assert!(balanced.test.last_observed_frame == unbalanced.test.last_observed_frame);
    assert!(balanced.test.inputs == unbalanced.test.inputs);
}

#[test]
fn statistics_cover_the_whole_training_split_and_normalise_it_to_unit_range() {
    let data = prepare(&recordings(), &PrepareConfig::default()).unwrap();
    let stats = &data.statistics;
    let train = &data.train;
    for f in 0..FEATURES {
        let values = train.inputs.iter().skip(f).step_by(FEATURES);
        let min = values.clone().copied().fold(f32::INFINITY, f32::min);
        let max = values.copied().fold(f32::NEG_INFINITY, f32::max);
        assert_eq!(
            (stats.input_min[f], stats.input_max[f]),
            (min, max),
            "feature {f}"
        );
    }
    for c in 0..2 {
        let values = train.targets.iter().skip(c).step_by(2);
        let min = values.clone().copied().fold(f32::INFINITY, f32::min);
        let max = values.copied().fold(f32::NEG_INFINITY, f32::max);
        assert_eq!((stats.target_min[c], stats.target_max[c]), (min, max));
    }
    assert_eq!(train.inputs_normalised.len(), train.inputs.len());
    assert!(train
        .inputs_normalised
        .iter()
        .all(|v| (0.0..=1.0).contains(v)));
    // Every lane is 3.75 m wide: a constant feature normalises to 0, not NaN.
    assert_eq!(stats.input_min[2], 3.75);
    assert_eq!(stats.input_max[2], 3.75);
    assert!(train
        .inputs_normalised
        .iter()
        .skip(2)
        .step_by(FEATURES)
        .all(|&v| v == 0.0));
    // Normalised targets go back to metres.
    let target = train.target(0);
    let back = stats.denormalise_targets(&stats.normalise_targets(target));
    assert_eq!(back.len(), target.len());
    for (a, b) in back.iter().zip(target) {
        assert!((a - b).abs() < 1e-4);
    }
}

fn split_bytes(data: &Dataset) -> Vec<Vec<u8>> {
    Split::ALL
        .iter()
        .map(|&s| encode_split(data, s).unwrap())
        .collect()
}

#[test]
fn preparation_does_not_depend_on_the_thread_count() {
    let recs = recordings();
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| prepare(&recs, &PrepareConfig::default()).unwrap())
    };
    let one = run(1);
    let two = run(2);
    assert!(split_bytes(&one) == split_bytes(&two), "bytes differ");
    assert_eq!(one.statistics, two.statistics);
    assert_eq!(one.meta(), two.meta());
}

#[test]
fn duplicate_recording_names_are_rejected() {
    let recs = vec![
        highway("a", 1, 5, 30.0, 25.0),
        highway("a", 2, 5, 30.0, 25.0),
    ];
    let err = prepare(&recs, &PrepareConfig::default()).unwrap_err();
    assert!(err.to_string().contains("\"a\""), "{err}");
}

#[test]
fn no_lane_changes_means_nothing_to_balance_with() {
    // Straight driving only: balancing keeps no training window (SPEC item 10 taken
    // literally), which is an error; without balancing the same recording prepares.
    let rec = pipeline_fixture::straight_traffic();
    let err = prepare(std::slice::from_ref(&rec), &PrepareConfig::default()).unwrap_err();
    assert!(
        matches!(err, mmntp_data::DataError::NoTrainingWindows),
        "{err}"
    );
    let unbalanced = PrepareConfig {
        split: SplitConfig {
            balance: false,
            ..SplitConfig::default()
        },
        ..PrepareConfig::default()
    };
    let data = prepare(&[rec], &unbalanced).unwrap();
    // 10 tracks of 60 steps, 16 windows each; 7 training tracks.
    assert_eq!(data.train.len(), 7 * 16);
    assert_eq!(data.train.len() + data.val.len() + data.test.len(), 160);
}

#[test]
fn the_cs_lstm_split_cuts_each_recording_at_70_and_80_percent_of_its_largest_id() {
    let recs = recordings();
    let config = |method| PrepareConfig {
        split: SplitConfig {
            balance: false,
            method,
            ..SplitConfig::default()
        },
        ..PrepareConfig::default()
    };
    let data = prepare(&recs, &config(SplitMethod::CsLstm)).unwrap();
    // The id ranges of each recording, by the rule written out: ids up to round(0.7 m) train,
    // up to round(0.8 m) val, where m is the recording's largest id.
    let expected = |r: u32, id: u32| {
        let m = recs[r as usize].tracks.iter().map(|t| t.id).max().unwrap() as f64;
        if id as f64 <= (0.7 * m).round() {
            Split::Train
        } else if id as f64 <= (0.8 * m).round() {
            Split::Val
        } else {
            Split::Test
        }
    };
    let mut per_split = [0usize; 3];
    for split in Split::ALL {
        let set = data.split(split);
        for w in 0..set.len() {
            assert_eq!(
                expected(set.recording[w], set.track_id[w]),
                split,
                "recording {} track {}",
                set.recording[w],
                set.track_id[w]
            );
            per_split[split as usize] += 1;
        }
    }
    assert!(per_split.iter().all(|&n| n > 0), "{per_split:?}");
    // The shuffled split of the same recordings breaks the id rule somewhere (so the test
    // above tells the two apart).
    let shuffled = prepare(&recs, &config(SplitMethod::Tracks)).unwrap();
    let breaks = Split::ALL.iter().any(|&split| {
        let set = shuffled.split(split);
        (0..set.len()).any(|w| expected(set.recording[w], set.track_id[w]) != split)
    });
    assert!(breaks, "the track shuffle happened to follow the id ranges");
    // The meta records the method; a meta.json without the field (older datasets) reads as
    // the track split.
    let meta = serde_json::to_value(data.meta()).unwrap();
    assert_eq!(meta["config"]["split"]["method"], "cs-lstm");
    let mut old = serde_json::to_value(&data.config.split).unwrap();
    old.as_object_mut().unwrap().remove("method");
    let old: SplitConfig = serde_json::from_value(old).unwrap();
    assert_eq!(old.method, SplitMethod::Tracks);
}
