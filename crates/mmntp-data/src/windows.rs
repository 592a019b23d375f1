//! Windows of observed and predicted steps, stored struct-of-arrays (SPEC section 1.2, items
//! 5, 7 and 8).
//!
//! A window starting at step `a` of a track observes steps `a .. a + T_obs`, predicts
//! `a + T_obs .. a + T_obs + T_pred` and needs `lookahead` more steps in the same track (the
//! labels look ahead). A track of `n` steps gives `(n - T_obs - T_pred - lookahead) / stride
//! + 1` windows (none if shorter). Every track is a target vehicle.

use serde::{Deserialize, Serialize};

use crate::error::DataError;
use crate::features::{direction_sign, RecordingIndex, TrackSteps, FEATURES, SV_SLOTS};
use crate::labels::{lateral_slopes, manoeuvre_labels, ManoeuvreVector, LK};
use crate::recording::{DrivingDirection, Track};

/// Floats per SV box: centre lateral, centre longitudinal, length, width.
pub const BOX_FIELDS: usize = 4;

/// How tracks are cut into windows. `Default` is the SPEC's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WindowConfig {
    /// Steps per second after decimation (5: one step = 0.2 s).
    pub step_rate: f64,
    /// Observed steps (15 = 3 s).
    pub observed: usize,
    /// Predicted steps (25 = 5 s).
    pub predicted: usize,
    /// Further steps that must exist after the prediction horizon (5).
    pub lookahead: usize,
    /// Steps between the starts of consecutive windows of a track (1).
    pub stride: usize,
    /// Change periods `C` of the manoeuvre vector (2).
    pub change_periods: usize,
    /// Steps in the lateral-slope fit: the step and the next 4 (5).
    pub slope_window: usize,
}

impl Default for WindowConfig {
    fn default() -> Self {
        WindowConfig {
            step_rate: mmntp_vocab::STEP_HZ,
            observed: 15,
            predicted: 25,
            lookahead: 5,
            stride: 1,
            change_periods: 2,
            slope_window: 5,
        }
    }
}

impl WindowConfig {
    pub fn validate(&self) -> Result<(), DataError> {
        let problem = if !(self.step_rate.is_finite() && self.step_rate > 0.0) {
            Some("step_rate must be positive")
        } else if self.observed == 0 {
            Some("observed must be at least 1")
        } else if self.change_periods == 0 || self.predicted < self.change_periods {
            Some("need 1 <= change_periods <= predicted")
        } else if self.stride == 0 {
            Some("stride must be at least 1")
        } else if self.slope_window < 2 {
            Some("slope_window must be at least 2")
        } else {
            None
        };
        match problem {
            Some(reason) => Err(DataError::InvalidConfig {
                reason: reason.to_owned(),
            }),
            None => Ok(()),
        }
    }

    /// Steps a track needs for one window.
    pub fn span(&self) -> usize {
        self.observed + self.predicted + self.lookahead
    }

    /// Labels stored per window: observed and predicted steps.
    pub fn labelled(&self) -> usize {
        self.observed + self.predicted
    }

    /// Windows a track of `steps` steps gives.
    pub fn windows_in(&self, steps: usize) -> usize {
        if steps < self.span() {
            0
        } else {
            (steps - self.span()) / self.stride + 1
        }
    }

    /// Seconds per step.
    pub fn step_seconds(&self) -> f64 {
        1.0 / self.step_rate
    }
}

