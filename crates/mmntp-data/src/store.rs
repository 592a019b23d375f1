//! The compact on-disk form of a [`WindowSet`] (dataset format versions 2 to 6; 3 stores
//! one such form per recording, 4 adds the recorded velocity at the last observed step).
//!
//! In memory a window holds everything the model and the metrics read directly, which repeats
//! a lot: with stride 1 consecutive windows of a track share 14 of 15 feature rows and 39 of
//! 40 steps, and the 25 x 8 surrounding-vehicle boxes (more than half of a window's bytes)
//! are positions of other tracks that many windows see. On disk therefore:
//!
//! - [`SvTracks`]: the box centres of every track at each of its steps, once per track (the
//!   dataset's `surroundings.bin`, format 6). The SV boxes are rebuilt from it with the
//!   arithmetic `prepare` used, so bit for bit, and so are the scene boxes
//!   ([`SvTracks::scene_boxes`]: every vehicle around a window, for the collision check).
//! - per window, a `shift`: `d > 0` when the window repeats the previous one moved on by `d`
//!   steps (same track; checked bit for bit), so that only the `d` new steps are stored;
//!   `0` when everything is stored.
//! - the normalised inputs are recomputed from the statistics when that reproduces them.
//!
//! Every saving is verified while encoding and falls back to storing the values, so any
//! `WindowSet` (also one edited by hand) round-trips exactly.

use std::collections::BTreeMap;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::features::{to_common, RecordingIndex, FEATURES, SV_SLOTS};
use crate::scene::{SceneBox, SCENE_RANGE_M};
use crate::split::Statistics;
use crate::windows::{bulk, WindowSet, BOX_FIELDS};

/// Box centres of surrounding vehicles at steps, per `(recording, track id)`: what
/// [`WindowSet::sv_boxes`] is computed from.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SvTracks {
    /// The recording `decimation[0]` belongs to: 0 for a whole dataset, the recording's
    /// index for the part of one recording (a chunk of `surroundings.bin`).
    first_recording: u32,
    /// Frames per step, per recording from `first_recording` on (indexed like
    /// [`WindowSet::recording`] less `first_recording`).
    decimation: Vec<i64>,
    /// `(recording, track id)`, sorted.
    key: Vec<(u32, u32)>,
    /// The step frame of each track's first stored centre.
    first_frame: Vec<i64>,
    /// Stored centres per track (at consecutive steps).
    steps: Vec<u32>,
    #[serde(with = "bulk::f32s")]
    length: Vec<f32>,
    #[serde(with = "bulk::f32s")]
    width: Vec<f32>,
    /// Image-axes box centres, all tracks one after the other.
    #[serde(with = "bulk::f64s")]
    centre_x: Vec<f64>,
    #[serde(with = "bulk::f64s")]
    centre_y: Vec<f64>,
    /// Where each track's centres start (derived, `steps.len() + 1` entries).
    #[serde(skip)]
    offsets: Vec<usize>,
}

