//! From recordings to a prepared dataset, and the dataset directory on disk.
//!
//! The directory holds `surroundings.bin`, `train.bin`, `val.bin`, `test.bin` and
//! `meta.json`. Each `.bin` file is 8 magic bytes `MMNTPDS\0`, the format version (`u32`),
//! the payload's length (`u64`) and checksum (`u64`, see [`checksum`]), all little-endian,
//! then the payload: chunks, one per recording, each in bincode 2's standard configuration
//! through serde: every vehicle's box centres at each step ([`SvTracks`]) in
//! `surroundings.bin` (the SV boxes and the scene boxes are rebuilt from them), a
//! compacted [`WindowSet`] in the split files (see [`crate::store`]: the SV boxes and the
//! steps consecutive windows share are rebuilt on load, bit for bit). Chunks let
//! [`crate::stream`] write a recording's windows as soon as they are built. The checksum catches flipped bytes that would still decode.
//! `meta.json` holds the format version, the configuration, the recording names, the
//! statistics and the counts. Every file is written atomically, `meta.json` last.

use std::fs;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::DataError;
use crate::features::{RecordingIndex, FEATURE_NAMES};
use crate::labels::{LK, MANOEUVRES};
use crate::recording::Recording;
use crate::split::{Split, SplitConfig, Statistics};
use crate::store::SvTracks;
use crate::windows::{track_windows, WindowConfig, WindowSet};

mod format;

use format::read_listed;
pub use format::{
    checksum, decode_split, decode_surroundings, encode_split, encode_surroundings, Checksum,
};
pub(crate) use format::{file_entry, write_meta, ChunkFile};

/// Version of the dataset directory's files; bump on any change of their content.
/// 2: SV boxes rebuilt from `surroundings.bin`, shared steps of consecutive windows stored
/// once, normalised inputs recomputed.
/// 3: every `.bin` payload is a sequence of chunks, one per recording, so that preparation
/// writes a recording's windows as soon as they are built.
/// 4: each window keeps the recorded velocity at its last observed step
/// ([`WindowSet::last_velocity`], for the constant-velocity baseline).
/// 5: `meta.json` lists every `.bin` file's length and checksum (the directory is one unit).
/// 6: `surroundings.bin` holds every track of each recording at every step (not only the
/// SVs' needed steps), so that a window's scene boxes (every vehicle around it,
/// [`SvTracks::scene_boxes`]) are rebuilt from the dataset.
pub const FORMAT_VERSION: u32 = 6;
pub const META_FILE: &str = "meta.json";
pub const SURROUNDINGS_FILE: &str = "surroundings.bin";

/// Everything that decides a prepared dataset.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PrepareConfig {
    pub windows: WindowConfig,
    pub split: SplitConfig,
}

impl PrepareConfig {
    pub fn validate(&self) -> Result<(), DataError> {
        self.windows.validate()?;
        self.split.validate()
    }
}

/// Window and step counts of one split.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SplitCounts {
    pub split: Split,
    pub windows: usize,
    pub tracks: usize,
    /// Predicted steps per label (LK, RLC, LLC).
    pub future_steps: [usize; MANOEUVRES],
    /// Windows by their first predicted lane change (LK = none).
    pub windows_by_manoeuvre: [usize; MANOEUVRES],
}

impl SplitCounts {
    pub fn of(split: Split, windows: &WindowSet) -> Self {
        let mut future_steps = [0; MANOEUVRES];
        let mut windows_by_manoeuvre = [0; MANOEUVRES];
        for w in 0..windows.len() {
            let future = windows.future_labels(w);
            for &m in future {
                future_steps[usize::from(m)] += 1;
            }
            let first_change = future.iter().copied().find(|&m| m != LK).unwrap_or(LK);
            windows_by_manoeuvre[usize::from(first_change)] += 1;
        }
        let mut tracks: Vec<(u32, u32)> = windows
            .recording
            .iter()
            .copied()
            .zip(windows.track_id.iter().copied())
            .collect();
        tracks.sort_unstable();
        tracks.dedup();
        SplitCounts {
            split,
            windows: windows.len(),
            tracks: tracks.len(),
            future_steps,
            windows_by_manoeuvre,
        }
    }
}

