//! Preparation one recording at a time, in memory bounded by the largest recording.
//!
//! [`crate::prepare`] needs every recording in memory at once; with the 60 highD recordings
//! that is several gigabytes. The split (SPEC 1.2 item 9) shuffles the tracks of all
//! recordings together and balancing (item 10) draws lane-keep windows from a whole split,
//! so no window can be assigned before every recording has been seen. Preparation therefore
//! looks at each recording twice:
//!
//! 1. [`DatasetBuilder::survey`]: the per-step labels of every track, kept only as one byte
//!    per window (its number of lane-keep future steps) — all that splitting and balancing
//!    read. [`DatasetBuilder::plan`] then splits the tracks and balances train and val
//!    (`split::balance_counts`, the one balancing rule).
//! 2. [`DatasetWriter::add`]: the same recording again; the kept windows are built and
//!    appended to the dataset files as one chunk per recording, while the training split's
//!    statistics and the counts accumulate. [`DatasetWriter::finish`] writes `meta.json`.
//!
//! [`crate::prepare`] is this pipeline over recordings in memory: the same survey and plan,
//! then every recording's kept windows built into one [`crate::Dataset`]. The files written
//! here are byte for byte those [`crate::Dataset::save`] writes for its result: the
//! normalised inputs are not stored but recomputed on load from the final statistics, so
//! nothing written needs them.

use std::path::{Path, PathBuf};

use rayon::prelude::*;

use crate::dataset::{
    balance_seed, dir_error, is_dataset_file, write_meta, Checksum, ChunkFile, Dataset,
    DatasetMeta, PrepareConfig, SplitCounts, FORMAT_VERSION, SURROUNDINGS_FILE,
};
use crate::error::DataError;
use crate::features::{RecordingIndex, FEATURE_NAMES};
use crate::labels::LK;
use crate::recording::Recording;
use crate::split::{balance_counts, split_tracks, Split, SplitRecording, Statistics};
use crate::store::{NormalisedInputs, StoredSplit, SvTracks};
use crate::windows::{track_labels, track_samples, windows_from_samples, WindowConfig, WindowSet};

/// A recording's identity between the two passes: name, track ids, lengths, first and last
/// frames and positions. A file edited between the passes is caught by this (almost always),
/// instead of silently mixing two versions.
fn fingerprint(recording: &Recording) -> u64 {
    let mut sum = Checksum::default();
    sum.update(recording.name.as_bytes());
    sum.update(&(recording.tracks.len() as u64).to_le_bytes());
    sum.update(&recording.frame_rate.to_le_bytes());
    for track in &recording.tracks {
        sum.update(&track.id.to_le_bytes());
        sum.update(&(track.len() as u64).to_le_bytes());
        for i in [0, track.len().saturating_sub(1)] {
            if let (Some(f), Some(x), Some(y)) =
                (track.frame.get(i), track.x.get(i), track.y.get(i))
            {
                sum.update(&f.to_le_bytes());
                sum.update(&x.to_le_bytes());
                sum.update(&y.to_le_bytes());
            }
        }
    }
    sum.finish()
}

/// A hash of every track's id, frames and positions, not of the recording's name.
fn content_fingerprint(recording: &Recording) -> u64 {
    let mut sum = Checksum::default();
    for track in &recording.tracks {
        sum.update(&track.id.to_le_bytes());
        for i in 0..track.len() {
            sum.update(&track.frame[i].to_le_bytes());
            sum.update(&track.x[i].to_le_bytes());
            sum.update(&track.y[i].to_le_bytes());
        }
    }
    sum.finish()
}

/// One target vehicle as the survey saw it.
#[derive(Debug, Clone)]
struct SurveyedVehicle {
    /// Position in the recording's `tracks`.
    track: u32,
    id: u32,
    /// Per window, its lane-keep steps among the predicted ones (`predicted` = pure LK).
    future_lk: Vec<u8>,
}

/// What the survey keeps of one recording.
#[derive(Debug, Clone)]
struct SurveyedRecording {
    name: String,
    fingerprint: u64,
    /// Every frame and position of every track, the name left out: equal for the same
    /// recording given twice under two names.
    content: u64,
    /// The largest vehicle id of the recording (every track), for the CS-LSTM split.
    largest_id: u32,
    vehicles: Vec<SurveyedVehicle>,
}

/// The first pass: survey every recording, in the order they should have in the dataset.
#[derive(Debug, Clone)]
pub struct DatasetBuilder {
    config: PrepareConfig,
    recordings: Vec<SurveyedRecording>,
    rows: usize,
    longest_track_steps: usize,
}

