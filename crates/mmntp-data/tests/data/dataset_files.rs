//! The dataset directory (round trip, version and corruption errors) and the NPZ export.

use crate::pipeline_fixture;

use std::fs;
use std::path::Path;
use std::process::Command;

use mmntp_data::dataset::{encode_split, META_FILE};
use mmntp_data::{export_npz, prepare, DataError, Dataset, PrepareConfig, Split, FORMAT_VERSION};
use pipeline_fixture::highway;

fn dataset() -> Dataset {
    let recs = vec![
        highway("01", 11, 90, 150.0, 25.0),
        highway("02", 12, 60, 120.0, 25.0),
    ];
    prepare(&recs, &PrepareConfig::default()).unwrap()
}

fn split_bytes(data: &Dataset) -> Vec<Vec<u8>> {
    Split::ALL
        .iter()
        .map(|&s| encode_split(data, s).unwrap())
        .collect()
}

#[test]
fn dataset_directory_round_trips_bit_exactly() {
    let data = dataset();
    assert!(!data.train.is_empty() && !data.test.is_empty());
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("prepared");
    data.save(&path).unwrap();
    let mut names: Vec<String> = fs::read_dir(&path)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    names.sort();
    // Nothing but the four files: the temporary files were renamed into place.
    assert_eq!(
        names,
        [
            "meta.json",
            "surroundings.bin",
            "test.bin",
            "train.bin",
            "val.bin"
        ]
    );
    // The streamed file is byte for byte the in-memory encoding.
    for split in Split::ALL {
        let file = fs::read(Dataset::split_path(&path, split)).unwrap();
        assert!(file == encode_split(&data, split).unwrap(), "{split:?}");
    }
    let back = Dataset::load(&path).unwrap();
    assert!(
        split_bytes(&back) == split_bytes(&data),
        "split bytes differ"
    );
    // NaN boxes make `==` on the sets useless; compare bit patterns of the floats.
    for split in Split::ALL {
        let (a, b) = (data.split(split), back.split(split));
        assert_eq!(bits(&a.sv_boxes), bits(&b.sv_boxes));
        assert_eq!(bits(&a.inputs_normalised), bits(&b.inputs_normalised));
        assert_eq!(a.origin_x, b.origin_x);
        assert_eq!(a.labels, b.labels);
        assert_eq!(bits(&a.last_velocity), bits(&b.last_velocity));
    }
    // The fixture is highD-like, so every window keeps its recorded velocity.
    assert!((0..data.test.len()).all(|w| data.test.recorded_velocity(w).is_some()));
    assert_eq!(back.statistics, data.statistics);
    assert_eq!(back.config, data.config);
    assert_eq!(back.recordings, data.recordings);
    let meta = Dataset::load_meta(&path).unwrap();
    assert_eq!(meta.format_version, FORMAT_VERSION);
    assert_eq!(meta.counts[0].windows, data.train.len());
    let steps: usize = meta.counts[0].future_steps.iter().sum();
    assert_eq!(steps, data.train.len() * 25);
}

/// Bytes of all files in a directory.
fn directory_bytes(dir: &Path) -> u64 {
    fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().metadata().unwrap().len())
        .sum()
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn boxes_and_shared_steps_are_not_stored_per_window() {
    let data = dataset();
    let dir = tempfile::tempdir().unwrap();
    data.save(dir.path()).unwrap();
    // The boxes alone, as floats, outweigh the whole directory: they are rebuilt on load
    // from `surroundings.bin` (each SV's centres once), and so are the shared steps.
    let boxes: usize = Split::ALL
        .iter()
        .map(|&s| data.split(s).sv_boxes.len() * 4)
        .sum();
    let on_disk = directory_bytes(dir.path());
    assert!(
        (on_disk as usize) < boxes,
        "{on_disk} bytes on disk, {boxes} bytes of boxes"
    );
    assert!(!data.surroundings.is_empty());
}

