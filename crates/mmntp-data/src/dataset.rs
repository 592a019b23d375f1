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
use std::io::Write;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::DataError;
use crate::features::{RecordingIndex, FEATURE_NAMES};
use crate::labels::{LK, MANOEUVRES};
use crate::recording::Recording;
use crate::split::{balance_by, split_tracks, Split, SplitConfig, SplitRecording, Statistics};
use crate::store::{NormalisedInputs, StoredSplit, SvTracks};
use crate::windows::{
    track_labels, track_samples, track_windows, windows_from_samples, WindowConfig, WindowSet,
};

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
const MAGIC: [u8; 8] = *b"MMNTPDS\0";
const HEADER: usize = 8 + 4 + 8 + 8;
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

/// One target vehicle: where its track is and its per-step labels.
struct TargetVehicle {
    recording: usize,
    track: usize,
    windows: usize,
    labels: Vec<u8>,
}

/// Prepares a dataset (SPEC section 1.2): windows of every track, split by track, train and
/// val balanced, statistics over the whole (balanced) training split, inputs normalised.
///
/// Two passes, both parallel over tracks: the first computes only the per-step labels (all
/// that splitting and balancing look at), the second builds the features and arrays of the
/// windows that are kept, so dropped lane-keep windows cost almost nothing.
pub fn prepare(recordings: &[Recording], config: &PrepareConfig) -> Result<Dataset, DataError> {
    config.validate()?;
    let mut names: Vec<&str> = recordings.iter().map(|r| r.name.as_str()).collect();
    names.sort_unstable();
    if let Some(pair) = names.windows(2).find(|p| p[0] == p[1]) {
        return Err(DataError::InvalidConfig {
            reason: format!("two recordings are named {:?}", pair[0]),
        });
    }
    let wc = &config.windows;
    let indexes = indexes(recordings, wc)?;
    let vehicles: Vec<TargetVehicle> = indexes
        .par_iter()
        .enumerate()
        .flat_map_iter(|(r, index)| (0..index.recording.tracks.len()).map(move |t| (r, index, t)))
        .filter_map(|(r, index, t)| {
            let labels = track_labels(index, &index.recording.tracks[t], wc);
            let windows = wc.windows_in(labels.len());
            (windows > 0).then_some(TargetVehicle {
                recording: r,
                track: t,
                windows,
                labels,
            })
        })
        .collect();
    let keys: Vec<(u32, u32)> = vehicles
        .iter()
        .map(|v| {
            (
                v.recording as u32,
                recordings[v.recording].tracks[v.track].id,
            )
        })
        .collect();
    let largest: Vec<u32> = recordings
        .iter()
        .map(|r| r.tracks.iter().map(|t| t.id).max().unwrap_or(0))
        .collect();
    let assignment = split_tracks(
        &keys,
        |r| SplitRecording {
            name: &recordings[r as usize].name,
            largest_id: largest[r as usize],
        },
        &config.split,
    )?;
    // Per vehicle, the window numbers kept (ascending).
    let mut kept: Vec<Vec<usize>> = vec![Vec::new(); vehicles.len()];
    for split in Split::ALL {
        let members: Vec<(usize, usize)> = (0..vehicles.len())
            .filter(|&v| assignment[v] == split)
            .flat_map(|v| (0..vehicles[v].windows).map(move |k| (v, k)))
            .collect();
        let future = |m: usize| {
            let (v, k) = members[m];
            let start = k * wc.stride + wc.observed;
            &vehicles[v].labels[start..start + wc.predicted]
        };
        let chosen: Vec<usize> = if config.split.balance && split != Split::Test {
            balance_by(
                members.len(),
                future,
                balance_seed(config.split.seed, split),
            )
        } else {
            (0..members.len()).collect()
        };
        for m in chosen {
            let (v, k) = members[m];
            kept[v].push(k);
        }
    }
    let parts: Vec<(Split, WindowSet)> = vehicles
        .par_iter()
        .zip(kept.par_iter())
        .enumerate()
        .filter(|(_, (_, windows))| !windows.is_empty())
        .map(|(v, (vehicle, windows))| {
            let index = &indexes[vehicle.recording];
            let track = &index.recording.tracks[vehicle.track];
            let samples = track_samples(index, track, wc);
            let mut set = WindowSet::with_capacity(wc, windows.len());
            let r = vehicle.recording as u32;
            windows_from_samples(index, r, track, wc, &samples, windows, &mut set);
            (assignment[v], set)
        })
        .collect();
    let mut by_split: [Vec<WindowSet>; 3] = Default::default();
    for (split, set) in parts {
        by_split[split as usize].push(set);
    }
    let mut sets = by_split.map(|parts| WindowSet::concat(wc, parts));
    let statistics = Statistics::from_windows(&sets[0]).ok_or(DataError::NoTrainingWindows)?;
    for set in &mut sets {
        statistics.normalise_inputs(set);
    }
    let surroundings = SvTracks::of(&indexes);
    let [train, val, test] = sets;
    Ok(Dataset {
        config: config.clone(),
        recordings: recordings.iter().map(|r| r.name.clone()).collect(),
        statistics,
        train,
        val,
        test,
        surroundings,
    })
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

fn bincode_config() -> bincode::config::Configuration {
    bincode::config::standard()
}

/// A streaming 64-bit FNV-1a-style hash over little-endian 8-byte words (the tail
/// zero-padded, the length mixed in last): fast enough for gigabytes and enough to detect
/// accidental corruption (not tampering).
#[derive(Debug, Clone)]
pub struct Checksum {
    hash: u64,
    pending: [u8; 8],
    filled: usize,
    len: u64,
}

impl Default for Checksum {
    fn default() -> Self {
        Checksum {
            hash: 0xcbf2_9ce4_8422_2325,
            pending: [0; 8],
            filled: 0,
            len: 0,
        }
    }
}

impl Checksum {
    const PRIME: u64 = 0x0000_0100_0000_01b3;

    fn word(&mut self, word: u64) {
        self.hash = (self.hash ^ word).wrapping_mul(Self::PRIME);
        self.hash ^= self.hash >> 29;
    }

    pub fn update(&mut self, mut bytes: &[u8]) {
        self.len += bytes.len() as u64;
        if self.filled > 0 {
            let take = (8 - self.filled).min(bytes.len());
            self.pending[self.filled..self.filled + take].copy_from_slice(&bytes[..take]);
            self.filled += take;
            bytes = &bytes[take..];
            if self.filled < 8 {
                return;
            }
            self.word(u64::from_le_bytes(self.pending));
            self.filled = 0;
        }
        let mut words = bytes.chunks_exact(8);
        for w in &mut words {
            self.word(u64::from_le_bytes([
                w[0], w[1], w[2], w[3], w[4], w[5], w[6], w[7],
            ]));
        }
        let rest = words.remainder();
        self.pending[..rest.len()].copy_from_slice(rest);
        self.filled = rest.len();
    }

    /// Bytes seen so far.
    pub fn len(&self) -> u64 {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn finish(&self) -> u64 {
        let mut tail = [0u8; 8];
        tail[..self.filled].copy_from_slice(&self.pending[..self.filled]);
        let mut hash = (self.hash ^ u64::from_le_bytes(tail)).wrapping_mul(Self::PRIME);
        hash = (hash ^ self.len).wrapping_mul(Self::PRIME);
        hash ^ (hash >> 32)
    }
}

/// [`Checksum`] of a whole byte string.
pub fn checksum(bytes: &[u8]) -> u64 {
    let mut sum = Checksum::default();
    sum.update(bytes);
    sum.finish()
}

/// Passes writes through and checksums them.
#[derive(Debug)]
pub(crate) struct Checksummed<W> {
    inner: W,
    sum: Checksum,
}

impl<W: Write> Write for Checksummed<W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.sum.update(&buf[..n]);
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

fn header(sum: &Checksum) -> [u8; HEADER] {
    let mut header = [0u8; HEADER];
    header[..8].copy_from_slice(&MAGIC);
    header[8..12].copy_from_slice(&FORMAT_VERSION.to_le_bytes());
    header[12..20].copy_from_slice(&sum.len().to_le_bytes());
    header[20..28].copy_from_slice(&sum.finish().to_le_bytes());
    header
}

/// Encodes one chunk of a payload into `writer`.
fn encode_chunk<W: Write>(
    value: &impl Serialize,
    writer: &mut Checksummed<W>,
) -> Result<(), std::io::Error> {
    bincode::serde::encode_into_std_write(value, writer, bincode_config()).map_err(
        |e| match e {
            bincode::error::EncodeError::Io { inner, .. } => inner,
            other => std::io::Error::other(other.to_string()),
        },
    )?;
    Ok(())
}

/// One `.bin` file's bytes: header, then the chunks one after the other.
fn encode_file<T: Serialize>(
    chunks: impl IntoIterator<Item = T>,
) -> Result<Vec<u8>, std::io::Error> {
    let mut writer = Checksummed {
        inner: vec![0u8; HEADER],
        sum: Checksum::default(),
    };
    for chunk in chunks {
        encode_chunk(&chunk, &mut writer)?;
    }
    let mut bytes = writer.inner;
    bytes[..HEADER].copy_from_slice(&header(&writer.sum));
    Ok(bytes)
}

/// The runs of consecutive windows of one recording: a split file's chunks.
fn recording_runs(windows: &WindowSet) -> Vec<std::ops::Range<usize>> {
    let mut runs = Vec::new();
    let mut start = 0;
    for w in 1..=windows.len() {
        if w == windows.len() || windows.recording[w] != windows.recording[start] {
            runs.push(start..w);
            start = w;
        }
    }
    runs
}

/// One split file's bytes, as [`Dataset::save`] writes them: one chunk per run of windows of
/// the same recording, as streaming preparation writes them one recording at a time.
pub fn encode_split(dataset: &Dataset, split: Split) -> Result<Vec<u8>, String> {
    let windows = dataset.split(split);
    windows.check_layout()?;
    let runs = recording_runs(windows);
    let chunks: Vec<StoredSplit> = runs
        .into_par_iter()
        .map(|run| {
            let part;
            let set = if run.len() == windows.len() {
                windows
            } else {
                part = windows.select(&run.collect::<Vec<_>>());
                &part
            };
            StoredSplit::encode(
                set,
                &dataset.surroundings,
                NormalisedInputs::Check(&dataset.statistics),
            )
        })
        .collect();
    encode_file(chunks).map_err(|e| e.to_string())
}

/// The bytes of `surroundings.bin`: one chunk per recording.
pub fn encode_surroundings(dataset: &Dataset) -> Result<Vec<u8>, String> {
    encode_file(dataset.surroundings.per_recording()).map_err(|e| e.to_string())
}

/// A `.bin` file written chunk by chunk (an [`mmntp_io::OutputFile`]) whose header is filled
/// in (seek back) once the payload's length and checksum are known, then committed. Dropped
/// unfinished, the temporary file is deleted.
#[derive(Debug)]
pub(crate) struct ChunkFile {
    path: PathBuf,
    writer: Checksummed<std::io::BufWriter<mmntp_io::OutputFile>>,
}

impl ChunkFile {
    /// A chunk file at `path`; errors name `shown` (the file's place in the finished
    /// dataset directory rather than in the temporary one).
    pub(crate) fn create(path: &Path, shown: &Path) -> Result<ChunkFile, DataError> {
        let file = mmntp_io::OutputFile::create(path).map_err(io_error(shown))?;
        let mut inner = std::io::BufWriter::with_capacity(1 << 20, file);
        inner.write_all(&[0u8; HEADER]).map_err(io_error(shown))?;
        Ok(ChunkFile {
            path: shown.to_owned(),
            writer: Checksummed {
                inner,
                sum: Checksum::default(),
            },
        })
    }

    pub(crate) fn push(&mut self, chunk: &impl Serialize) -> Result<(), DataError> {
        encode_chunk(chunk, &mut self.writer).map_err(io_error(&self.path))
    }

    /// Writes the header and commits the file; returns its manifest entry.
    pub(crate) fn finish(self) -> Result<DatasetFile, DataError> {
        use std::io::{Seek, SeekFrom};
        let ChunkFile { path, writer } = self;
        let header = header(&writer.sum);
        let entry = DatasetFile {
            name: path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
            bytes: (HEADER as u64) + writer.sum.len(),
            checksum: writer.sum.finish(),
        };
        let mut file = writer
            .inner
            .into_inner()
            .map_err(|e| e.into_error())
            .map_err(io_error(&path))?;
        file.seek(SeekFrom::Start(0)).map_err(io_error(&path))?;
        file.write_all(&header).map_err(io_error(&path))?;
        file.commit().map_err(io_error(&path))?;
        Ok(entry)
    }
}

/// Checks a `.bin` file's header and checksum and returns its payload; `path` only names
/// the file in errors.
fn checked_payload<'a>(path: &Path, bytes: &'a [u8]) -> Result<&'a [u8], DataError> {
    if bytes.len() < MAGIC.len() || bytes[..MAGIC.len()] != MAGIC {
        return Err(DataError::NotADataset {
            path: path.to_owned(),
        });
    }
    let corrupt = |reason: String| DataError::CorruptDataset {
        path: path.to_owned(),
        reason,
    };
    if bytes.len() < HEADER {
        return Err(corrupt(format!(
            "{} bytes, shorter than the {HEADER}-byte header",
            bytes.len()
        )));
    }
    let word = |at: usize| {
        let mut w = [0u8; 8];
        w.copy_from_slice(&bytes[at..at + 8]);
        u64::from_le_bytes(w)
    };
    let found = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
    if found != FORMAT_VERSION {
        return Err(DataError::FormatVersion {
            path: path.to_owned(),
            found,
            expected: FORMAT_VERSION,
        });
    }
    let payload = &bytes[HEADER..];
    let length = word(12);
    if length != payload.len() as u64 {
        return Err(corrupt(format!(
            "the header announces {length} bytes of data, the file has {} (truncated?)",
            payload.len()
        )));
    }
    if word(20) != checksum(payload) {
        return Err(corrupt("checksum mismatch".to_owned()));
    }
    Ok(payload)
}