/// Windows, struct-of-arrays: window `w`'s slice of a flat array is `w * stride .. (w + 1) *
/// stride` with the stride given next to each field. Positions are in the common frame
/// (metres; lateral positive to the left, longitudinal along travel) and, unless said
/// otherwise, lateral first. `==` is false for sets with absent SV boxes (NaN); compare
/// [`crate::dataset::encode_split`] bytes for bit-exactness.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct WindowSet {
    pub observed: usize,
    pub predicted: usize,
    pub change_periods: usize,
    /// Index into the dataset's recording names.
    pub recording: Vec<u32>,
    pub track_id: Vec<u32>,
    /// highD driving direction code (1 or 2).
    #[serde(with = "bulk::u8s")]
    pub direction: Vec<u8>,
    /// The last observed step's frame, in the recording's own numbering.
    pub last_observed_frame: Vec<i64>,
    /// The TV's box centre at the last observed step, image axes (metres): with `direction`,
    /// what [`WindowSet::to_image`] needs to report predictions in recording coordinates.
    pub origin_x: Vec<f64>,
    pub origin_y: Vec<f64>,
    #[serde(with = "bulk::f32s")]
    pub tv_length: Vec<f32>,
    #[serde(with = "bulk::f32s")]
    pub tv_width: Vec<f32>,
    /// `2` per window: the TV's recorded velocity `[v_lat, v_long]` (m/s, common frame) at
    /// the last observed step, as the recording gives it; NaN when the format has no
    /// recorded velocity (NGSIM's reader derives it from positions by central differences,
    /// which looks one frame ahead), see
    /// [`crate::recording::SourceFormat::records_velocity`].
    #[serde(with = "bulk::f32s")]
    pub last_velocity: Vec<f32>,
    /// `observed * 18` raw features per window.
    #[serde(with = "bulk::f32s")]
    pub inputs: Vec<f32>,
    /// `observed * 18` min-max normalised features (empty until statistics are applied).
    #[serde(with = "bulk::f32s")]
    pub inputs_normalised: Vec<f32>,
    /// `observed * 2` per-step displacements `[d_lat, d_long]` of the observed steps (m).
    #[serde(with = "bulk::f32s")]
    pub history: Vec<f32>,
    /// `predicted * 2` per-step displacements `[d_lat, d_long]` (m).
    #[serde(with = "bulk::f32s")]
    pub targets: Vec<f32>,
    /// `observed + predicted` per-step labels (LK 0, RLC 1, LLC 2).
    #[serde(with = "bulk::u8s")]
    pub labels: Vec<u8>,
    /// `change_periods + 1` manoeuvre types.
    #[serde(with = "bulk::u8s")]
    pub man_types: Vec<u8>,
    /// `change_periods` normalised change times, `-1` = no change.
    #[serde(with = "bulk::f32s")]
    pub man_times: Vec<f32>,
    /// `8` SV ids at the last observed step, [`crate::SvSlot`] order, `0` = none.
    pub sv_ids: Vec<u32>,
    /// `predicted * 8 * 4` ground-truth boxes of those SVs at each future step: centre lat,
    /// centre long (relative to the TV's last observed centre), length, width. All four
    /// are NaN when the slot is empty or the SV has left the recording.
    #[serde(with = "bulk::f32s")]
    pub sv_boxes: Vec<f32>,
    /// `2` lateral positions of the TV carriageway's outermost markings, `[right, left]`,
    /// relative to the TV's last observed centre.
    #[serde(with = "bulk::f32s")]
    pub road_bounds: Vec<f32>,
}

impl WindowSet {
    pub fn new(config: &WindowConfig) -> Self {
        WindowSet {
            observed: config.observed,
            predicted: config.predicted,
            change_periods: config.change_periods,
            ..Default::default()
        }
    }

    /// An empty set with room for `n` windows (growing the big arrays window by window would
    /// copy them over and over).
    pub fn with_capacity(config: &WindowConfig, n: usize) -> Self {
        let (o, p, c) = (config.observed, config.predicted, config.change_periods);
        WindowSet {
            observed: o,
            predicted: p,
            change_periods: c,
            recording: Vec::with_capacity(n),
            track_id: Vec::with_capacity(n),
            direction: Vec::with_capacity(n),
            last_observed_frame: Vec::with_capacity(n),
            origin_x: Vec::with_capacity(n),
            origin_y: Vec::with_capacity(n),
            tv_length: Vec::with_capacity(n),
            tv_width: Vec::with_capacity(n),
            last_velocity: Vec::with_capacity(n * 2),
            inputs: Vec::with_capacity(n * o * FEATURES),
            inputs_normalised: Vec::new(),
            history: Vec::with_capacity(n * o * 2),
            targets: Vec::with_capacity(n * p * 2),
            labels: Vec::with_capacity(n * (o + p)),
            man_types: Vec::with_capacity(n * (c + 1)),
            man_times: Vec::with_capacity(n * c),
            sv_ids: Vec::with_capacity(n * SV_SLOTS),
            sv_boxes: Vec::with_capacity(n * p * SV_SLOTS * BOX_FIELDS),
            road_bounds: Vec::with_capacity(n * 2),
        }
    }

    /// All windows of `parts`, in order.
    pub fn concat(config: &WindowConfig, parts: Vec<WindowSet>) -> WindowSet {
        let n = parts.iter().map(WindowSet::len).sum();
        let mut all = WindowSet::with_capacity(config, n);
        for part in parts {
            all.append(part);
        }
        all
    }

