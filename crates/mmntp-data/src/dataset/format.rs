//! The container format of a dataset directory's `.bin` files: 8 magic bytes, the format
//! version, the payload's length and [`Checksum`], then bincode chunks, one per recording
//! ([`ChunkFile`] writes them as streaming preparation builds them); and `meta.json`'s list
//! of the files, checked on load ([`read_listed`]).

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::Serialize;

use super::{io_error, Dataset, DatasetFile, DatasetMeta, FORMAT_VERSION, META_FILE};
use crate::error::DataError;
use crate::split::{Split, Statistics};
use crate::store::{NormalisedInputs, StoredSplit, SvTracks};
use crate::windows::{WindowConfig, WindowSet};

pub(super) const MAGIC: [u8; 8] = *b"MMNTPDS\0";
const HEADER: usize = 8 + 4 + 8 + 8;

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
pub(super) fn read_listed(path: &Path, meta: &DatasetMeta) -> Result<Vec<u8>, DataError> {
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
