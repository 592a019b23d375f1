//! `mmntp predict`: run a checkpoint on a recording at one frame, or on observation windows
//! given as JSON.

use std::path::{Path, PathBuf};

use clap::Args;
use mmntp_data::at_frame::{eligible_frames, windows_at};
use mmntp_data::{RecordingIndex, WindowConfig, FEATURES};
use mmntp_nn::infer::StepGaussian;
use mmntp_nn::{load_checkpoint, Checkpoint, Prediction, Predictor};
use serde::{Deserialize, Serialize};

use mmntp_cli::glue;

use crate::input::{read_one, resolve_format, InputFormat};

#[derive(Args, Debug)]
#[command(after_help = "\
Recording mode (--format FORMAT INPUT): every vehicle with 3 s of history at --frame (default: \
the frame between 25 % and 75 % of the recording at which the most vehicles qualify, nearest \
the middle on ties) is predicted. The JSON holds, per vehicle, its modes sorted by \
probability with manoeuvre vectors, per-step manoeuvres, positions and position covariances \
(steps treated as independent) both in the target's road frame (lat, long in metres relative \
to its last observed centre) and in the input file's own coordinates (`origin`, `history`, \
`positions`, `covariances`; the file's `coordinates` names them): \
highD: box centre x, y in metres (the file's x, y plus half the box); \
NGSIM: Local_X, Local_Y in feet, the front centre, as in the file; \
CommonRoad: the scenario's x, y in metres (vehicle centre), plus orientations in radians \
(`history_orientation_rad` from the recorded states, `orientations_rad` the heading of each \
predicted step); \
exiD: the reader's Frenet frame (x = s along its reference line, y = y0 - d, metres), not the \
file's xCenter, yCenter.

Windows mode (--windows IN.json): the features and last displacements are given directly; \
--raw means they are already normalised (outputs stay normalised too). Without --raw, and in \
recording mode, inputs are normalised with the checkpoint's statistics (a feature constant in \
training maps to 0).")]
pub struct PredictArgs {
    /// Model checkpoint (`.safetensors`).
    #[arg(long)]
    checkpoint: PathBuf,
    /// Recording format of INPUT (default: told from the file).
    #[arg(long, value_enum, requires = "input")]
    format: Option<InputFormat>,
    /// Recording: a highD/exiD directory or `XX_tracks.csv`, an NGSIM file, a CommonRoad XML.
    #[arg(conflicts_with = "windows")]
    input: Option<PathBuf>,
    /// Recording id in a highD/exiD directory (default: the first), or NGSIM period (1-based).
    #[arg(long)]
    recording: Option<String>,
    /// Frame to predict from (recording's own numbering).
    #[arg(long)]
    frame: Option<i64>,
    /// Only this vehicle (track id).
    #[arg(long)]
    vehicle: Option<u32>,
    /// Mend isolated motion glitches in the recording (and, for highD, rows with missing
    /// values, unsorted or repeated rows, short gaps) instead of refusing it; what was
    /// repaired goes to stderr.
    #[arg(long, requires = "input")]
    repair: bool,
    /// Input JSON: `{"windows": [[[features] x obs_len], ...], "last_displacements": [[d_lat, d_long], ...]}`.
    /// `last_displacements` are the decoder inputs in metres: the last observed displacement,
    /// or for a checkpoint with `anchor = "velocity"` the recorded velocity times 0.2 s. A
    /// checkpoint with `prior = "linear"` also needs `"histories": [[[d_lat, d_long] x obs_len], ...]`,
    /// the displacement into every observed step.
    #[arg(long, required_unless_present = "input")]
    windows: Option<PathBuf>,
    /// Inputs are already normalised model inputs and outputs stay normalised; without it,
    /// inputs are in physical units and normalised with the checkpoint's statistics.
    #[arg(long)]
    raw: bool,
    /// Output JSON file.
    #[arg(long)]
    out: PathBuf,
    /// Threads for the matrix products.
    #[arg(long, default_value_t = 1)]
    threads: usize,
}