#[test]
fn edited_windows_still_round_trip_bit_exactly() {
    // Values the compact form cannot derive (a moved box, a normalised input that is not the
    // statistics' value, a step that breaks the overlap with the previous window) are
    // stored as they are.
    let mut data = dataset();
    let train = &mut data.train;
    assert!(train.len() > 3);
    let per_window = train.predicted * 8 * 4;
    let slot = (0..train.sv_boxes.len())
        .find(|&i| !train.sv_boxes[i].is_nan())
        .unwrap();
    train.sv_boxes[slot] += 0.5;
    train.sv_boxes[per_window + 3] = 7.0;
    train.inputs_normalised[5] = -3.0;
    let step = train.observed * 18 + 4;
    train.inputs[step] += 1.0;
    train.targets[2 * train.predicted + 1] = 123.0;
    train.labels[2 * 40 + 39] = 2;
    let dir = tempfile::tempdir().unwrap();
    data.save(dir.path()).unwrap();
    let back = Dataset::load(dir.path()).unwrap();
    for split in Split::ALL {
        let (a, b) = (data.split(split), back.split(split));
        assert_eq!(bits(&a.sv_boxes), bits(&b.sv_boxes), "{split:?}");
        assert_eq!(bits(&a.inputs), bits(&b.inputs), "{split:?}");
        assert_eq!(bits(&a.inputs_normalised), bits(&b.inputs_normalised));
        assert_eq!(bits(&a.history), bits(&b.history), "{split:?}");
        assert_eq!(bits(&a.targets), bits(&b.targets), "{split:?}");
        assert_eq!(a.labels, b.labels, "{split:?}");
        assert_eq!(a.sv_ids, b.sv_ids, "{split:?}");
    }
    assert_eq!(back.surroundings, data.surroundings);
}

#[test]
fn another_format_version_of_the_surroundings_file_is_named() {
    let (dir, _) = saved();
    let path = dir.path().join("surroundings.bin");
    let mut bytes = fs::read(&path).unwrap();
    bytes[8..12].copy_from_slice(&1u32.to_le_bytes());
    fs::write(&path, &bytes).unwrap();
    let err = Dataset::load(dir.path()).unwrap_err();
    assert!(
        matches!(&err, DataError::FormatVersion { path: p, found: 1, .. } if p == &path),
        "{err}"
    );
}

fn saved() -> (tempfile::TempDir, Dataset) {
    let data = dataset();
    let dir = tempfile::tempdir().unwrap();
    data.save(dir.path()).unwrap();
    (dir, data)
}

#[test]
fn another_format_version_is_a_clear_error_naming_the_file() {
    let (dir, _) = saved();
    let train = dir.path().join("train.bin");
    let mut bytes = fs::read(&train).unwrap();
    bytes[8..12].copy_from_slice(&99u32.to_le_bytes());
    fs::write(&train, &bytes).unwrap();
    let err = Dataset::load(dir.path()).unwrap_err();
    match &err {
        DataError::FormatVersion {
            path,
            found,
            expected,
        } => {
            assert_eq!(path, &train);
            assert_eq!((*found, *expected), (99, FORMAT_VERSION));
        }
        other => panic!("wrong error {other}"),
    }
    let text = err.to_string();
    assert!(
        text.contains("train.bin")
            && text.contains("99")
            && text.contains(&FORMAT_VERSION.to_string()),
        "{text}"
    );

    let meta = dir.path().join(META_FILE);
    let json = fs::read_to_string(&meta).unwrap();
    let json = json.replacen(
        &format!("\"format_version\": {FORMAT_VERSION}"),
        "\"format_version\": 7",
        1,
    );
    fs::write(&meta, json).unwrap();
    let err = Dataset::load(dir.path()).unwrap_err();
    assert!(
        matches!(&err, DataError::FormatVersion { path, found: 7, .. } if path == &meta),
        "{err}"
    );
}

fn load_error(dir: &Path) -> String {
    let err = Dataset::load(dir).unwrap_err();
    assert!(
        matches!(
            err,
            DataError::CorruptDataset { .. } | DataError::NotADataset { .. }
        ),
        "{err}"
    );
    err.to_string()
}