/// What `meta.json` holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetMeta {
    pub format_version: u32,
    pub config: PrepareConfig,
    pub recordings: Vec<String>,
    pub feature_names: Vec<String>,
    pub statistics: Statistics,
    pub counts: Vec<SplitCounts>,
    /// Every `.bin` file of the directory with its length and checksum: ties each file to
    /// this dataset and to its split (a file swapped with another split's or copied from
    /// another dataset does not load).
    pub files: Vec<DatasetFile>,
}

/// One `.bin` file as `meta.json` lists it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct DatasetFile {
    pub name: String,
    pub bytes: u64,
    /// The checksum in the file's header (of its payload).
    pub checksum: u64,
}

/// The names a dataset directory may hold: what [`mmntp_io::OutputDir`] may replace.
pub fn is_dataset_file(name: &str) -> bool {
    name == META_FILE
        || name == SURROUNDINGS_FILE
        || Split::ALL
            .iter()
            .any(|s| name == format!("{}.bin", s.name()))
}

/// A directory output error as a [`DataError`].
pub(crate) fn dir_error(dir: &Path) -> impl FnOnce(std::io::Error) -> DataError + '_ {
    io_error(dir)
}

/// A prepared dataset: three splits of windows with normalised inputs and the training
/// split's statistics.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    pub config: PrepareConfig,
    /// Recording names; [`WindowSet::recording`] indexes this list.
    pub recordings: Vec<String>,
    pub statistics: Statistics,
    pub train: WindowSet,
    pub val: WindowSet,
    pub test: WindowSet,
    /// Every vehicle's box centres at each step: what the splits' `sv_boxes` were computed
    /// from (the directory stores them instead of the boxes) and the scene boxes
    /// ([`SvTracks::scene_boxes`]) the collision check uses.
    pub surroundings: SvTracks,
}

/// Seeds the balancing of one split from the dataset seed, so that train and val draw
/// different lane-keep windows.
pub(crate) fn balance_seed(seed: u64, split: Split) -> u64 {
    let salt = match split {
        Split::Train => 0x7472_6169_6e00_0000,
        Split::Val => 0x7661_6c00_0000_0000,
        Split::Test => 0x7465_7374_0000_0000,
    };
    seed ^ salt
}

/// The indexes of all recordings, checked, in parallel.
fn indexes<'a>(
    recordings: &'a [Recording],
    config: &WindowConfig,
) -> Result<Vec<RecordingIndex<'a>>, DataError> {
    config.validate()?;
    recordings
        .par_iter()
        .map(|recording| RecordingIndex::new(recording, config.step_rate))
        .collect()
}

/// All windows of all recordings, in recording order then track order; `recording` indexes
/// `recordings`. Parallel over recordings and tracks, and deterministic: every collect keeps
/// input order.
pub fn windows_of(recordings: &[Recording], config: &WindowConfig) -> Result<WindowSet, DataError> {
    let indexes = indexes(recordings, config)?;
    let parts: Vec<WindowSet> = indexes
        .par_iter()
        .enumerate()
        .flat_map_iter(|(r, index)| {
            index
                .recording
                .tracks
                .iter()
                .map(move |track| (r, index, track))
        })
        .map(|(r, index, track)| {
            let mut set = WindowSet::new(config);
            track_windows(index, r as u32, track, config, &mut set);
            set
        })
        .collect();
    Ok(WindowSet::concat(config, parts))
}

/// Prepares a dataset (SPEC section 1.2): windows of every track, split by track, train and
/// val balanced, statistics over the whole (balanced) training split, inputs normalised.
///
/// The streaming preparation over recordings in memory: [`crate::DatasetBuilder`] surveys
/// every recording (the per-step labels, all that splitting and balancing look at) and
/// plans the split and the balancing, so both are written once; then only the kept windows'
/// features and arrays are built, so dropped lane-keep windows cost almost nothing. Both
/// passes are parallel over tracks.
pub fn prepare(recordings: &[Recording], config: &PrepareConfig) -> Result<Dataset, DataError> {
    let mut builder = crate::DatasetBuilder::new(config)?;
    for recording in recordings {
        builder.survey(recording)?;
    }
    builder.plan()?.build(recordings)
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> DataError + '_ {
    move |source| DataError::Io {
        path: path.to_owned(),
        source,
    }
}