/// Writes `meta.json` into the temporary directory `tmp` of the dataset `dir`.
pub(crate) fn write_meta(tmp: &Path, dir: &Path, meta: &DatasetMeta) -> Result<(), DataError> {
    let shown = dir.join(META_FILE);
    let json = serde_json::to_vec_pretty(meta).map_err(|source| DataError::Json {
        path: shown.clone(),
        source,
    })?;
    std::fs::write(tmp.join(META_FILE), json).map_err(io_error(&shown))
}

/// The manifest entry of a `.bin` file's bytes (its header must be complete).
pub(crate) fn file_entry(name: &str, bytes: &[u8]) -> DatasetFile {
    let mut w = [0u8; 8];
    if bytes.len() >= HEADER {
        w.copy_from_slice(&bytes[20..28]);
    }
    DatasetFile {
        name: name.to_owned(),
        bytes: bytes.len() as u64,
        checksum: u64::from_le_bytes(w),
    }
}

/// Checks that `bytes`, read from `path`, are the file `meta` lists under `name`.
fn check_listed(
    path: &Path,
    name: &str,
    bytes: &[u8],
    meta: &DatasetMeta,
) -> Result<(), DataError> {
    let found = file_entry(name, bytes);
    match meta.files.iter().find(|f| f.name == name) {
        Some(listed) if *listed == found => Ok(()),
        Some(_) => Err(DataError::CorruptDataset {
            path: path.to_owned(),
            reason: format!(
                "is not the {name} that meta.json lists (another split's file, a file from \
                 another dataset or a mix of two preparations); prepare the dataset again"
            ),
        }),
        None => Err(DataError::CorruptDataset {
            path: path.to_owned(),
            reason: "meta.json does not list this file".to_owned(),
        }),
    }
}