impl SvTracks {
    /// The centres of every track of the recordings at each of its steps: what the SV boxes
    /// and the scene boxes ([`SvTracks::scene_boxes`]) are rebuilt from.
    pub(crate) fn of(indexes: &[RecordingIndex<'_>]) -> SvTracks {
        Self::of_recordings(0, indexes)
    }

    /// [`SvTracks::of`] where `indexes[k]` is recording `first + k`, so that one recording's
    /// part can be built on its own.
    pub(crate) fn of_recordings(first: u32, indexes: &[RecordingIndex<'_>]) -> SvTracks {
        // Every step frame of every track, as an inclusive range. Each vehicle may be an
        // obstacle of some window (scene boxes), so all of them are kept.
        let mut ranges: BTreeMap<(u32, u32), (i64, i64)> = BTreeMap::new();
        for (k, index) in indexes.iter().enumerate() {
            let r = first + k as u32;
            let dec = index.decimation;
            for track in &index.recording.tracks {
                let (Some(&f0), Some(&f1)) = (track.frame.first(), track.frame.last()) else {
                    continue;
                };
                // Step frames are the multiples of `dec`.
                let lo = f0 + (dec - f0.rem_euclid(dec)) % dec;
                let hi = f1 - f1.rem_euclid(dec);
                if lo <= hi {
                    ranges.insert((r, track.id), (lo, hi));
                }
            }
        }
        let mut out = SvTracks {
            first_recording: first,
            decimation: indexes.iter().map(|i| i.decimation).collect(),
            ..SvTracks::default()
        };
        for ((r, id), (lo, hi)) in ranges {
            let index = &indexes[(r - first) as usize];
            let track = index
                .track(id)
                .expect("ranges hold the recording's tracks only");
            let dec = index.decimation;
            out.key.push((r, id));
            out.first_frame.push(lo);
            out.steps.push(((hi - lo) / dec + 1) as u32);
            out.length.push(track.length as f32);
            out.width.push(track.width as f32);
            let mut frame = lo;
            while frame <= hi {
                let row = track.row_of(frame).expect("tracks have consecutive frames");
                let (x, y) = track.centre(row);
                out.centre_x.push(x);
                out.centre_y.push(y);
                frame += dec;
            }
        }
        out.finish().expect("built consistently");
        out
    }

    /// Checks a decoded table and derives the offsets. Returns what is wrong.
    pub(crate) fn finish(&mut self) -> Result<(), String> {
        let n = self.key.len();
        if [
            self.first_frame.len(),
            self.steps.len(),
            self.length.len(),
            self.width.len(),
        ]
        .iter()
        .any(|&len| len != n)
        {
            return Err("surrounding-vehicle arrays of different lengths".to_owned());
        }
        if self.key.windows(2).any(|k| k[0] >= k[1]) {
            return Err("surrounding vehicles not sorted".to_owned());
        }
        if self.decimation.iter().any(|&d| d <= 0) {
            return Err("a decimation factor is not positive".to_owned());
        }
        let covered =
            self.first_recording as usize..self.first_recording as usize + self.decimation.len();
        if self.key.iter().any(|k| !covered.contains(&(k.0 as usize))) {
            return Err("a surrounding vehicle of a recording the table does not cover".to_owned());
        }
        let mut offsets = Vec::with_capacity(n + 1);
        let mut total = 0usize;
        offsets.push(0);
        for &s in &self.steps {
            total += s as usize;
            offsets.push(total);
        }
        if total != self.centre_x.len() || total != self.centre_y.len() {
            return Err(format!(
                "{total} centres announced, {} x and {} y stored",
                self.centre_x.len(),
                self.centre_y.len()
            ));
        }
        self.offsets = offsets;
        Ok(())
    }

    /// Frames per step of recording `r`, if this table covers it.
    fn decimation_of(&self, r: u32) -> Option<i64> {
        let k = r.checked_sub(self.first_recording)?;
        self.decimation.get(k as usize).copied()
    }

    /// Recordings covered.
    pub fn recordings(&self) -> usize {
        self.decimation.len()
    }

    /// One table per recording covered, in order: what `surroundings.bin` stores, so that
    /// preparation can write each recording's part as soon as it is done.
    pub(crate) fn per_recording(&self) -> Vec<SvTracks> {
        let mut start = 0usize;
        (0..self.decimation.len())
            .map(|k| {
                let r = self.first_recording + k as u32;
                let end = start + self.key[start..].partition_point(|key| key.0 == r);
                let (c0, c1) = (self.offsets[start], self.offsets[end]);
                let part = SvTracks {
                    first_recording: r,
                    decimation: vec![self.decimation[k]],
                    key: self.key[start..end].to_vec(),
                    first_frame: self.first_frame[start..end].to_vec(),
                    steps: self.steps[start..end].to_vec(),
                    length: self.length[start..end].to_vec(),
                    width: self.width[start..end].to_vec(),
                    centre_x: self.centre_x[c0..c1].to_vec(),
                    centre_y: self.centre_y[c0..c1].to_vec(),
                    offsets: Vec::new(),
                };
                start = end;
                part
            })
            .collect()
    }

    /// Appends the next recordings' table (decoded, not yet [`SvTracks::finish`]ed).
    pub(crate) fn append(&mut self, part: SvTracks) -> Result<(), String> {
        let expected = self.first_recording as usize + self.decimation.len();
        if part.first_recording as usize != expected {
            return Err(format!(
                "surroundings of recording {} where recording {expected} was due",
                part.first_recording
            ));
        }
        self.decimation.extend(part.decimation);
        self.key.extend(part.key);
        self.first_frame.extend(part.first_frame);
        self.steps.extend(part.steps);
        self.length.extend(part.length);
        self.width.extend(part.width);
        self.centre_x.extend(part.centre_x);
        self.centre_y.extend(part.centre_y);
        Ok(())
    }

    /// Tracks stored.
    pub fn len(&self) -> usize {
        self.key.len()
    }

    pub fn is_empty(&self) -> bool {
        self.key.is_empty()
    }

    /// Window `w`'s obstacles at each of its predicted steps, as
    /// [`crate::scene::SceneIndex::boxes`] computes them from the recording (the same boxes,
    /// bit for bit, ordered by track id): every other vehicle present at the step's frame
    /// within [`crate::scene::SCENE_RANGE_M`] along the road of the target's true position.
    /// `None` when this table does not cover the window's recording.
    pub fn scene_boxes(&self, set: &WindowSet, w: usize) -> Option<Vec<Vec<SceneBox>>> {
        let r = set.recording[w];
        let dec = self.decimation_of(r)?;
        let start = self.key.partition_point(|k| k.0 < r);
        let end = start + self.key[start..].partition_point(|k| k.0 == r);
        let direction = set.driving_direction(w);
        let (origin_lat, origin_long) = to_common(direction, set.origin_x[w], set.origin_y[w]);
        let (tv, last) = (set.track_id[w], set.last_observed_frame[w]);
        let horizon = (set.predicted as i64).saturating_mul(dec);
        // The tracks present at some predicted step: (table index, stored index of the
        // window's first predicted step).
        let present: Vec<(usize, i64)> = (start..end)
            .filter(|&t| self.key[t].1 != tv)
            .filter_map(|t| {
                let first = self.first_frame[t];
                let stored_last =
                    first.saturating_add((i64::from(self.steps[t]) - 1).saturating_mul(dec));
                let delta = last.saturating_add(dec).saturating_sub(first);
                (delta.rem_euclid(dec) == 0
                    && first <= last.saturating_add(horizon)
                    && stored_last > last)
                    .then_some((t, delta.div_euclid(dec)))
            })
            .collect();
        let mut truth_long = 0.0f64;
        Some(
            set.target(w)
                .chunks_exact(2)
                .enumerate()
                .map(|(step, d)| {
                    truth_long += f64::from(d[1]);
                    present
                        .iter()
                        .filter_map(|&(t, k0)| {
                            let k = k0 + step as i64;
                            if !(0..i64::from(self.steps[t])).contains(&k) {
                                return None;
                            }
                            let k = self.offsets[t] + k as usize;
                            let (lat, long) =
                                to_common(direction, self.centre_x[k], self.centre_y[k]);
                            let (lat, long) = (lat - origin_lat, long - origin_long);
                            ((long - truth_long).abs() <= SCENE_RANGE_M).then_some([
                                lat as f32,
                                long as f32,
                                self.length[t],
                                self.width[t],
                            ])
                        })
                        .collect()
                })
                .collect(),
        )
    }

    /// Writes window `w`'s SV boxes (`predicted * 8 * 4` values, [`WindowSet::sv_boxes`]
    /// layout) into `out`, exactly as the pipeline computes them from the recording.
    fn rebuild_boxes(&self, set: &WindowSet, w: usize, out: &mut [f32]) {
        out.fill(f32::NAN);
        let r = set.recording[w];
        let Some(dec) = self.decimation_of(r) else {
            return;
        };
        let direction = set.driving_direction(w);
        let (origin_lat, origin_long) = to_common(direction, set.origin_x[w], set.origin_y[w]);
        let last = set.last_observed_frame[w];
        for (slot, &id) in set.sv_ids(w).iter().enumerate() {
            if id == 0 {
                continue;
            }
            let Ok(t) = self.key.binary_search(&(r, id)) else {
                continue;
            };
            let (first, steps, offset) =
                (self.first_frame[t], self.steps[t] as i64, self.offsets[t]);
            // Stored index of the first predicted step; the others follow one by one.
            // Saturating: a corrupt file must not overflow.
            let delta = last.saturating_add(dec).saturating_sub(first);
            if delta % dec != 0 {
                continue;
            }
            let k0 = delta / dec;
            for step in 0..set.predicted {
                let k = k0.saturating_add(step as i64);
                if !(0..steps).contains(&k) {
                    continue;
                }
                let k = offset + k as usize;
                let (lat, long) = to_common(direction, self.centre_x[k], self.centre_y[k]);
                let at = (step * SV_SLOTS + slot) * BOX_FIELDS;
                out[at..at + BOX_FIELDS].copy_from_slice(&[
                    (lat - origin_lat) as f32,
                    (long - origin_long) as f32,
                    self.length[t],
                    self.width[t],
                ]);
            }
        }
    }
}

/// What a split file's payload holds (see the module documentation).
#[derive(Debug, Default, Serialize, Deserialize)]
pub(crate) struct StoredSplit {
    observed: usize,
    predicted: usize,
    change_periods: usize,
    recording: Vec<u32>,
    track_id: Vec<u32>,
    #[serde(with = "bulk::u8s")]
    direction: Vec<u8>,
    last_observed_frame: Vec<i64>,
    #[serde(with = "bulk::f64s")]
    origin_x: Vec<f64>,
    #[serde(with = "bulk::f64s")]
    origin_y: Vec<f64>,
    #[serde(with = "bulk::f32s")]
    tv_length: Vec<f32>,
    #[serde(with = "bulk::f32s")]
    tv_width: Vec<f32>,
    #[serde(with = "bulk::f32s")]
    last_velocity: Vec<f32>,
    #[serde(with = "bulk::u8s")]
    man_types: Vec<u8>,
    #[serde(with = "bulk::f32s")]
    man_times: Vec<f32>,
    sv_ids: Vec<u32>,
    #[serde(with = "bulk::f32s")]
    road_bounds: Vec<f32>,
    /// Per window: steps moved on from the previous window, 0 = stored in full.
    shift: Vec<u32>,
    /// The stored feature rows (`18` values each).
    #[serde(with = "bulk::f32s")]
    features: Vec<f32>,
    /// The stored steps' `[d_lat, d_long]` (history, then targets).
    #[serde(with = "bulk::f32s")]
    displacements: Vec<f32>,
    #[serde(with = "bulk::u8s")]
    labels: Vec<u8>,
    /// 0: no normalised inputs; 1: recomputed from the statistics; 2: stored.
    normalised: u8,
    #[serde(with = "bulk::f32s")]
    normalised_inputs: Vec<f32>,
    /// Per window: 1 when its boxes are stored, 0 when rebuilt from [`SvTracks`].
    #[serde(with = "bulk::u8s")]
    boxes_stored: Vec<u8>,
    #[serde(with = "bulk::f32s")]
    sv_boxes: Vec<f32>,
}

fn same_bits(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

/// Window `w`'s steps `[d_lat, d_long]`: history then targets.
fn displacement(set: &WindowSet, w: usize, k: usize) -> [f32; 2] {
    let o = set.observed;
    let v = if k < o {
        &set.history[(w * o + k) * 2..]
    } else {
        &set.targets[(w * set.predicted + k - o) * 2..]
    };
    [v[0], v[1]]
}

/// Whether window `w` repeats window `w - 1` moved on by `d` steps.
fn is_shift(set: &WindowSet, w: usize, d: usize) -> bool {
    let (o, n) = (set.observed, set.observed + set.predicted);
    if d == 0 || d >= n {
        return false;
    }
    if d < o {
        let (now, before) = (set.input(w), set.input(w - 1));
        if !same_bits(&now[..(o - d) * FEATURES], &before[d * FEATURES..]) {
            return false;
        }
    }
    let (now, before) = (set.labels(w), set.labels(w - 1));
    if now[..n - d] != before[d..] {
        return false;
    }
    (0..n - d).all(|k| {
        let (a, b) = (displacement(set, w, k), displacement(set, w - 1, k + d));
        a[0].to_bits() == b[0].to_bits() && a[1].to_bits() == b[1].to_bits()
    })
}

/// How a split's normalised inputs reach the file.
#[derive(Debug, Clone, Copy)]
pub(crate) enum NormalisedInputs<'a> {
    /// Recomputed on load when these statistics reproduce them bit for bit, else stored.
    Check(&'a Statistics),
    /// Recomputed on load from the dataset's statistics: for windows written before the
    /// statistics are known (streaming preparation), whose normalised inputs are by
    /// construction those statistics applied to the raw ones.
    FromFinalStatistics,
}

impl StoredSplit {
    pub(crate) fn encode(set: &WindowSet, svs: &SvTracks, normalised: NormalisedInputs) -> Self {
        let (o, p) = (set.observed, set.predicted);
        let n_steps = o + p;
        let mut out = StoredSplit {
            observed: o,
            predicted: p,
            change_periods: set.change_periods,
            recording: set.recording.clone(),
            track_id: set.track_id.clone(),
            direction: set.direction.clone(),
            last_observed_frame: set.last_observed_frame.clone(),
            origin_x: set.origin_x.clone(),
            origin_y: set.origin_y.clone(),
            tv_length: set.tv_length.clone(),
            tv_width: set.tv_width.clone(),
            last_velocity: set.last_velocity.clone(),
            man_types: set.man_types.clone(),
            man_times: set.man_times.clone(),
            sv_ids: set.sv_ids.clone(),
            road_bounds: set.road_bounds.clone(),
            ..StoredSplit::default()
        };
        for w in 0..set.len() {
            let d = (w > 0
                && set.recording[w] == set.recording[w - 1]
                && set.track_id[w] == set.track_id[w - 1])
                .then(|| {
                    let dec = svs.decimation_of(set.recording[w])?;
                    let frames = set.last_observed_frame[w] - set.last_observed_frame[w - 1];
                    (frames > 0 && frames % dec == 0).then(|| (frames / dec) as usize)
                })
                .flatten()
                .filter(|&d| is_shift(set, w, d))
                .unwrap_or(0);
            out.shift.push(d as u32);
            let new_from = if d == 0 { 0 } else { n_steps - d };
            let new_rows_from = if d == 0 { 0 } else { o.saturating_sub(d) };
            out.features
                .extend_from_slice(&set.input(w)[new_rows_from * FEATURES..]);
            for k in new_from..n_steps {
                out.displacements
                    .extend_from_slice(&displacement(set, w, k));
            }
            out.labels.extend_from_slice(&set.labels(w)[new_from..]);
        }
        out.normalised = match normalised {
            NormalisedInputs::FromFinalStatistics => 1,
            NormalisedInputs::Check(_) if set.inputs_normalised.is_empty() => 0,
            NormalisedInputs::Check(statistics) => {
                if same_bits(&statistics.normalised(&set.inputs), &set.inputs_normalised) {
                    1
                } else {
                    out.normalised_inputs = set.inputs_normalised.clone();
                    2
                }
            }
        };
        let per_window = p * SV_SLOTS * BOX_FIELDS;
        let rebuilt: Vec<bool> = (0..set.len())
            .into_par_iter()
            .map_init(
                || vec![0f32; per_window],
                |buffer, w| {
                    svs.rebuild_boxes(set, w, buffer);
                    same_bits(buffer, &set.sv_boxes[w * per_window..(w + 1) * per_window])
                },
            )
            .collect();
        for (w, &ok) in rebuilt.iter().enumerate() {
            out.boxes_stored.push(u8::from(!ok));
            if !ok {
                out.sv_boxes
                    .extend_from_slice(&set.sv_boxes[w * per_window..(w + 1) * per_window]);
            }
        }
        out
    }

    /// The window set back; an error says what is inconsistent.
    pub(crate) fn decode(
        self,
        svs: &SvTracks,
        statistics: &Statistics,
    ) -> Result<WindowSet, String> {
        let (o, p) = (self.observed, self.predicted);
        let n = self.track_id.len();
        let n_steps = o + p;
        if o == 0 || p == 0 {
            return Err(format!("{o} observed and {p} predicted steps"));
        }
        if self.shift.len() != n || self.boxes_stored.len() != n || self.recording.len() != n {
            return Err("per-window arrays of different lengths".to_owned());
        }
        let mut set = WindowSet {
            observed: o,
            predicted: p,
            change_periods: self.change_periods,
            recording: self.recording,
            track_id: self.track_id,
            direction: self.direction,
            last_observed_frame: self.last_observed_frame,
            origin_x: self.origin_x,
            origin_y: self.origin_y,
            tv_length: self.tv_length,
            tv_width: self.tv_width,
            last_velocity: self.last_velocity,
            inputs: Vec::with_capacity(n * o * FEATURES),
            inputs_normalised: Vec::new(),
            history: Vec::with_capacity(n * o * 2),
            targets: Vec::with_capacity(n * p * 2),
            labels: Vec::with_capacity(n * n_steps),
            man_types: self.man_types,
            man_times: self.man_times,
            sv_ids: self.sv_ids,
            sv_boxes: Vec::new(),
            road_bounds: self.road_bounds,
        };
        let short = || "stored steps end early".to_owned();
        let (mut feature_at, mut step_at) = (0usize, 0usize);
        // This window's displacements, and the previous one's.
        let mut steps: Vec<[f32; 2]> = Vec::with_capacity(n_steps);
        let mut previous: Vec<[f32; 2]> = Vec::with_capacity(n_steps);
        for w in 0..n {
            let d = self.shift[w] as usize;
            if d > 0 && (w == 0 || d >= n_steps) {
                return Err(format!("window {w} moves on by {d} steps"));
            }
            let (new_rows, new_steps) = if d == 0 { (o, n_steps) } else { (d.min(o), d) };
            if d > 0 && d < o {
                let start = (w - 1) * o * FEATURES + d * FEATURES;
                set.inputs
                    .extend_from_within(start..start + (o - d) * FEATURES);
            }
            let rows = self
                .features
                .get(feature_at..feature_at + new_rows * FEATURES)
                .ok_or_else(short)?;
            set.inputs.extend_from_slice(rows);
            feature_at += new_rows * FEATURES;

            std::mem::swap(&mut steps, &mut previous);
            steps.clear();
            if d > 0 {
                steps.extend_from_slice(&previous[d..]);
                let start = (w - 1) * n_steps + d;
                set.labels.extend_from_within(start..start + n_steps - d);
            }
            let pairs = self
                .displacements
                .get(step_at * 2..(step_at + new_steps) * 2)
                .ok_or_else(short)?;
            steps.extend(pairs.chunks_exact(2).map(|c| [c[0], c[1]]));
            let labels = self
                .labels
                .get(step_at..step_at + new_steps)
                .ok_or_else(short)?;
            set.labels.extend_from_slice(labels);
            step_at += new_steps;
            for s in &steps[..o] {
                set.history.extend_from_slice(s);
            }
            for s in &steps[o..] {
                set.targets.extend_from_slice(s);
            }
        }
        if feature_at != self.features.len() || step_at * 2 != self.displacements.len() {
            return Err("stored steps left over".to_owned());
        }
        match self.normalised {
            0 => {}
            1 => statistics.normalise_inputs(&mut set),
            2 => set.inputs_normalised = self.normalised_inputs,
            other => return Err(format!("unknown normalisation tag {other}")),
        }
        if set.sv_ids.len() != n * SV_SLOTS
            || set.origin_x.len() != n
            || set.origin_y.len() != n
            || set.direction.len() != n
            || set.last_observed_frame.len() != n
        {
            return Err("per-window arrays of different lengths".to_owned());
        }
        let per_window = p * SV_SLOTS * BOX_FIELDS;
        let stored = self.boxes_stored.iter().filter(|&&s| s != 0).count();
        if self.sv_boxes.len() != stored * per_window {
            return Err(format!(
                "{} stored box values for {stored} windows",
                self.sv_boxes.len()
            ));
        }
        // Where each window's stored boxes start, for the windows that have them.
        let mut stored_at = Vec::with_capacity(n);
        let mut next = 0usize;
        for &s in &self.boxes_stored {
            stored_at.push((s != 0).then_some(next));
            next += usize::from(s != 0);
        }
        let mut boxes = vec![0f32; n * per_window];
        let raw = &self.sv_boxes;
        let view = &set;
        boxes
            .par_chunks_mut(per_window.max(1))
            .zip(stored_at.par_iter())
            .enumerate()
            .for_each(|(w, (out, at))| match at {
                Some(k) => out.copy_from_slice(&raw[k * per_window..(k + 1) * per_window]),
                None => svs.rebuild_boxes(view, w, out),
            });
        set.sv_boxes = boxes;
        Ok(set)
    }
}
