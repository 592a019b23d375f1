//! Streaming preparation (one recording at a time) against the in-memory `prepare`: the same
//! files, byte for byte, and errors instead of mixed datasets.

use crate::pipeline_fixture;

use std::fs;
use std::path::Path;

use mmntp_data::{
    prepare, prepare_into, DataError, Dataset, DatasetBuilder, PrepareConfig, Recording,
    SplitConfig, SplitMethod,
};
use pipeline_fixture::highway;

fn recordings() -> Vec<Recording> {
    let synthetic = mmntp_data::simulate(
        &mmntp_data::SimulationConfig {
            minutes: 0.5,
            seed: 5,
            ..mmntp_data::SimulationConfig::default()
        },
        "03",
    )
    .unwrap()
    .recording;
    vec![
        highway("01", 21, 90, 150.0, 25.0),
        highway("02", 22, 60, 120.0, 25.0),
        synthetic,
    ]
}

/// Every file of a dataset directory, by name.
fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out: Vec<(String, Vec<u8>)> = fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            (
                e.file_name().into_string().unwrap(),
                fs::read(e.path()).unwrap(),
            )
        })
        .collect();
    out.sort();
    out
}

fn assert_same_as_in_memory(recs: &[Recording], config: &PrepareConfig) {
    let dir = tempfile::tempdir().unwrap();
    let in_memory = prepare(recs, config).unwrap();
    in_memory.save(&dir.path().join("memory")).unwrap();
    let meta = prepare_into(
        recs.len(),
        |k| Ok(&recs[k]),
        config,
        &dir.path().join("stream"),
    )
    .unwrap();
    // The streaming writer also lists every file's length and checksum; the rest is equal.
    assert!(!meta.files.is_empty());
    let mut without_files = meta.clone();
    without_files.files.clear();
    assert_eq!(without_files, in_memory.meta());
    let (memory, stream) = (
        files(&dir.path().join("memory")),
        files(&dir.path().join("stream")),
    );
    assert_eq!(
        memory.iter().map(|f| &f.0).collect::<Vec<_>>(),
        [
            "meta.json",
            "surroundings.bin",
            "test.bin",
            "train.bin",
            "val.bin"
        ]
    );
    assert_eq!(
        stream.iter().map(|f| &f.0).collect::<Vec<_>>(),
        memory.iter().map(|f| &f.0).collect::<Vec<_>>(),
        "the streamed directory holds the same files"
    );
    for ((name, a), (_, b)) in memory.iter().zip(&stream) {
        assert!(a == b, "{name} differs ({} and {} bytes)", a.len(), b.len());
    }
    // NaN boxes make `==` on window sets useless: compare the float arrays bit for bit.
    let loaded = Dataset::load(&dir.path().join("stream")).unwrap();
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    for split in mmntp_data::Split::ALL {
        let (a, b) = (in_memory.split(split), loaded.split(split));
        assert_eq!(bits(&a.sv_boxes), bits(&b.sv_boxes));
        assert_eq!(bits(&a.inputs_normalised), bits(&b.inputs_normalised));
        assert_eq!(bits(&a.inputs), bits(&b.inputs));
        assert_eq!(bits(&a.targets), bits(&b.targets));
        assert_eq!((&a.recording, &a.track_id), (&b.recording, &b.track_id));
        assert_eq!(a.last_observed_frame, b.last_observed_frame);
    }
    assert_eq!(loaded.statistics, in_memory.statistics);
    assert_eq!(loaded.surroundings, in_memory.surroundings);
}

#[test]
fn streaming_writes_the_in_memory_datasets_files_balanced_or_not() {
    let recs = recordings();
    let balanced = PrepareConfig::default();
    let unbalanced = PrepareConfig {
        split: SplitConfig {
            balance: false,
            seed: 9,
            ..SplitConfig::default()
        },
        ..PrepareConfig::default()
    };
    let data = prepare(&recs, &balanced).unwrap();
    // The comparison means something only if balancing dropped windows and every split
    // holds windows of several recordings.
    let all = prepare(&recs, &unbalanced).unwrap();
    assert!(data.train.len() < all.train.len());
    for set in [&data.train, &data.test] {
        let mut seen = set.recording.clone();
        seen.dedup();
        assert!(seen.len() >= 2, "windows of {} recordings", seen.len());
    }
    assert_same_as_in_memory(&recs, &balanced);
    assert_same_as_in_memory(&recs, &unbalanced);
    assert_same_as_in_memory(
        &recs,
        &PrepareConfig {
            split: SplitConfig {
                seed: 3,
                ..SplitConfig::default()
            },
            ..PrepareConfig::default()
        },
    );
    assert_same_as_in_memory(
        &recs,
        &PrepareConfig {
            split: SplitConfig {
                method: SplitMethod::CsLstm,
                ..SplitConfig::default()
            },
            ..PrepareConfig::default()
        },
    );
}