    pub fn len(&self) -> usize {
        self.track_id.len()
    }

    pub fn is_empty(&self) -> bool {
        self.track_id.is_empty()
    }

    pub fn input(&self, w: usize) -> &[f32] {
        let n = self.observed * FEATURES;
        &self.inputs[w * n..(w + 1) * n]
    }

    pub fn input_normalised(&self, w: usize) -> &[f32] {
        let n = self.observed * FEATURES;
        &self.inputs_normalised[w * n..(w + 1) * n]
    }

    pub fn history(&self, w: usize) -> &[f32] {
        &self.history[w * self.observed * 2..(w + 1) * self.observed * 2]
    }

    pub fn target(&self, w: usize) -> &[f32] {
        &self.targets[w * self.predicted * 2..(w + 1) * self.predicted * 2]
    }

    pub fn labels(&self, w: usize) -> &[u8] {
        let n = self.observed + self.predicted;
        &self.labels[w * n..(w + 1) * n]
    }

    /// The predicted steps' labels.
    pub fn future_labels(&self, w: usize) -> &[u8] {
        &self.labels(w)[self.observed..]
    }

    pub fn manoeuvre(&self, w: usize) -> ManoeuvreVector {
        let c = self.change_periods;
        ManoeuvreVector {
            types: self.man_types[w * (c + 1)..(w + 1) * (c + 1)].to_vec(),
            change_times: self.man_times[w * c..(w + 1) * c].to_vec(),
        }
    }

    pub fn sv_ids(&self, w: usize) -> &[u32] {
        &self.sv_ids[w * SV_SLOTS..(w + 1) * SV_SLOTS]
    }

    /// The box `[lat, long, length, width]` of SV `slot` at future step `step`, if present.
    pub fn sv_box(&self, w: usize, step: usize, slot: usize) -> Option<[f32; BOX_FIELDS]> {
        let i = ((w * self.predicted + step) * SV_SLOTS + slot) * BOX_FIELDS;
        let b = &self.sv_boxes[i..i + BOX_FIELDS];
        (!b[0].is_nan()).then(|| [b[0], b[1], b[2], b[3]])
    }

    /// `[right, left]` road bounds relative to the TV's last observed centre.
    pub fn road_bounds(&self, w: usize) -> [f32; 2] {
        [self.road_bounds[2 * w], self.road_bounds[2 * w + 1]]
    }

    /// The recorded velocity `[v_lat, v_long]` (m/s) at the last observed step, if the
    /// recording's format has one.
    pub fn recorded_velocity(&self, w: usize) -> Option<[f32; 2]> {
        let v = [self.last_velocity[2 * w], self.last_velocity[2 * w + 1]];
        v.iter().all(|x| x.is_finite()).then_some(v)
    }

    pub fn driving_direction(&self, w: usize) -> DrivingDirection {
        if self.direction[w] == 2 {
            DrivingDirection::Lower
        } else {
            DrivingDirection::Upper
        }
    }

    /// A position relative to the TV's last observed centre in the common frame (a cumulated
    /// prediction) to the recording's image axes: the box centre `(x, y)` in metres.
    pub fn to_image(&self, w: usize, lat: f64, long: f64) -> (f64, f64) {
        let s = direction_sign(self.driving_direction(w));
        (self.origin_x[w] - s * long, self.origin_y[w] + s * lat)
    }

    /// Whether any predicted step is a lane change.
    pub fn has_lane_change(&self, w: usize) -> bool {
        self.future_labels(w).iter().any(|&m| m != LK)
    }