#[derive(Deserialize)]
struct WindowsFile {
    windows: Vec<Vec<Vec<f32>>>,
    last_displacements: Vec<[f32; 2]>,
    #[serde(default)]
    histories: Option<Vec<Vec<[f32; 2]>>>,
}

/// The JSON record of one target written by `mmntp predict` (and read by the PyTorch
/// parity script): every per-mode list is in the same order, most probable first; `modes`
/// gives each entry's index in the model output. Gaussians and change times are normalised.
#[derive(Serialize)]
struct PredictionRecord {
    /// Output index of each mode.
    modes: Vec<usize>,
    /// Probability of each mode.
    mode_probabilities: Vec<f32>,
    /// `N x (C+1)` manoeuvre types.
    manoeuvre_types: Vec<Vec<u8>>,
    /// `N x C` normalised change times.
    change_times: Vec<Vec<f32>>,
    /// `N x pred_len` per-step manoeuvres.
    step_manoeuvres: Vec<Vec<u8>>,
    /// `N x pred_len x 5` Gaussians `[mu_lat, mu_long, sigma_lat, sigma_long, rho]` (the
    /// network's: for a model with a prior, of the residual; `positions_m` add the prior).
    gaussians: Vec<Vec<StepGaussian>>,
    /// `N x pred_len` positions in metres (omitted for raw runs).
    #[serde(skip_serializing_if = "Option::is_none")]
    positions_m: Option<Vec<Vec<[f32; 2]>>>,
    /// `N x pred_len` displacement sigmas in metres (omitted for raw runs).
    #[serde(skip_serializing_if = "Option::is_none")]
    sigmas_m: Option<Vec<Vec<[f32; 2]>>>,
}

impl PredictionRecord {
    /// The record of `p`; `metres` adds the de-normalised positions and sigmas.
    fn new(p: &Prediction, metres: bool) -> Self {
        Self {
            modes: p.modes.iter().map(|m| m.mode).collect(),
            mode_probabilities: p.modes.iter().map(|m| m.probability).collect(),
            manoeuvre_types: p.modes.iter().map(|m| m.manoeuvre.types.clone()).collect(),
            change_times: p
                .modes
                .iter()
                .map(|m| m.manoeuvre.change_times.clone())
                .collect(),
            step_manoeuvres: p.modes.iter().map(|m| m.step_manoeuvres.clone()).collect(),
            gaussians: p.modes.iter().map(|m| m.gaussians.clone()).collect(),
            positions_m: metres.then(|| p.modes.iter().map(|m| m.positions_m.clone()).collect()),
            sigmas_m: metres.then(|| p.modes.iter().map(|m| m.sigmas_m.clone()).collect()),
        }
    }
}

#[derive(Serialize)]
struct OutputFile {
    schema_version: u32,
    /// Seconds per predicted step.
    step_s: f64,
    predictions: Vec<PredictionRecord>,
}

pub fn run(args: &PredictArgs) -> Result<(), String> {
    let checkpoint = load_checkpoint(&args.checkpoint).map_err(|e| e.to_string())?;
    match (&args.input, &args.windows) {
        (Some(input), None) => {
            let format = resolve_format(args.format, std::slice::from_ref(input))?;
            predict_recording(args, &checkpoint, format, input)
        }
        (None, Some(windows)) => predict_windows_file(args, &checkpoint, windows),
        _ => Err("give either a recording INPUT [--format F] or --windows FILE".into()),
    }
}

/// Options the recording mode reads.
impl PredictArgs {
    pub fn recording(&self) -> Option<&str> {
        self.recording.as_deref()
    }
    pub fn frame(&self) -> Option<i64> {
        self.frame
    }
    pub fn vehicle(&self) -> Option<u32> {
        self.vehicle
    }
    pub fn out(&self) -> &Path {
        &self.out
    }
    pub fn threads(&self) -> usize {
        self.threads
    }
    pub fn checkpoint_path(&self) -> &Path {
        &self.checkpoint
    }
}