#[test]
fn truncated_or_corrupt_files_are_errors_not_panics() {
    let (dir, _) = saved();
    let val = dir.path().join("val.bin");
    let original = fs::read(&val).unwrap();
    // Every truncation length in the header, and a few in the payload.
    let mut cuts: Vec<usize> = (0..40).collect();
    cuts.extend([original.len() / 2, original.len() - 1]);
    for cut in cuts {
        fs::write(&val, &original[..cut]).unwrap();
        let text = load_error(dir.path());
        assert!(text.contains("val.bin"), "{text}");
    }
    // A flipped byte in the payload decodes to different numbers: the checksum catches it.
    let mut flipped = original.clone();
    let at = flipped.len() - 100;
    flipped[at] ^= 0x40;
    fs::write(&val, &flipped).unwrap();
    assert!(load_error(dir.path()).contains("checksum"));
    // Trailing garbage.
    let mut longer = original.clone();
    longer.extend([1, 2, 3]);
    fs::write(&val, &longer).unwrap();
    load_error(dir.path());
    // Not a dataset file at all.
    fs::write(&val, b"hello, world, this is not a dataset").unwrap();
    assert!(load_error(dir.path()).contains("not an mmntp dataset"));
    // A missing file names the file.
    fs::remove_file(&val).unwrap();
    let err = Dataset::load(dir.path()).unwrap_err();
    assert!(
        matches!(&err, DataError::Io { path, .. } if path == &val),
        "{err}"
    );
    // Broken JSON.
    fs::write(&val, &original).unwrap();
    fs::write(dir.path().join(META_FILE), "{\"format_version\": 1, ").unwrap();
    let err = Dataset::load(dir.path()).unwrap_err();
    assert!(matches!(err, DataError::Json { .. }), "{err}");
}

/// One array of an NPZ file, read with the zip and npy readers (not the exporter's code):
/// its shape and values.
fn npz_array<T: npyz::Deserialize>(path: &Path, name: &str) -> (Vec<u64>, Vec<T>) {
    let mut archive = zip::ZipArchive::new(fs::File::open(path).unwrap()).unwrap();
    let mut bytes = Vec::new();
    std::io::Read::read_to_end(
        &mut archive
            .by_name(&format!("{name}.npy"))
            .unwrap_or_else(|e| panic!("{name}: {e}")),
        &mut bytes,
    )
    .unwrap();
    let npy = npyz::NpyFile::new(&bytes[..]).unwrap();
    let shape = npy.shape().to_vec();
    (shape, npy.into_vec::<T>().unwrap())
}

/// `flat` holds `n` windows' rows one after another, each equal to `row(w)`.
fn same_per_window<'a, T: PartialEq + std::fmt::Debug + 'a>(
    flat: &[T],
    n: usize,
    row: impl Fn(usize) -> &'a [T],
    split: &str,
    name: &str,
) {
    assert_eq!(flat.len() % n.max(1), 0, "{split}/{name}");
    let width = flat.len() / n.max(1);
    for (w, chunk) in flat.chunks(width.max(1)).enumerate() {
        assert_eq!(chunk, row(w), "{split}/{name}, window {w}");
    }
}

/// The NPZ read back without numpy (so the check runs on every machine): shapes, and every
/// value of the arrays a user trains on, against the dataset in memory.
fn npz_reads_back_in_rust(data: &Dataset, path: &Path) {
    for (split, windows) in [
        ("train", &data.train),
        ("val", &data.val),
        ("test", &data.test),
    ] {
        let n = windows.len() as u64;
        let (shape, inputs) = npz_array::<f32>(path, &format!("{split}/inputs"));
        assert_eq!(shape, [n, 15, 18], "{split}/inputs");
        let (shape, targets) = npz_array::<f32>(path, &format!("{split}/targets"));
        assert_eq!(shape, [n, 25, 2], "{split}/targets");
        let (shape, history) = npz_array::<f32>(path, &format!("{split}/history"));
        assert_eq!(shape, [n, 15, 2], "{split}/history");
        let (shape, labels) = npz_array::<u8>(path, &format!("{split}/labels"));
        assert_eq!(shape, [n, 40], "{split}/labels");
        let (shape, track) = npz_array::<u32>(path, &format!("{split}/track_id"));
        assert_eq!(shape, [n], "{split}/track_id");
        assert_eq!(track, windows.track_id, "{split}/track_id");
        let each = windows.len();
        same_per_window(&inputs, each, |w| windows.input(w), split, "inputs");
        same_per_window(&targets, each, |w| windows.target(w), split, "targets");
        same_per_window(&history, each, |w| windows.history(w), split, "history");
        same_per_window(&labels, each, |w| windows.labels(w), split, "labels");
    }
    let (shape, input_max) = npz_array::<f32>(path, "stats/input_max");
    assert_eq!(shape, [18]);
    assert_eq!(input_max, data.statistics.input_max);
}