impl DatasetBuilder {
    pub fn new(config: &PrepareConfig) -> Result<DatasetBuilder, DataError> {
        config.validate()?;
        if config.windows.predicted > usize::from(u8::MAX) {
            return Err(DataError::InvalidConfig {
                reason: format!(
                    "{} predicted steps: streaming preparation counts them in a byte (at most 255)",
                    config.windows.predicted
                ),
            });
        }
        Ok(DatasetBuilder {
            config: config.clone(),
            recordings: Vec::new(),
            rows: 0,
            longest_track_steps: 0,
        })
    }

    /// Labels the tracks of the next recording (parallel over tracks) and keeps what the
    /// split and balancing need: a byte per window. Checks the recording as preparation does.
    pub fn survey(&mut self, recording: &Recording) -> Result<(), DataError> {
        let wc = &self.config.windows;
        let index = RecordingIndex::new(recording, wc.step_rate)?;
        let content = content_fingerprint(recording);
        if let Some(other) = self
            .recordings
            .iter()
            .find(|r| r.content == content && !recording.tracks.is_empty())
        {
            return Err(DataError::InvalidConfig {
                reason: format!(
                    "recording {} holds the same vehicles as recording {} (the same recording \
                     given twice?); its tracks would land in more than one split",
                    recording.name, other.name
                ),
            });
        }
        let (o, p, stride) = (wc.observed, wc.predicted, wc.stride);
        let vehicles: Vec<SurveyedVehicle> = recording
            .tracks
            .par_iter()
            .enumerate()
            .filter_map(|(t, track)| {
                let labels = track_labels(&index, track, wc);
                let windows = wc.windows_in(labels.len());
                (windows > 0).then(|| SurveyedVehicle {
                    track: t as u32,
                    id: track.id,
                    future_lk: (0..windows)
                        .map(|k| {
                            let start = k * stride + o;
                            labels[start..start + p]
                                .iter()
                                .filter(|&&m| m == LK)
                                .count() as u8
                        })
                        .collect(),
                })
            })
            .collect();
        self.rows += recording.rows();
        let steps_per_frame = wc.step_rate / recording.frame_rate;
        self.longest_track_steps = recording
            .tracks
            .iter()
            .map(|t| (t.len() as f64 * steps_per_frame) as usize)
            .fold(self.longest_track_steps, usize::max);
        self.recordings.push(SurveyedRecording {
            name: recording.name.clone(),
            fingerprint: fingerprint(recording),
            content,
            largest_id: recording.tracks.iter().map(|t| t.id).max().unwrap_or(0),
            vehicles,
        });
        Ok(())
    }

    /// Recordings surveyed so far.
    pub fn recordings(&self) -> usize {
        self.recordings.len()
    }