fn predict_windows_file(
    args: &PredictArgs,
    checkpoint: &mmntp_nn::Checkpoint,
    windows: &Path,
) -> Result<(), String> {
    let config = &checkpoint.config;
    let text =
        std::fs::read_to_string(windows).map_err(|e| format!("{}: {e}", windows.display()))?;
    let input: WindowsFile = serde_json::from_str(&text)
        .map_err(|e| format!("{}: not a windows file: {e}", windows.display()))?;
    if input.windows.len() != input.last_displacements.len() {
        return Err(format!(
            "{}: {} windows but {} last displacements",
            windows.display(),
            input.windows.len(),
            input.last_displacements.len()
        ));
    }
    let mut flat = Vec::with_capacity(input.windows.len() * config.obs_len * config.features);
    for (i, window) in input.windows.iter().enumerate() {
        if window.len() != config.obs_len {
            return Err(format!(
                "{}: window {i} has {} steps, the model observes {}",
                windows.display(),
                window.len(),
                config.obs_len
            ));
        }
        for (s, step) in window.iter().enumerate() {
            if step.len() != config.features {
                return Err(format!(
                    "{}: window {i} step {s} has {} features, the model takes {}",
                    windows.display(),
                    step.len(),
                    config.features
                ));
            }
            flat.extend_from_slice(step);
        }
    }
    let histories: Option<Vec<f32>> = match &input.histories {
        None => None,
        Some(h) => {
            if h.len() != input.windows.len() {
                return Err(format!(
                    "{}: {} windows but {} histories",
                    windows.display(),
                    input.windows.len(),
                    h.len()
                ));
            }
            if let Some(i) = h.iter().position(|h| h.len() != config.obs_len) {
                return Err(format!(
                    "{}: history {i} has {} steps, the model observes {}",
                    windows.display(),
                    h[i].len(),
                    config.obs_len
                ));
            }
            Some(h.iter().flatten().flatten().copied().collect())
        }
    };
    let failed = |e: mmntp_nn::NnError| {
        format!(
            "{} on {}: {e}",
            args.checkpoint_path().display(),
            windows.display()
        )
    };
    let predictions = if args.raw {
        if config.prior != mmntp_nn::Prior::None {
            return Err(format!(
                "{}: --raw takes normalised inputs, but the model's linear prior reads the \
                 physical ones; give them without --raw",
                args.checkpoint_path().display()
            ));
        }
        let last = input.last_displacements.clone();
        Predictor::new(checkpoint, args.threads)
            .predict(&flat, &last)
            .map_err(failed)?
    } else {
        let forecaster = glue::Forecaster::new(checkpoint, args.threads)
            .map_err(|e| format!("{}: {e}", args.checkpoint_path().display()))?;
        let per = config.obs_len * config.features;
        let observations: Vec<glue::Observation<'_>> = (0..input.windows.len())
            .map(|i| glue::Observation {
                features: &flat[i * per..][..per],
                last_displacement: input.last_displacements[i],
                history: histories
                    .as_ref()
                    .map(|h| &h[i * config.obs_len * 2..][..config.obs_len * 2]),
                recorded_velocity: None,
            })
            .collect();
        forecaster.predict(&observations).map_err(failed)?
    };
    let out = OutputFile {
        schema_version: SCHEMA_VERSION,
        step_s: glue::STEP_S,
        predictions: predictions
            .iter()
            .map(|p| PredictionRecord::new(p, !args.raw))
            .collect(),
    };
    write_json(&args.out, &out)
}

pub fn write_json(path: &Path, value: &impl Serialize) -> Result<(), String> {
    let bytes = serde_json::to_vec(value).map_err(|e| e.to_string())?;
    crate::output::write_atomic(path, &bytes)
}