#[test]
fn npz_export_loads_in_numpy() {
    let data = dataset();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("prepared.npz");
    export_npz(&data, &path).unwrap();
    let names: Vec<_> = fs::read_dir(dir.path()).unwrap().collect();
    assert_eq!(names.len(), 1, "no temporary file left behind");
    npz_reads_back_in_rust(&data, &path);

    if Command::new("python3")
        .args(["-c", "import numpy"])
        .output()
        .map(|o| !o.status.success())
        .unwrap_or(true)
    {
        mmntp_io::report_skip(
            "numpy is not installed: the numpy load check (the Rust read-back ran)",
        );
        return;
    }
    let (train, test) = (&data.train, &data.test);
    let w = train.len() / 2;
    // Values the script must find, printed with Rust's shortest round-trip formatting.
    let script = format!(
        r#"
import numpy as np, sys
d = np.load(sys.argv[1])
n, m = {n}, {m}
assert d["train/inputs"].shape == (n, 15, 18) and d["train/inputs"].dtype == np.float32
assert d["train/inputs_normalised"].shape == (n, 15, 18)
assert d["train/history"].shape == (n, 15, 2)
assert d["train/targets"].shape == (n, 25, 2)
assert d["train/labels"].shape == (n, 40) and d["train/labels"].dtype == np.uint8
assert d["train/man_types"].shape == (n, 3)
assert d["train/man_times"].shape == (n, 2)
assert d["train/track_id"].shape == (n,) and d["train/frame"].dtype == np.int64
assert d["test/inputs"].shape == (m, 15, 18)
assert list(d["recording_names"]) == ["01", "02"], d["recording_names"]
assert d["feature_names"][0] == "left_lane_exists"
assert d["stats/input_min"].shape == (18,) and d["stats/target_max"].shape == (2,)
w = {w}
assert d["train/inputs"][w, 14, 3] == np.float32({input_w_14_3:?}), d["train/inputs"][w, 14, 3]
assert d["train/targets"][w, 24, 1] == np.float32({target_w_24_1:?})
assert d["train/history"][w, 0, 0] == np.float32({history_w_0_0:?})
assert d["train/track_id"][w] == {track}
assert d["train/frame"][w] == {frame}
assert d["train/recording"][w] == {recording}
assert list(d["train/labels"][w]) == {labels:?}
assert list(d["train/man_times"][w]) == [np.float32(x) for x in {times:?}]
norm = d["train/inputs_normalised"]
assert norm.min() >= 0.0 and norm.max() <= 1.0
assert d["stats/input_max"][3] == np.float32({max3:?})
print("ok")
"#,
        n = train.len(),
        m = test.len(),
        input_w_14_3 = train.input(w)[14 * 18 + 3],
        target_w_24_1 = train.target(w)[24 * 2 + 1],
        history_w_0_0 = train.history(w)[0],
        track = train.track_id[w],
        frame = train.last_observed_frame[w],
        recording = train.recording[w],
        labels = train.labels(w),
        times = train.manoeuvre(w).change_times,
        max3 = data.statistics.input_max[3],
    );
    let out = Command::new("python3")
        .arg("-c")
        .arg(&script)
        .arg(&path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "numpy check failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), "ok");
}

#[test]
fn streaming_checksum_equals_the_one_shot_checksum() {
    use mmntp_data::dataset::{checksum, Checksum};
    let bytes: Vec<u8> = (0..1000u32).map(|i| (i * 7919 % 251) as u8).collect();
    for pieces in [1usize, 3, 7, 8, 13, 64] {
        let mut sum = Checksum::default();
        for chunk in bytes.chunks(pieces) {
            sum.update(chunk);
        }
        assert_eq!(sum.finish(), checksum(&bytes), "pieces of {pieces}");
        assert_eq!(sum.len(), 1000);
    }
    // Length matters even when the extra bytes are zeros (the zero-padded tail).
    assert_ne!(checksum(&[1, 2, 3]), checksum(&[1, 2, 3, 0]));
}

/// The atomic writes go through a temporary file; the renamed result must carry the mode
/// `File::create` would give (0666 less the umask), not tempfile's private 0600.
#[cfg(unix)]
#[test]
fn saved_files_have_the_usual_permissions() {
    use std::os::unix::fs::PermissionsExt;
    let (dir, data) = saved();
    let reference = dir.path().join("reference");
    fs::write(&reference, b"x").unwrap();
    let expected = fs::metadata(&reference).unwrap().permissions().mode() & 0o777;
    let npz = dir.path().join("export.npz");
    export_npz(&data, &npz).unwrap();
    let mut checked = 0;
    for entry in fs::read_dir(dir.path()).unwrap() {
        let path = entry.unwrap().path();
        if path == reference {
            continue;
        }
        checked += 1;
        let mode = fs::metadata(&path).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, expected, "{}", path.display());
    }
    assert!(
        checked >= 5,
        "meta, three splits, surroundings and the npz: {checked}"
    );
}

