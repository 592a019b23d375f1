//! The model input of every vehicle with enough history at one frame: what `mmntp predict`
//! feeds the model, built by the same rules as the training windows (`windows.rs`: the
//! decimation grid, the features, the displacement into the last observed step).

use crate::features::{RecordingIndex, FEATURES};
use crate::recording::Track;
use crate::windows::{step_displacement, track_samples, WindowConfig};

/// First and last frame at which `track` can be a target: a frame on the `decimation` grid
/// with `observed - 1` steps of the track before it.
pub fn eligible_frames(track: &Track, decimation: i64, observed: usize) -> Option<(i64, i64)> {
    let dec = decimation;
    let first = track.frame.first()?;
    let last = track.frame.last()?;
    let first_step = first.div_euclid(dec) * dec + if first.rem_euclid(dec) == 0 { 0 } else { dec };
    let last_step = last.div_euclid(dec) * dec;
    let start = first_step + (observed as i64 - 1) * dec;
    (start <= last_step).then_some((start, last_step))
}

/// One vehicle's observation ending at a frame.
#[derive(Debug, Clone)]
pub struct ObservedWindow<'a> {
    /// The target vehicle.
    pub track: &'a Track,
    /// `observed` steps of raw (not normalised) features, oldest first.
    pub features: Vec<[f32; FEATURES]>,
    /// The displacement `[lat, long]` into the last observed step, metres.
    pub last_displacement: [f32; 2],
    /// The displacement into every observed step, `[d_lat, d_long]` flat, oldest first (a
    /// dataset window's history, [`crate::WindowSet::history`]).
    pub history: Vec<f32>,
    /// The recorded velocity `[lat, long]` at the last observed step (m/s), where the format
    /// records one (the rule of [`crate::WindowSet::recorded_velocity`]).
    pub recorded_velocity: Option<[f32; 2]>,
    /// The track's row of each observed step.
    pub rows: Vec<usize>,
}

/// The observation of `track` ending at `frame`; `None` if the track has no step at `frame`
/// or fewer than `config.observed` steps up to it.
pub fn window_at<'a>(
    index: &RecordingIndex<'a>,
    track: &'a Track,
    config: &WindowConfig,
    frame: i64,
) -> Option<ObservedWindow<'a>> {
    let samples = track_samples(index, track, config);
    let steps = &samples.steps;
    let s = steps.frame.iter().position(|&f| f == frame)?;
    let a = (s + 1).checked_sub(config.observed)?;
    Some(ObservedWindow {
        track,
        features: samples.features[a..=s].to_vec(),
        last_displacement: step_displacement(steps, s, config.step_seconds()),
        history: (a..=s)
            .flat_map(|i| step_displacement(steps, i, config.step_seconds()))
            .collect(),
        recorded_velocity: index
            .recording
            .source
            .records_velocity()
            .then(|| [steps.lat_velocity[s] as f32, steps.long_velocity[s] as f32]),
        rows: steps.row[a..=s].to_vec(),
    })
}

/// The observation of every vehicle (or of `vehicle` only) with `config.observed` steps of
/// history at `frame`, in the recording's track order.
pub fn windows_at<'a>(
    index: &RecordingIndex<'a>,
    config: &WindowConfig,
    frame: i64,
    vehicle: Option<u32>,
) -> Vec<ObservedWindow<'a>> {
    let recording: &'a crate::Recording = index.recording;
    recording
        .tracks
        .iter()
        .filter(|t| vehicle.is_none_or(|v| v == t.id))
        .filter(|t| {
            eligible_frames(t, index.decimation, config.observed)
                .is_some_and(|(s, e)| (s..=e).contains(&frame))
        })
        .filter_map(|t| window_at(index, t, config, frame))
        .collect()
}