// Recording mode.

/// The `schema_version` of both JSON forms `predict` writes (`docs/predict.schema.json`).
pub const SCHEMA_VERSION: u32 = 2;

fn names(codes: &[u8]) -> Vec<&'static str> {
    codes
        .iter()
        .map(|&c| mmntp_vocab::Manoeuvre::short_name_of(c))
        .collect()
}

#[derive(Serialize)]
struct ModeOut {
    probability: f64,
    /// Index in the model's output.
    output_index: usize,
    /// The manoeuvre vector's `C + 1` types (0 LK, 1 RLC, 2 LLC) and their names.
    manoeuvre_types: Vec<u8>,
    manoeuvre_type_names: Vec<&'static str>,
    /// Per change period: the normalised change time, -1 where the period's two types are
    /// the same (no change predicted).
    change_times: Vec<f32>,
    /// Per change period: seconds after the last observation at which the step of the new
    /// type starts (the per-step manoeuvres' switch), -1 where no change.
    change_times_s: Vec<f64>,
    step_manoeuvres: Vec<u8>,
    step_manoeuvre_names: Vec<&'static str>,
    /// `[lat, long]` per step, metres, relative to the last observed centre, road frame.
    positions_road_m: Vec<[f64; 2]>,
    /// The position covariance per step in the road frame, `[[lat lat, lat long], [long lat,
    /// long long]]` (m^2), the same axis order as `positions_road_m`.
    covariances_road: Vec<[[f64; 2]; 2]>,
    /// `[x, y]` per step in the input file's coordinates (see [`Coordinates`]).
    positions: Vec<[f64; 2]>,
    /// `[[var_x, cov_xy], [cov_xy, var_y]]` per step in the file's coordinates (unit squared),
    /// the same axis order as `positions`.
    covariances: Vec<[[f64; 2]; 2]>,
    /// CommonRoad: the heading of each predicted step (from the previous position; a step
    /// of under 1 cm keeps the previous heading), radians in `(-pi, pi]`, scenario frame.
    #[serde(skip_serializing_if = "Option::is_none")]
    orientations_rad: Option<Vec<f64>>,
}

/// A change period's change time: `-1` where the period keeps its type, else the normalised
/// time and the seconds after the last observation at which the first step of the new type
/// starts (step `t` is at `(t + 1) * step_s`), by the per-step rule of
/// [`mmntp_nn::ManoeuvreVector::steps_before_change`].
pub(crate) fn change_time(
    config: &mmntp_nn::ModelConfig,
    v: &mmntp_nn::ManoeuvreVector,
    i: usize,
) -> (f32, f64) {
    if v.types[i] == v.types[i + 1] {
        return (mmntp_vocab::NO_CHANGE, -1.0);
    }
    let (start, len) = config.change_period(i);
    let k = mmntp_nn::ManoeuvreVector::steps_before_change(v.change_times[i], len);
    (v.change_times[i], (start + k + 1) as f64 * glue::STEP_S)
}

#[derive(Serialize)]
struct VehicleOut {
    vehicle: u32,
    direction: u8,
    /// Position at the frame, file coordinates.
    origin: [f64; 2],
    /// Observed positions (3 s at 5 Hz) ending at the frame, file coordinates.
    history: Vec<[f64; 2]>,
    /// CommonRoad: the orientation of each history step as the XML's state writes it.
    #[serde(skip_serializing_if = "Option::is_none")]
    history_orientation_rad: Option<Vec<f64>>,
    modes: Vec<ModeOut>,
}

/// What the written positions are.
#[derive(Serialize)]
struct Coordinates {
    description: &'static str,
    unit: &'static str,
}