/// Decodes a checked payload, all of it, chunk by chunk.
fn decode_chunks<T: serde::de::DeserializeOwned>(
    path: &Path,
    mut payload: &[u8],
) -> Result<Vec<T>, DataError> {
    let corrupt = |reason: String| DataError::CorruptDataset {
        path: path.to_owned(),
        reason,
    };
    let mut chunks = Vec::new();
    while !payload.is_empty() {
        let (value, used): (T, usize) =
            bincode::serde::decode_from_slice(payload, bincode_config())
                .map_err(|e| corrupt(format!("chunk {}: {e}", chunks.len() + 1)))?;
        chunks.push(value);
        payload = &payload[used..];
    }
    Ok(chunks)
}

/// Decodes `surroundings.bin`; `path` only names the file in errors.
pub fn decode_surroundings(path: &Path, bytes: &[u8]) -> Result<SvTracks, DataError> {
    let payload = checked_payload(path, bytes)?;
    let corrupt = |reason: String| DataError::CorruptDataset {
        path: path.to_owned(),
        reason,
    };
    let mut svs = SvTracks::default();
    for part in decode_chunks::<SvTracks>(path, payload)? {
        svs.append(part).map_err(corrupt)?;
    }
    svs.finish().map_err(corrupt)?;
    Ok(svs)
}