#[test]
fn the_exid_split_puts_the_test_recordings_in_test_both_ways() {
    // The three recordings named as exiD's: 39 is a test recording, 40 and 62 train and val.
    let mut recs = recordings();
    for (rec, name) in recs.iter_mut().zip(["39", "40", "62"]) {
        rec.name = name.to_string();
    }
    let config = PrepareConfig {
        split: SplitConfig {
            method: SplitMethod::Exid,
            balance: false,
            ..SplitConfig::default()
        },
        ..PrepareConfig::default()
    };
    let dataset = prepare(&recs, &config).unwrap();
    let name = |split: &mmntp_data::WindowSet, w: usize| {
        dataset.recordings[split.recording[w] as usize].as_str()
    };
    assert!(!dataset.test.is_empty() && !dataset.val.is_empty());
    assert!((0..dataset.test.len()).all(|w| name(&dataset.test, w) == "39"));
    for split in [&dataset.train, &dataset.val] {
        assert!((0..split.len()).all(|w| name(split, w) != "39"));
    }
    assert_same_as_in_memory(&recs, &config);
    // A recording outside the protocol is refused, in memory and streaming.
    recs[2].name = "75".into();
    let err = prepare(&recs, &config).unwrap_err().to_string();
    assert!(err.contains("\"75\""), "{err}");
    let dir = tempfile::tempdir().unwrap();
    assert!(prepare_into(recs.len(), |k| Ok(&recs[k]), &config, &dir.path().join("d")).is_err());
}

#[test]
fn a_recording_changed_between_the_passes_is_an_error_and_nothing_is_written() {
    let recs = recordings();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("data");
    let mut calls = 0;
    let err = prepare_into(
        recs.len(),
        |k| {
            calls += 1;
            let mut rec = recs[k].clone();
            // The second pass sees recording 02 with one position moved.
            if calls > recs.len() && k == 1 {
                rec.tracks[0].x[0] += 1.0;
            }
            Ok(rec)
        },
        &PrepareConfig::default(),
        &out,
    )
    .unwrap_err();
    match &err {
        DataError::RecordingChanged { recording, .. } => assert_eq!(recording, "02"),
        other => panic!("{other}"),
    }
    assert!(
        !out.exists(),
        "the directory made for the dataset is removed again"
    );
}

#[test]
fn every_surveyed_recording_must_be_added_and_names_must_differ() {
    let recs = recordings();
    let dir = tempfile::tempdir().unwrap();
    let mut builder = DatasetBuilder::new(&PrepareConfig::default()).unwrap();
    for rec in &recs {
        builder.survey(rec).unwrap();
    }
    assert_eq!(builder.recordings(), 3);
    let mut writer = builder.plan().unwrap().write_to(dir.path()).unwrap();
    writer.add(&recs[0]).unwrap();
    // Out of order: recording 03 where 02 is due.
    assert!(matches!(
        writer.add(&recs[2]),
        Err(DataError::RecordingChanged { .. })
    ));
    let err = writer.finish().unwrap_err();
    assert!(err.to_string().contains("1 of 3"), "{err}");
    // The directory existed before: it stays, without a trace of the attempt.
    assert!(files(dir.path()).is_empty());

    // The same recording twice, under any name, would put its vehicles in several splits.
    let mut builder = DatasetBuilder::new(&PrepareConfig::default()).unwrap();
    builder.survey(&recs[0]).unwrap();
    assert!(matches!(
        builder.survey(&recs[0]),
        Err(DataError::InvalidConfig { .. })
    ));
    // Two recordings under one name are refused too; under two names they plan.
    let mut builder = DatasetBuilder::new(&PrepareConfig::default()).unwrap();
    builder.survey(&recs[0]).unwrap();
    builder.survey(&recs[1]).unwrap();
    builder.rename(1, recs[0].name.clone());
    assert!(matches!(
        builder.plan(),
        Err(DataError::InvalidConfig { .. })
    ));
    let mut builder = DatasetBuilder::new(&PrepareConfig::default()).unwrap();
    builder.survey(&recs[0]).unwrap();
    builder.survey(&recs[1]).unwrap();
    assert!(builder.plan().is_ok());
}

#[test]
fn no_training_windows_writes_nothing() {
    // Straight driving only: balancing keeps no training window.
    let short = pipeline_fixture::straight_traffic();
    let dir = tempfile::tempdir().unwrap();
    let err = prepare_into(1, |_| Ok(&short), &PrepareConfig::default(), dir.path()).unwrap_err();
    assert!(matches!(err, DataError::NoTrainingWindows), "{err}");
    assert!(files(dir.path()).is_empty());
}