#[derive(Serialize)]
struct RecordingOut {
    schema_version: u32,
    recording: String,
    checkpoint: String,
    frame: i64,
    /// The recording's frame rate (Hz) and the frame's time in it, `frame / frame_rate_hz`.
    frame_rate_hz: f64,
    time_s: f64,
    step_s: f64,
    /// Per predicted step: seconds after `time_s`, and the recording time.
    step_offsets_s: Vec<f64>,
    step_times_s: Vec<f64>,
    frame_choice: &'static str,
    coordinates: Coordinates,
    vehicles: Vec<VehicleOut>,
}

/// The frame on the `dec` grid in `[a, b]` (from `a` rounded down to the grid) inside the
/// most `ranges`, nearest `mid` among those (the earlier on ties), as `(count, distance,
/// frame)`. The count changes only where a range starts or ends, so each stretch between
/// two such frames is looked at once: the time depends on the number of tracks, not on the
/// span of the recording's frame numbers (which a hostile file can make 10^12 wide).
fn busiest_frame(
    ranges: &[(u32, i64, i64)],
    a: i64,
    b: i64,
    mid: i64,
    dec: i64,
) -> (usize, i64, i64) {
    let down = |f: i64| f.div_euclid(dec) * dec;
    let up = |f: i64| down(f) + if f.rem_euclid(dec) == 0 { 0 } else { dec };
    let first = down(a);
    let mut starts: Vec<i64> = std::iter::once(first)
        .chain(
            ranges
                .iter()
                .flat_map(|&(_, s, e)| [up(s), down(e).saturating_add(dec)]),
        )
        .filter(|&f| f >= first && f <= b)
        .collect();
    starts.sort_unstable();
    starts.dedup();
    let mut best = (0usize, i64::MAX, mid);
    for (k, &p) in starts.iter().enumerate() {
        let last = starts
            .get(k + 1)
            .map_or(down(b), |&next| next - dec)
            .min(down(b));
        if last < p {
            continue;
        }
        let n = ranges
            .iter()
            .filter(|(_, s, e)| (*s..=*e).contains(&p))
            .count();
        let near = down(mid).clamp(p, last);
        let f = [near, (near + dec).min(last)]
            .into_iter()
            .min_by_key(|&f| ((f - mid).abs(), f))
            .unwrap_or(near);
        let key = (n, -(f - mid).abs());
        if key > (best.0, -best.1) {
            best = (n, (f - mid).abs(), f);
        }
    }
    best
}