/// Decodes one split file's bytes, rebuilding what is not stored from `surroundings` and
/// `statistics`; `path` only names the file in errors, `layout` gives an empty split its
/// window layout.
pub fn decode_split(
    path: &Path,
    bytes: &[u8],
    surroundings: &SvTracks,
    statistics: &Statistics,
    layout: &WindowConfig,
) -> Result<WindowSet, DataError> {
    let payload = checked_payload(path, bytes)?;
    let chunks: Vec<StoredSplit> = decode_chunks(path, payload)?;
    let corrupt = |reason: String| DataError::CorruptDataset {
        path: path.to_owned(),
        reason,
    };
    let parts = chunks
        .into_par_iter()
        .enumerate()
        .map(|(k, stored)| {
            let windows = stored
                .decode(surroundings, statistics)
                .map_err(|e| format!("chunk {}: {e}", k + 1))?;
            windows
                .check_layout()
                .map_err(|e| format!("chunk {}: {e}", k + 1))?;
            if (windows.observed, windows.predicted, windows.change_periods)
                != (layout.observed, layout.predicted, layout.change_periods)
            {
                return Err(format!(
                    "chunk {}: window layout differs from meta.json",
                    k + 1
                ));
            }
            Ok(windows)
        })
        .collect::<Result<Vec<_>, String>>()
        .map_err(corrupt)?;
    // Appended onto the first chunk rather than copied into a new set, so that loading
    // needs the split's memory once, not twice (large vectors grow in place).
    let mut parts = parts.into_iter();
    let Some(mut windows) = parts.next() else {
        return Ok(WindowSet::new(layout));
    };
    for part in parts {
        windows.append(part);
    }
    Ok(windows)
}

/// Reads a dataset file whose length must be the one `meta.json` lists (checked before the
/// file is read, so a huge or endless file is never loaded) and checks its checksum entry.
fn read_listed(path: &Path, meta: &DatasetMeta) -> Result<Vec<u8>, DataError> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let length = mmntp_io::regular_input(path, "a dataset file").map_err(io_error(path))?;
    let listed = meta.files.iter().find(|f| f.name == name);
    if listed.is_some_and(|f| f.bytes != length) {
        let mut magic = [0u8; MAGIC.len()];
        let is_dataset_file = fs::File::open(path)
            .and_then(|mut f| std::io::Read::read_exact(&mut f, &mut magic))
            .is_ok()
            && magic == MAGIC;
        if !is_dataset_file {
            return Err(DataError::NotADataset {
                path: path.to_owned(),
            });
        }
        return Err(DataError::CorruptDataset {
            path: path.to_owned(),
            reason: format!(
                "{length} bytes, but meta.json lists {} (truncated, replaced or from another \
                 preparation)",
                listed.map_or(0, |f| f.bytes)
            ),
        });
    }
    let bytes = mmntp_io::read_input(path, length).map_err(io_error(path))?;
    check_listed(path, &name, &bytes, meta)?;
    Ok(bytes)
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