    /// Names of the recordings surveyed, in order.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.recordings.iter().map(|r| r.name.as_str())
    }

    /// Gives recording `k` another name in the dataset (e.g. to tell two `01` apart); the
    /// second pass still expects the recording as it was surveyed.
    pub fn rename(&mut self, k: usize, name: String) {
        if let Some(r) = self.recordings.get_mut(k) {
            r.name = name;
        }
    }

    /// Rows (frames of all tracks) surveyed.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// The longest track surveyed, in steps: tells a user why no window came out.
    pub fn longest_track_steps(&self) -> usize {
        self.longest_track_steps
    }

    /// Splits the tracks and balances train and val, exactly as [`crate::prepare`] does.
    pub fn plan(self) -> Result<DatasetPlan, DataError> {
        let mut names: Vec<&str> = self.recordings.iter().map(|r| r.name.as_str()).collect();
        names.sort_unstable();
        if let Some(pair) = names.windows(2).find(|p| p[0] == p[1]) {
            return Err(DataError::InvalidConfig {
                reason: format!("two recordings are named {:?}", pair[0]),
            });
        }
        let keys: Vec<(u32, u32)> = self
            .recordings
            .iter()
            .enumerate()
            .flat_map(|(r, rec)| rec.vehicles.iter().map(move |v| (r as u32, v.id)))
            .collect();
        let assignment = split_tracks(
            &keys,
            |r| SplitRecording {
                name: &self.recordings[r as usize].name,
                largest_id: self.recordings[r as usize].largest_id,
            },
            &self.config.split,
        )?;
        let vehicles: Vec<&SurveyedVehicle> = self
            .recordings
            .iter()
            .flat_map(|r| r.vehicles.iter())
            .collect();
        let predicted = self.config.windows.predicted;
        let mut kept: Vec<Vec<u32>> = vec![Vec::new(); vehicles.len()];
        for split in Split::ALL {
            let members: Vec<usize> = (0..vehicles.len())
                .filter(|&v| assignment[v] == split)
                .collect();
            if !(self.config.split.balance && split != Split::Test) {
                for &v in &members {
                    kept[v] = (0..vehicles[v].future_lk.len() as u32).collect();
                }
                continue;
            }
            // The split's windows in vehicle then window order, as `prepare` sees them.
            let future_lk: Vec<u8> = members
                .iter()
                .flat_map(|&v| vehicles[v].future_lk.iter().copied())
                .collect();
            let chosen = balance_counts(
                future_lk.len(),
                |w| (usize::from(future_lk[w]), predicted),
                balance_seed(self.config.split.seed, split),
            );
            let mut chosen = chosen.into_iter().peekable();
            let mut start = 0;
            for &v in &members {
                let n = vehicles[v].future_lk.len();
                while let Some(w) = chosen.next_if(|&w| w < start + n) {
                    kept[v].push((w - start) as u32);
                }
                start += n;
            }
        }
        // Known now, so that nothing is written for a dataset that cannot be made.
        if (0..vehicles.len()).all(|v| assignment[v] != Split::Train || kept[v].is_empty()) {
            return Err(DataError::NoTrainingWindows);
        }
        let mut kept = kept.into_iter().zip(assignment);
        let recordings = self
            .recordings
            .into_iter()
            .map(|rec| PlannedRecording {
                name: rec.name,
                fingerprint: rec.fingerprint,
                vehicles: rec
                    .vehicles
                    .iter()
                    .map(|v| {
                        let (windows, split) = kept.next().expect("one entry per vehicle");
                        PlannedVehicle {
                            track: v.track,
                            split,
                            windows,
                        }
                    })
                    .filter(|v| !v.windows.is_empty())
                    .collect(),
            })
            .collect();
        Ok(DatasetPlan {
            config: self.config,
            recordings,
            rows: self.rows,
            longest_track_steps: self.longest_track_steps,
        })
    }
}

#[derive(Debug, Clone)]
struct PlannedVehicle {
    track: u32,
    split: Split,
    /// Window numbers kept, ascending.
    windows: Vec<u32>,
}

#[derive(Debug, Clone)]
struct PlannedRecording {
    name: String,
    fingerprint: u64,
    vehicles: Vec<PlannedVehicle>,
}

/// The kept windows of planned recording number `r`, built from its index, by split.
fn planned_windows(
    planned: &PlannedRecording,
    r: usize,
    index: &RecordingIndex,
    wc: &WindowConfig,
) -> [WindowSet; 3] {
    let parts: Vec<(Split, WindowSet)> = planned
        .vehicles
        .par_iter()
        .map(|vehicle| {
            let track = &index.recording.tracks[vehicle.track as usize];
            let samples = track_samples(index, track, wc);
            let windows: Vec<usize> = vehicle.windows.iter().map(|&k| k as usize).collect();
            let mut set = WindowSet::with_capacity(wc, windows.len());
            windows_from_samples(index, r as u32, track, wc, &samples, &windows, &mut set);
            (vehicle.split, set)
        })
        .collect();
    let mut by_split: [Vec<WindowSet>; 3] = Default::default();
    for (split, set) in parts {
        by_split[split as usize].push(set);
    }
    by_split.map(|parts| WindowSet::concat(wc, parts))
}

/// Which windows of which track go to which split: the outcome of the first pass.
#[derive(Debug, Clone)]
pub struct DatasetPlan {
    config: PrepareConfig,
    recordings: Vec<PlannedRecording>,
    rows: usize,
    longest_track_steps: usize,
}

impl DatasetPlan {
    /// Recordings planned; [`DatasetWriter::add`] expects them in the surveyed order.
    pub fn recordings(&self) -> usize {
        self.recordings.len()
    }

    /// Windows kept per split (train, val, test).
    pub fn windows(&self) -> [usize; 3] {
        let mut n = [0; 3];
        for v in self.recordings.iter().flat_map(|r| &r.vehicles) {
            n[v.split as usize] += v.windows.len();
        }
        n
    }

    /// See [`DatasetBuilder::rows`].
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// See [`DatasetBuilder::longest_track_steps`].
    pub fn longest_track_steps(&self) -> usize {
        self.longest_track_steps
    }