    /// Appends window `w` of `other` (same layout).
    pub fn push_from(&mut self, other: &WindowSet, w: usize) {
        fn copy<T: Copy>(dst: &mut Vec<T>, src: &[T], w: usize, n: usize) {
            if n > 0 && src.len() >= (w + 1) * n {
                dst.extend_from_slice(&src[w * n..(w + 1) * n]);
            }
        }
        let (o, p, c) = (self.observed, self.predicted, self.change_periods);
        copy(&mut self.recording, &other.recording, w, 1);
        copy(&mut self.track_id, &other.track_id, w, 1);
        copy(&mut self.direction, &other.direction, w, 1);
        copy(
            &mut self.last_observed_frame,
            &other.last_observed_frame,
            w,
            1,
        );
        copy(&mut self.origin_x, &other.origin_x, w, 1);
        copy(&mut self.origin_y, &other.origin_y, w, 1);
        copy(&mut self.tv_length, &other.tv_length, w, 1);
        copy(&mut self.tv_width, &other.tv_width, w, 1);
        copy(&mut self.last_velocity, &other.last_velocity, w, 2);
        copy(&mut self.inputs, &other.inputs, w, o * FEATURES);
        copy(
            &mut self.inputs_normalised,
            &other.inputs_normalised,
            w,
            o * FEATURES,
        );
        copy(&mut self.history, &other.history, w, o * 2);
        copy(&mut self.targets, &other.targets, w, p * 2);
        copy(&mut self.labels, &other.labels, w, o + p);
        copy(&mut self.man_types, &other.man_types, w, c + 1);
        copy(&mut self.man_times, &other.man_times, w, c);
        copy(&mut self.sv_ids, &other.sv_ids, w, SV_SLOTS);
        copy(
            &mut self.sv_boxes,
            &other.sv_boxes,
            w,
            p * SV_SLOTS * BOX_FIELDS,
        );
        copy(&mut self.road_bounds, &other.road_bounds, w, 2);
    }

    /// The windows at `indices`, in that order.
    pub fn select(&self, indices: &[usize]) -> WindowSet {
        let mut out = WindowSet {
            observed: self.observed,
            predicted: self.predicted,
            change_periods: self.change_periods,
            ..Default::default()
        };
        for &w in indices {
            out.push_from(self, w);
        }
        out
    }

    /// Appends all of `other`.
    pub fn append(&mut self, other: WindowSet) {
        self.recording.extend(other.recording);
        self.track_id.extend(other.track_id);
        self.direction.extend(other.direction);
        self.last_observed_frame.extend(other.last_observed_frame);
        self.origin_x.extend(other.origin_x);
        self.origin_y.extend(other.origin_y);
        self.tv_length.extend(other.tv_length);
        self.tv_width.extend(other.tv_width);
        self.last_velocity.extend(other.last_velocity);
        self.inputs.extend(other.inputs);
        self.inputs_normalised.extend(other.inputs_normalised);
        self.history.extend(other.history);
        self.targets.extend(other.targets);
        self.labels.extend(other.labels);
        self.man_types.extend(other.man_types);
        self.man_times.extend(other.man_times);
        self.sv_ids.extend(other.sv_ids);
        self.sv_boxes.extend(other.sv_boxes);
        self.road_bounds.extend(other.road_bounds);
    }

    /// Checks that every array has the length its window count implies (after decoding a
    /// file, so that accessors cannot panic). Returns what is wrong.
    pub fn check_layout(&self) -> Result<(), String> {
        let n = self.len();
        let (o, p, c) = (self.observed, self.predicted, self.change_periods);
        let normalised = if self.inputs_normalised.is_empty() {
            0
        } else {
            n * o * FEATURES
        };
        if c == 0 || c > p {
            return Err(format!("{c} change periods for {p} predicted steps"));
        }
        let expected: [(&str, usize, usize); 18] = [
            ("recording", self.recording.len(), n),
            ("direction", self.direction.len(), n),
            ("last_observed_frame", self.last_observed_frame.len(), n),
            ("origin_x", self.origin_x.len(), n),
            ("origin_y", self.origin_y.len(), n),
            ("tv_length", self.tv_length.len(), n),
            ("tv_width", self.tv_width.len(), n),
            ("last_velocity", self.last_velocity.len(), n * 2),
            ("inputs", self.inputs.len(), n * o * FEATURES),
            (
                "inputs_normalised",
                self.inputs_normalised.len(),
                normalised,
            ),
            ("history", self.history.len(), n * o * 2),
            ("targets", self.targets.len(), n * p * 2),
            ("labels", self.labels.len(), n * (o + p)),
            ("man_types", self.man_types.len(), n * (c + 1)),
            ("man_times", self.man_times.len(), n * c),
            ("sv_ids", self.sv_ids.len(), n * SV_SLOTS),
            (
                "sv_boxes",
                self.sv_boxes.len(),
                n * p * SV_SLOTS * BOX_FIELDS,
            ),
            ("road_bounds", self.road_bounds.len(), n * 2),
        ];
        for (name, found, wanted) in expected {
            if found != wanted {
                return Err(format!(
                    "array {name} has {found} values, {n} windows need {wanted}"
                ));
            }
        }
        let classes = crate::labels::MANOEUVRES as u8;
        if self
            .labels
            .iter()
            .chain(&self.man_types)
            .any(|&m| m >= classes)
        {
            return Err("a manoeuvre label is not 0, 1 or 2".to_owned());
        }
        Ok(())
    }
}