pub fn predict_recording(
    args: &PredictArgs,
    checkpoint: &Checkpoint,
    format: InputFormat,
    input: &Path,
) -> Result<(), String> {
    let config = &checkpoint.config;
    if config.features != FEATURES {
        return Err(format!(
            "{}: the model takes {} features, the pipeline makes {FEATURES}",
            args.checkpoint_path().display(),
            config.features
        ));
    }
    let read = read_one(format, input, args.recording(), args.repair)?;
    eprint!(
        "{}",
        crate::input::repair_report(std::slice::from_ref(&read))
    );
    let (recording, file_frame) = (&read.recording, read.frame);
    let window = WindowConfig {
        observed: config.obs_len,
        ..WindowConfig::default()
    };
    let index = RecordingIndex::new(recording, window.step_rate).map_err(|e| e.to_string())?;
    let dec = index.decimation;
    let ranges: Vec<(u32, i64, i64)> = recording
        .tracks
        .iter()
        .filter(|t| args.vehicle().is_none_or(|v| v == t.id))
        .filter_map(|t| eligible_frames(t, dec, config.obs_len).map(|(a, b)| (t.id, a, b)))
        .collect();
    if let Some(v) = args.vehicle() {
        if recording.tracks.iter().all(|t| t.id != v) {
            return Err(format!("{}: no vehicle {v}", input.display()));
        }
    }
    let (frame, choice) = match args.frame() {
        Some(f) => (f, "given"),
        None => {
            let lo = recording
                .tracks
                .iter()
                .filter_map(|t| t.frame.first())
                .min();
            let hi = recording.tracks.iter().filter_map(|t| t.frame.last()).max();
            let (Some(&lo), Some(&hi)) = (lo, hi) else {
                return Err(format!("{}: the recording has no tracks", input.display()));
            };
            let mid = (lo + hi) / 2;
            let (a, b) = (lo + (hi - lo) / 4, lo + 3 * (hi - lo) / 4);
            let best = busiest_frame(&ranges, a, b, mid, dec);
            if best.0 > 0 {
                (
                    best.2,
                    "most vehicles with 3 s of history between 25 % and 75 % of the recording",
                )
            } else {
                // The middle half is empty (one track's frames far from the others'): the
                // busiest frame of the whole recording.
                (
                    busiest_frame(&ranges, lo, hi, mid, dec).2,
                    "most vehicles with 3 s of history in the recording (none between 25 % \
                     and 75 % of its frame span)",
                )
            }
        }
    };
    if frame.rem_euclid(dec) != 0 {
        return Err(format!(
            "--frame {frame}: the model runs at 5 Hz, so the frame must be a multiple of {dec}"
        ));
    }
    let targets: Vec<u32> = ranges
        .iter()
        .filter(|(_, s, e)| (*s..=*e).contains(&frame))
        .map(|(id, _, _)| *id)
        .collect();
    if targets.is_empty() {
        return Err(format!(
            "{}: no vehicle has {} s of history at frame {frame}",
            input.display(),
            config.obs_len as f64 * glue::STEP_S
        ));
    }
    let windows = windows_at(&index, &window, frame, args.vehicle());
    if let Some(id) = targets
        .iter()
        .find(|&&id| windows.iter().all(|w| w.track.id != id))
    {
        return Err(format!("vehicle {id} has no step at frame {frame}"));
    }
    let meta: Vec<_> = windows
        .iter()
        .map(|w| {
            let s = *w.rows.last().expect("a window observes at least one step");
            (w.track, w.track.centre(s), w.rows.clone())
        })
        .collect();
    let forecaster = glue::Forecaster::new(checkpoint, args.threads())
        .map_err(|e| format!("{}: {e}", args.checkpoint_path().display()))?;
    // The model's time for the frame (every vehicle in one call, with the normalisation and
    // the prior), reported on stderr.
    let started = std::time::Instant::now();
    // Sample k is target k: a failure names the checkpoint, the recording and the vehicle.
    let predictions = forecaster.predict_at_frame(&windows).map_err(|e| {
        let at = format!(
            "{} on {} at frame {frame}",
            args.checkpoint_path().display(),
            read.path.display()
        );
        match e {
            mmntp_nn::NnError::InvalidSample { index, reason } => match targets.get(index) {
                Some(vehicle) => format!("{at}, vehicle {vehicle}: {reason}"),
                None => format!("{at}, sample {index}: {reason}"),
            },
            other => format!("{at}: {other}"),
        }
    })?;
    let model_ms = started.elapsed().as_secs_f64() * 1e3;
    let mut vehicles = Vec::with_capacity(targets.len());
    for (p, (track, (ox, oy), rows)) in predictions.iter().zip(meta) {
        let sign = mmntp_data::features::direction_sign(track.direction);
        let to_file = |x: f64, y: f64| file_frame.point(x, y, track.length);
        let scored = glue::metrics_prediction(p, &checkpoint.normalisation)?;
        let modes = p
            .modes
            .iter()
            .zip(&scored.modes)
            .map(|(m, g)| {
                let covs = g.position_covariances.clone().unwrap_or_default();
                // x = ox - s long, y = oy + s lat (the data crate's to_image).
                let image: Vec<(f64, f64)> = g
                    .positions
                    .iter()
                    .map(|q| {
                        let (dx, dy) =
                            mmntp_data::features::to_image(track.direction, q.lat, q.long);
                        (ox + dx, oy + dy)
                    })
                    .collect();
                let orientations = file_frame.orientation(1.0, 0.0).map(|travel| {
                    let (mut previous, mut angle) = ((ox, oy), travel);
                    image
                        .iter()
                        .map(|&(x, y)| {
                            let (dx, dy) = (x - previous.0, y - previous.1);
                            previous = (x, y);
                            if dx.hypot(dy) >= 0.01 {
                                angle = file_frame.orientation(dx, dy).unwrap_or(angle);
                            }
                            angle
                        })
                        .collect()
                });
                let (change_times, change_times_s) = (0..m.manoeuvre.change_times.len())
                    .map(|i| change_time(config, &m.manoeuvre, i))
                    .unzip();
                ModeOut {
                    probability: g.probability,
                    output_index: m.mode,
                    manoeuvre_types: m.manoeuvre.types.clone(),
                    manoeuvre_type_names: names(&m.manoeuvre.types),
                    change_times,
                    change_times_s,
                    step_manoeuvres: m.step_manoeuvres.clone(),
                    step_manoeuvre_names: names(&m.step_manoeuvres),
                    positions_road_m: g.positions.iter().map(|q| [q.lat, q.long]).collect(),
                    covariances_road: covs.iter().map(|c| c.matrix()).collect(),
                    positions: image.iter().map(|&(x, y)| to_file(x, y)).collect(),
                    // Image frame first: Jacobian diag(-s, s) on (long, lat) gives
                    // var_x = s_long^2, var_y = s_lat^2, cov_xy = -s^2 rho s_lat s_long;
                    // then the file frame's Jacobian.
                    covariances: covs
                        .iter()
                        .map(|c| {
                            let cxy = -sign * sign * c.rho * c.sigma_lat * c.sigma_long;
                            file_frame.covariance([
                                [c.sigma_long * c.sigma_long, cxy],
                                [cxy, c.sigma_lat * c.sigma_lat],
                            ])
                        })
                        .collect(),
                    orientations_rad: orientations,
                }
            })
            .collect();
        let history_orientation_rad = read.orientations.as_ref().and_then(|all| {
            let k = recording.tracks.iter().position(|t| t.id == track.id)?;
            Some(rows.iter().map(|&r| all[k][r]).collect())
        });
        vehicles.push(VehicleOut {
            vehicle: track.id,
            direction: track.direction.code(),
            origin: to_file(ox, oy),
            history: rows
                .iter()
                .map(|&r| {
                    let (x, y) = track.centre(r);
                    to_file(x, y)
                })
                .collect(),
            history_orientation_rad,
            modes,
        });
    }
    let time_s = frame as f64 / recording.frame_rate;
    let step_offsets_s: Vec<f64> = (1..=config.pred_len)
        .map(|t| t as f64 * glue::STEP_S)
        .collect();
    let out = RecordingOut {
        schema_version: SCHEMA_VERSION,
        recording: recording.name.clone(),
        checkpoint: args_checkpoint_name(args),
        frame,
        frame_rate_hz: recording.frame_rate,
        time_s,
        step_s: glue::STEP_S,
        step_times_s: step_offsets_s.iter().map(|d| time_s + d).collect(),
        step_offsets_s,
        frame_choice: choice,
        coordinates: Coordinates {
            description: file_frame.description(),
            unit: file_frame.unit(),
        },
        vehicles,
    };
    crate::log::note!(
        "predicted {} vehicles at frame {frame} of {} ({choice}) in {:.1} ms (the model, {} thread(s))",
        out.vehicles.len(),
        recording.name,
        model_ms,
        args.threads()
    );
    write_json(args.out(), &out)
}

fn args_checkpoint_name(args: &PredictArgs) -> String {
    args.checkpoint_path().display().to_string()
}

impl PredictArgs {
    /// What the command reads besides the recording: the checkpoint, the windows file.
    pub fn inputs(&self) -> Vec<PathBuf> {
        std::iter::once(self.checkpoint.as_path())
            .chain(self.windows.as_deref())
            .map(Path::to_path_buf)
            .collect()
    }
}