    /// The planned dataset in memory, from the same recordings in the surveyed order (what
    /// [`crate::prepare`] returns): the kept windows of every recording by split, inputs
    /// normalised with the training split's statistics.
    pub(crate) fn build(self, recordings: &[Recording]) -> Result<Dataset, DataError> {
        let wc = &self.config.windows;
        if recordings.len() != self.recordings.len() {
            return Err(DataError::InvalidConfig {
                reason: format!(
                    "{} recordings to build, {} surveyed",
                    recordings.len(),
                    self.recordings.len()
                ),
            });
        }
        let indexes: Vec<RecordingIndex> = recordings
            .par_iter()
            .map(|recording| RecordingIndex::new(recording, wc.step_rate))
            .collect::<Result<_, _>>()?;
        let per_recording: Vec<[WindowSet; 3]> = self
            .recordings
            .par_iter()
            .zip(indexes.par_iter())
            .enumerate()
            .map(|(r, (planned, index))| planned_windows(planned, r, index, wc))
            .collect();
        let mut by_split: [Vec<WindowSet>; 3] = Default::default();
        for sets in per_recording {
            for (s, set) in sets.into_iter().enumerate() {
                by_split[s].push(set);
            }
        }
        let mut sets = by_split.map(|parts| WindowSet::concat(wc, parts));
        let statistics = Statistics::from_windows(&sets[0]).ok_or(DataError::NoTrainingWindows)?;
        for set in &mut sets {
            statistics.normalise_inputs(set);
        }
        let surroundings = SvTracks::of(&indexes);
        let [train, val, test] = sets;
        Ok(Dataset {
            recordings: self.recordings.into_iter().map(|r| r.name).collect(),
            config: self.config,
            statistics,
            train,
            val,
            test,
            surroundings,
        })
    }

    /// Starts writing the dataset directory `dir` as one unit ([`mmntp_io::OutputDir`]):
    /// the files grow in a fresh temporary directory beside `dir`, swapped into place by
    /// [`DatasetWriter::finish`] and deleted when the writer is dropped unfinished. An
    /// existing `dir` may hold only dataset files.
    pub fn write_to(self, dir: &Path) -> Result<DatasetWriter, DataError> {
        let out = mmntp_io::OutputDir::create(dir, is_dataset_file).map_err(dir_error(dir))?;
        let tmp = out.path().to_owned();
        let files = [Split::Train, Split::Val, Split::Test].map(|s| {
            ChunkFile::create(&Dataset::split_path(&tmp, s), &Dataset::split_path(dir, s))
        });
        let [train, val, test] = files;
        Ok(DatasetWriter {
            dir: dir.to_owned(),
            out: Some(out),
            splits: vec![train?, val?, test?],
            surroundings: Some(ChunkFile::create(
                &tmp.join(SURROUNDINGS_FILE),
                &dir.join(SURROUNDINGS_FILE),
            )?),
            statistics: None,
            counts: Split::ALL.map(|split| SplitCounts {
                split,
                windows: 0,
                tracks: 0,
                future_steps: [0; 3],
                windows_by_manoeuvre: [0; 3],
            }),
            plan: self,
            next: 0,
        })
    }
}

/// The second pass: builds each recording's kept windows and appends them to the files.
#[derive(Debug)]
pub struct DatasetWriter {
    dir: PathBuf,
    /// The directory being written; taken by `finish`.
    out: Option<mmntp_io::OutputDir>,
    plan: DatasetPlan,
    /// Train, val, test; empty once finished.
    splits: Vec<ChunkFile>,
    surroundings: Option<ChunkFile>,
    statistics: Option<Statistics>,
    counts: [SplitCounts; 3],
    /// The recording `add` expects next.
    next: usize,
}

/// The smaller minimum and larger maximum of each channel, as if computed over both sets.
fn merge_statistics(into: &mut Option<Statistics>, part: Statistics) {
    let Some(all) = into else {
        *into = Some(part);
        return;
    };
    let pairs = [
        (&mut all.input_min[..], &part.input_min[..], true),
        (&mut all.input_max[..], &part.input_max[..], false),
        (&mut all.target_min[..], &part.target_min[..], true),
        (&mut all.target_max[..], &part.target_max[..], false),
    ];
    for (a, b, minimum) in pairs {
        for (x, &y) in a.iter_mut().zip(b) {
            *x = if minimum { x.min(y) } else { x.max(y) };
        }
    }
}