/// Per-step quantities of one track that its windows share.
#[derive(Debug, Clone)]
pub struct TrackSamples {
    pub steps: TrackSteps,
    /// `8` SV ids per step.
    pub svs: Vec<[u32; SV_SLOTS]>,
    /// `18` features per step.
    pub features: Vec<[f32; FEATURES]>,
    /// One label per step.
    pub labels: Vec<u8>,
}

/// Steps, SVs, features and labels of a whole track.
pub fn track_samples(
    index: &RecordingIndex<'_>,
    track: &Track,
    config: &WindowConfig,
) -> TrackSamples {
    let steps = index.steps(track);
    let svs: Vec<[u32; SV_SLOTS]> = steps
        .row
        .iter()
        .map(|&row| index.surrounding_vehicles(track, row))
        .collect();
    let features = (0..steps.len())
        .map(|s| index.features(track, &steps, s, &svs[s]).map(|v| v as f32))
        .collect();
    let slopes = lateral_slopes(&steps.lat, config.slope_window);
    let labels = manoeuvre_labels(&steps.lane, &slopes);
    TrackSamples {
        steps,
        svs,
        features,
        labels,
    }
}

/// Per-step labels of a track, without features: what splitting and balancing need.
pub fn track_labels(index: &RecordingIndex<'_>, track: &Track, config: &WindowConfig) -> Vec<u8> {
    let steps = index.steps(track);
    manoeuvre_labels(
        &steps.lane,
        &lateral_slopes(&steps.lat, config.slope_window),
    )
}

/// Appends all windows of one track to `out`.
pub fn track_windows(
    index: &RecordingIndex<'_>,
    recording: u32,
    track: &Track,
    config: &WindowConfig,
    out: &mut WindowSet,
) {
    // Even counting generously the track may be too short: skip the feature work.
    if config.windows_in(track.len().div_ceil(index.decimation as usize) + 1) == 0 {
        return;
    }
    let samples = track_samples(index, track, config);
    let windows: Vec<usize> = (0..config.windows_in(samples.steps.len())).collect();
    windows_from_samples(index, recording, track, config, &samples, &windows, out);
}

/// Displacement `[lat, long]` into step `s` from step `s - 1` (metres); the first step of a
/// track has no predecessor, so its displacement is the recorded velocity times one step of
/// `dt` seconds.
pub fn step_displacement(steps: &TrackSteps, s: usize, dt: f64) -> [f32; 2] {
    if s == 0 {
        [
            (steps.lat_velocity[0] * dt) as f32,
            (steps.long_velocity[0] * dt) as f32,
        ]
    } else {
        [
            (steps.lat[s] - steps.lat[s - 1]) as f32,
            (steps.long[s] - steps.long[s - 1]) as f32,
        ]
    }
}