#[test]
fn one_split_loads_without_reading_the_others() {
    let data = dataset();
    let dir = tempfile::tempdir().unwrap();
    data.save(dir.path()).unwrap();
    // A broken test file does not matter to a caller that loads only val.
    fs::write(
        Dataset::split_path(dir.path(), Split::Test),
        b"not a dataset",
    )
    .unwrap();
    assert!(Dataset::load(dir.path()).is_err());
    let val = Dataset::load_splits(dir.path(), &[Split::Val]).unwrap();
    assert!(val.train.is_empty() && val.test.is_empty());
    assert_eq!(
        (val.train.observed, val.train.predicted),
        (data.train.observed, data.train.predicted)
    );
    assert!(!val.val.is_empty());
    assert!(encode_split(&val, Split::Val).unwrap() == encode_split(&data, Split::Val).unwrap());
    assert_eq!(val.statistics, data.statistics);
}

/// `load_splits` itself (not only the CLI) refuses a directory whose files do not belong
/// together: a split from another dataset, two splits swapped.
#[test]
fn load_splits_refuses_files_from_another_dataset_or_another_split() {
    let data = dataset();
    let other = prepare(
        &[highway("07", 21, 80, 140.0, 25.0)],
        &PrepareConfig::default(),
    )
    .unwrap();
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    data.save(a.path()).unwrap();
    other.save(b.path()).unwrap();
    let val = Dataset::split_path(a.path(), Split::Val);
    let shown = |e: DataError| e.to_string();
    // The same bytes load; the other dataset's val.bin does not.
    assert!(Dataset::load_splits(a.path(), &[Split::Val]).is_ok());
    fs::copy(Dataset::split_path(b.path(), Split::Val), &val).unwrap();
    let error = shown(Dataset::load_splits(a.path(), &[Split::Val]).unwrap_err());
    assert!(error.contains("val.bin"), "{error}");
    // Train and val swapped: each is a whole, valid split file, but not the one listed.
    data.save(a.path()).unwrap();
    let train = Dataset::split_path(a.path(), Split::Train);
    let (train_bytes, val_bytes) = (fs::read(&train).unwrap(), fs::read(&val).unwrap());
    assert_ne!(train_bytes, val_bytes);
    fs::write(&train, &val_bytes).unwrap();
    fs::write(&val, &train_bytes).unwrap();
    for split in [Split::Train, Split::Val] {
        let error = shown(Dataset::load_splits(a.path(), &[split]).unwrap_err());
        assert!(error.contains(&format!("{}.bin", split.name())), "{error}");
    }
}