impl DatasetWriter {
    /// Builds and writes the kept windows of the next recording, which must be the one
    /// surveyed at this position (checked by name and a fingerprint).
    pub fn add(&mut self, recording: &Recording) -> Result<(), DataError> {
        let r = self.next;
        let Some(planned) = self.plan.recordings.get(r) else {
            return Err(DataError::InvalidConfig {
                reason: format!(
                    "recording {} added after all {} surveyed ones",
                    recording.name,
                    self.plan.recordings.len()
                ),
            });
        };
        if fingerprint(recording) != planned.fingerprint {
            return Err(DataError::RecordingChanged {
                recording: recording.name.clone(),
                reason: format!(
                    "expected recording number {} of the survey ({})",
                    r + 1,
                    planned.name
                ),
            });
        }
        let wc = &self.plan.config.windows;
        let index = RecordingIndex::new(recording, wc.step_rate)?;
        let sets = planned_windows(planned, r, &index, wc);
        if let Some(part) = Statistics::from_windows(&sets[0]) {
            merge_statistics(&mut self.statistics, part);
        }
        let surroundings = SvTracks::of_recordings(r as u32, std::slice::from_ref(&index));
        let stored: Vec<Option<StoredSplit>> = sets
            .par_iter()
            .map(|set| {
                (!set.is_empty()).then(|| {
                    StoredSplit::encode(set, &surroundings, NormalisedInputs::FromFinalStatistics)
                })
            })
            .collect();
        for (s, chunk) in stored.iter().enumerate() {
            if let Some(chunk) = chunk {
                self.splits[s].push(chunk)?;
            }
            let part = SplitCounts::of(Split::ALL[s], &sets[s]);
            let all = &mut self.counts[s];
            all.windows += part.windows;
            all.tracks += part.tracks;
            for m in 0..3 {
                all.future_steps[m] += part.future_steps[m];
                all.windows_by_manoeuvre[m] += part.windows_by_manoeuvre[m];
            }
        }
        if let Some(file) = &mut self.surroundings {
            file.push(&surroundings)?;
        }
        self.next += 1;
        Ok(())
    }

    /// Recordings added so far.
    pub fn added(&self) -> usize {
        self.next
    }

    /// Moves the files into place and writes `meta.json` last. Fails, writing nothing, when
    /// recordings are missing or the training split is empty.
    pub fn finish(mut self) -> Result<DatasetMeta, DataError> {
        if self.next != self.plan.recordings.len() {
            return Err(DataError::InvalidConfig {
                reason: format!(
                    "{} of {} surveyed recordings were added",
                    self.next,
                    self.plan.recordings.len()
                ),
            });
        }
        let statistics = self
            .statistics
            .clone()
            .filter(|_| self.counts[0].windows > 0)
            .ok_or(DataError::NoTrainingWindows)?;
        let meta = DatasetMeta {
            format_version: FORMAT_VERSION,
            config: self.plan.config.clone(),
            recordings: self
                .plan
                .recordings
                .iter()
                .map(|r| r.name.clone())
                .collect(),
            feature_names: FEATURE_NAMES.iter().map(|s| (*s).to_owned()).collect(),
            statistics,
            counts: self.counts.to_vec(),
            files: Vec::new(),
        };
        let mut files = Vec::new();
        if let Some(file) = self.surroundings.take() {
            files.push(file.finish()?);
        }
        for file in std::mem::take(&mut self.splits) {
            files.push(file.finish()?);
        }
        let meta = DatasetMeta { files, ..meta };
        let Some(out) = self.out.take() else {
            return Err(DataError::InvalidConfig {
                reason: "the dataset was already written".to_owned(),
            });
        };
        write_meta(out.path(), &self.dir, &meta)?;
        out.commit().map_err(dir_error(&self.dir))?;
        Ok(meta)
    }
}

impl Drop for DatasetWriter {
    fn drop(&mut self) {
        // The temporary files go first, then the temporary directory (if unfinished).
        self.splits.clear();
        self.surroundings = None;
        self.out = None;
    }
}

/// Prepares `recordings` straight into the dataset directory `dir` through the two passes,
/// calling `recording(k)` twice for each `k` (once per pass), so that only one recording
/// needs to be in memory at a time. The files equal `prepare(..)?.save(dir)`'s.
pub fn prepare_into<R: std::borrow::Borrow<Recording>>(
    count: usize,
    mut recording: impl FnMut(usize) -> Result<R, DataError>,
    config: &PrepareConfig,
    dir: &Path,
) -> Result<DatasetMeta, DataError> {
    let mut builder = DatasetBuilder::new(config)?;
    for k in 0..count {
        builder.survey(recording(k)?.borrow())?;
    }
    let mut writer = builder.plan()?.write_to(dir)?;
    for k in 0..count {
        writer.add(recording(k)?.borrow())?;
    }
    writer.finish()
}