/// Appends window number `k` (starting at step `k * stride`) for each `k` in `windows`.
pub fn windows_from_samples(
    index: &RecordingIndex<'_>,
    recording: u32,
    track: &Track,
    config: &WindowConfig,
    samples: &TrackSamples,
    windows: &[usize],
    out: &mut WindowSet,
) {
    let steps = &samples.steps;
    let (o, p, c) = (config.observed, config.predicted, config.change_periods);
    let dt = config.step_seconds();
    let direction = track.direction;
    let carriageway = index.carriageway_in_use(direction);
    let (road_right, road_left) = carriageway.bounds();
    let recorded_velocity = index.recording.source.records_velocity();
    let displacement = |s: usize| step_displacement(steps, s, dt);
    for &k in windows {
        let a = k * config.stride;
        let last = a + o - 1;
        let (origin_lat, origin_long) = (steps.lat[last], steps.long[last]);
        out.recording.push(recording);
        out.track_id.push(track.id);
        out.direction.push(direction.code());
        out.last_observed_frame.push(steps.frame[last]);
        let (cx, cy) = track.centre(steps.row[last]);
        out.origin_x.push(cx);
        out.origin_y.push(cy);
        out.tv_length.push(track.length as f32);
        out.tv_width.push(track.width as f32);
        if recorded_velocity {
            out.last_velocity.push(steps.lat_velocity[last] as f32);
            out.last_velocity.push(steps.long_velocity[last] as f32);
        } else {
            out.last_velocity.extend_from_slice(&[f32::NAN; 2]);
        }
        for s in a..a + o {
            out.inputs.extend_from_slice(&samples.features[s]);
            out.history.extend_from_slice(&displacement(s));
        }
        for s in a + o..a + o + p {
            out.targets.extend_from_slice(&displacement(s));
        }
        out.labels.extend_from_slice(&samples.labels[a..a + o + p]);
        let manoeuvre = ManoeuvreVector::from_labels(&samples.labels[a + o..a + o + p], c);
        out.man_types.extend_from_slice(&manoeuvre.types);
        out.man_times.extend_from_slice(&manoeuvre.change_times);
        let svs = samples.svs[last];
        out.sv_ids.extend_from_slice(&svs);
        let sv_tracks = svs.map(|id| index.track(id));
        for s in a + o..a + o + p {
            let frame = steps.frame[s];
            for sv in sv_tracks {
                match sv.and_then(|sv| Some((sv, sv.row_of(frame)?))) {
                    Some((sv, row)) => {
                        let (x, y) = sv.centre(row);
                        let (lat, long) = crate::features::to_common(direction, x, y);
                        out.sv_boxes.extend_from_slice(&[
                            (lat - origin_lat) as f32,
                            (long - origin_long) as f32,
                            sv.length as f32,
                            sv.width as f32,
                        ]);
                    }
                    None => out.sv_boxes.extend_from_slice(&[f32::NAN; BOX_FIELDS]),
                }
            }
        }
        out.road_bounds.push((road_right - origin_lat) as f32);
        out.road_bounds.push((road_left - origin_lat) as f32);
    }
}

/// Big arrays as one byte string each instead of element by element: bincode then copies them
/// in one go (several times faster on a dataset of gigabytes). Floats are little-endian.
pub(crate) mod bulk {
    use serde::de::{Error, SeqAccess, Visitor};
    use serde::{Deserializer, Serializer};

    struct Bytes;

    impl<'de> Visitor<'de> for Bytes {
        type Value = Vec<u8>;

        fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str("a byte string")
        }

        fn visit_bytes<E: Error>(self, v: &[u8]) -> Result<Vec<u8>, E> {
            Ok(v.to_vec())
        }

        fn visit_byte_buf<E: Error>(self, v: Vec<u8>) -> Result<Vec<u8>, E> {
            Ok(v)
        }

        fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Vec<u8>, A::Error> {
            let mut out = Vec::with_capacity(seq.size_hint().unwrap_or(0).min(1 << 20));
            while let Some(b) = seq.next_element::<u8>()? {
                out.push(b);
            }
            Ok(out)
        }
    }

    pub mod u8s {
        use super::*;

        pub fn serialize<S: Serializer>(v: &[u8], s: S) -> Result<S::Ok, S::Error> {
            s.serialize_bytes(v)
        }

        pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<u8>, D::Error> {
            d.deserialize_byte_buf(Bytes)
        }
    }

    pub mod f32s {
        use super::*;

        pub fn serialize<S: Serializer>(v: &[f32], s: S) -> Result<S::Ok, S::Error> {
            let mut bytes = Vec::with_capacity(v.len() * 4);
            for x in v {
                bytes.extend_from_slice(&x.to_le_bytes());
            }
            s.serialize_bytes(&bytes)
        }

        pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f32>, D::Error> {
            let bytes = d.deserialize_byte_buf(Bytes)?;
            if bytes.len() % 4 != 0 {
                return Err(D::Error::custom(format!(
                    "{} bytes is not a whole number of f32 values",
                    bytes.len()
                )));
            }
            Ok(bytes
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect())
        }
    }
    pub mod f64s {
        use super::*;

        pub fn serialize<S: Serializer>(v: &[f64], s: S) -> Result<S::Ok, S::Error> {
            let mut bytes = Vec::with_capacity(v.len() * 8);
            for x in v {
                bytes.extend_from_slice(&x.to_le_bytes());
            }
            s.serialize_bytes(&bytes)
        }

        pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
            let bytes = d.deserialize_byte_buf(Bytes)?;
            if bytes.len() % 8 != 0 {
                return Err(D::Error::custom(format!(
                    "{} bytes is not a whole number of f64 values",
                    bytes.len()
                )));
            }
            Ok(bytes
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
                .collect())
        }
    }
}