/// Writes `bytes` to `path` through the project's one output module
/// ([`mmntp_io::write_file`]: a temporary file in the same directory and a rename).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), DataError> {
    mmntp_io::write_file(path, bytes).map_err(io_error(path))
}

impl DatasetMeta {
    /// Checks what `meta.json` (at `path`) says before anything is built from it: one count
    /// per split, statistics finite with every minimum at most its maximum, a file list.
    pub fn validate(&self, path: &Path) -> Result<(), DataError> {
        let bad = |reason: String| DataError::CorruptDataset {
            path: path.to_owned(),
            reason,
        };
        self.config
            .validate()
            .map_err(|e| bad(format!("configuration: {e}")))?;
        for split in Split::ALL {
            if self.counts.iter().filter(|c| c.split == split).count() != 1 {
                return Err(bad(format!(
                    "needs one count of the {} split",
                    split.name()
                )));
            }
        }
        let st = &self.statistics;
        let pairs = st
            .input_min
            .iter()
            .zip(&st.input_max)
            .enumerate()
            .map(|(k, p)| (FEATURE_NAMES.get(k).copied().unwrap_or("input"), p))
            .chain(
                ["target lateral", "target longitudinal"]
                    .into_iter()
                    .zip(st.target_min.iter().zip(&st.target_max)),
            );
        for (name, (&lo, &hi)) in pairs {
            if !lo.is_finite() || !hi.is_finite() || lo > hi {
                return Err(bad(format!(
                    "statistics of `{name}`: minimum {lo} and maximum {hi} are not a finite \
                     range"
                )));
            }
        }
        if self.feature_names.len() != FEATURE_NAMES.len() {
            return Err(bad(format!(
                "{} feature names, this build has {}",
                self.feature_names.len(),
                FEATURE_NAMES.len()
            )));
        }
        for name in std::iter::once(SURROUNDINGS_FILE.to_owned())
            .chain(Split::ALL.iter().map(|s| format!("{}.bin", s.name())))
        {
            if !self.files.iter().any(|f| f.name == name) {
                return Err(bad(format!("does not list {name}")));
            }
        }
        Ok(())
    }
}

impl Dataset {
    pub fn split(&self, split: Split) -> &WindowSet {
        match split {
            Split::Train => &self.train,
            Split::Val => &self.val,
            Split::Test => &self.test,
        }
    }

    /// The dataset's `meta.json` content; `files` is left empty ([`Dataset::save`] fills it
    /// with the files it writes).
    pub fn meta(&self) -> DatasetMeta {
        DatasetMeta {
            files: Vec::new(),
            format_version: FORMAT_VERSION,
            config: self.config.clone(),
            recordings: self.recordings.clone(),
            feature_names: FEATURE_NAMES.iter().map(|s| (*s).to_owned()).collect(),
            statistics: self.statistics.clone(),
            counts: Split::ALL
                .iter()
                .map(|&s| SplitCounts::of(s, self.split(s)))
                .collect(),
        }
    }

    /// The path of a split's file in a dataset directory.
    pub fn split_path(dir: &Path, split: Split) -> PathBuf {
        dir.join(format!("{}.bin", split.name()))
    }

    /// Writes the dataset directory as one unit: every file into a fresh temporary directory
    /// beside `dir`, `meta.json` (listing the others) last, then the directory swapped into
    /// place ([`mmntp_io::OutputDir`]). An existing `dir` may hold only dataset files. The
    /// `.bin` files are encoded and written in parallel.
    pub fn save(&self, dir: &Path) -> Result<(), DataError> {
        let out = mmntp_io::OutputDir::create(dir, is_dataset_file).map_err(io_error(dir))?;
        let tmp = out.path();
        let mut files: Vec<(PathBuf, Option<Split>)> = vec![(tmp.join(SURROUNDINGS_FILE), None)];
        files.extend(
            Split::ALL
                .iter()
                .map(|&s| (Self::split_path(tmp, s), Some(s))),
        );
        let entries = files
            .par_iter()
            .map(|(path, split)| {
                let name = path
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default();
                let shown = dir.join(&name);
                let bytes = match split {
                    Some(split) => encode_split(self, *split),
                    None => encode_surroundings(self),
                }
                .map_err(|reason| DataError::CorruptDataset {
                    path: shown.clone(),
                    reason: format!("cannot be written: {reason}"),
                })?;
                std::fs::write(path, &bytes).map_err(io_error(&shown))?;
                Ok(file_entry(&name, &bytes))
            })
            .collect::<Result<Vec<_>, DataError>>()?;
        let mut meta = self.meta();
        meta.files = entries;
        write_meta(tmp, dir, &meta)?;
        out.commit().map_err(io_error(dir))
    }

    /// Reads `meta.json` of a dataset directory, checking its format version first.
    pub fn load_meta(dir: &Path) -> Result<DatasetMeta, DataError> {
        let path = dir.join(META_FILE);
        if !path.exists() {
            return Err(DataError::NotADatasetDirectory {
                path: dir.to_path_buf(),
            });
        }
        let bytes = fs::read(&path).map_err(io_error(&path))?;
        let json_error = |source| DataError::Json {
            path: path.clone(),
            source,
        };
        let value: serde_json::Value = serde_json::from_slice(&bytes).map_err(json_error)?;
        let found = value
            .get("format_version")
            .and_then(serde_json::Value::as_u64);
        match found {
            Some(v) if v == u64::from(FORMAT_VERSION) => {}
            Some(v) => {
                return Err(DataError::FormatVersion {
                    path,
                    found: u32::try_from(v).unwrap_or(u32::MAX),
                    expected: FORMAT_VERSION,
                })
            }
            None => {
                return Err(DataError::CorruptDataset {
                    path,
                    reason: "no format_version".to_owned(),
                })
            }
        }
        let meta: DatasetMeta = serde_json::from_value(value).map_err(json_error)?;
        meta.validate(&path)?;
        Ok(meta)
    }

    /// Reads a dataset directory written by [`Dataset::save`], bit-exactly.
    pub fn load(dir: &Path) -> Result<Dataset, DataError> {
        Self::load_splits(dir, &Split::ALL)
    }

    /// [`Dataset::load`] of only the splits in `splits`; the others are left empty (with
    /// the dataset's window layout) and their files unread. In memory a window takes about
    /// 20 times its size on disk, so a caller that needs one split at a time (training
    /// never reads the test split) should not hold all three.
    pub fn load_splits(dir: &Path, splits: &[Split]) -> Result<Dataset, DataError> {
        let meta = Self::load_meta(dir)?;
        let path = dir.join(SURROUNDINGS_FILE);
        let bytes = read_listed(&path, &meta)?;
        let surroundings = decode_surroundings(&path, &bytes)?;
        drop(bytes);
        let read = |split: Split| -> Result<WindowSet, DataError> {
            let path = Self::split_path(dir, split);
            let bytes = read_listed(&path, &meta)?;
            let set = decode_split(
                &path,
                &bytes,
                &surroundings,
                &meta.statistics,
                &meta.config.windows,
            )?;
            let w = &meta.config.windows;
            let layout_matches = set.observed == w.observed
                && set.predicted == w.predicted
                && set.change_periods == w.change_periods;
            let names_valid = set
                .recording
                .iter()
                .all(|&r| (r as usize) < meta.recordings.len());
            if !layout_matches || !names_valid {
                return Err(DataError::CorruptDataset {
                    path,
                    reason: "does not match meta.json (window layout or recording list)".to_owned(),
                });
            }
            let counts = SplitCounts::of(split, &set);
            if meta.counts.iter().find(|c| c.split == split) != Some(&counts) {
                return Err(DataError::CorruptDataset {
                    path,
                    reason: format!(
                        "holds {} windows of {} tracks, which is not what meta.json counts",
                        counts.windows, counts.tracks
                    ),
                });
            }
            Ok(set)
        };
        let read = |split: Split| {
            if splits.contains(&split) {
                read(split)
            } else {
                Ok(WindowSet::new(&meta.config.windows))
            }
        };
        Ok(Dataset {
            train: read(Split::Train)?,
            val: read(Split::Val)?,
            test: read(Split::Test)?,
            config: meta.config,
            recordings: meta.recordings,
            statistics: meta.statistics,
            surroundings,
        })
    }
}
