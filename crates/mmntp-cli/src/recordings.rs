//! Reading a recording in any supported format, and `mmntp predict` on a recording at one
//! frame. Features come from the data crate's pipeline (`RecordingIndex`, `track_samples`),
//! so they are exactly those the model was trained on.

use std::path::Path;

use clap::ValueEnum;
use mmntp_data::windows::track_samples;
use mmntp_data::{
    find_highd_recordings, read_commonroad, read_exid, read_highd, read_ngsim, ExidOptions,
    NgsimOptions, Recording, RecordingIndex, WindowConfig, FEATURES,
};
use mmntp_nn::{Checkpoint, Predictor};
use serde::Serialize;

use mmntp_cli::glue;

use crate::predict::{normalise, write_json, PredictArgs};

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum Format {
    Highd,
    Ngsim,
    Commonroad,
    Exid,
}

/// A directory plus recording id from INPUT (`DIR` or `DIR/XX_tracks.csv`).
fn dir_and_id(input: &Path, id: Option<&str>) -> Result<(std::path::PathBuf, String), String> {
    if input.is_file() {
        let name = input
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or_default();
        let id = name.strip_suffix("_tracks.csv").ok_or_else(|| {
            format!(
                "{}: expected a directory or an `XX_tracks.csv` file",
                input.display()
            )
        })?;
        let dir = input.parent().unwrap_or(Path::new(".")).to_path_buf();
        return Ok((dir, id.to_string()));
    }
    if let Some(id) = id {
        return Ok((input.to_path_buf(), id.to_string()));
    }
    let ids = find_highd_recordings(input).map_err(|e| e.to_string())?;
    let first = ids
        .into_iter()
        .next()
        .ok_or_else(|| format!("{}: no `XX_tracks.csv` recording found", input.display()))?;
    Ok((input.to_path_buf(), first))
}

/// Reads one recording of `format` from `input`.
pub fn read_recording(format: Format, input: &Path, id: Option<&str>) -> Result<Recording, String> {
    if !input.exists() {
        return Err(format!("{}: no such file or directory", input.display()));
    }
    match format {
        Format::Highd => {
            let (dir, id) = dir_and_id(input, id)?;
            read_highd(&dir, &id).map_err(|e| e.to_string())
        }
        Format::Exid => {
            let (dir, id) = dir_and_id(input, id)?;
            read_exid(&dir, &id, &ExidOptions::default())
                .map(|r| r.recording)
                .map_err(|e| e.to_string())
        }
        Format::Ngsim => {
            let reading = read_ngsim(input, &NgsimOptions::default()).map_err(|e| e.to_string())?;
            let n = reading.periods.len();
            let k = match id {
                Some(p) => p
                    .parse::<usize>()
                    .ok()
                    .filter(|&k| (1..=n).contains(&k))
                    .ok_or_else(|| format!("--recording {p}: the file has periods 1 to {n}"))?,
                None => 1,
            };
            reading
                .periods
                .into_iter()
                .nth(k - 1)
                .map(|p| p.recording)
                .ok_or_else(|| format!("{}: no recording period", input.display()))
        }
        Format::Commonroad => read_commonroad(input)
            .map(|r| r.recording)
            .map_err(|e| e.to_string()),
    }
}

#[derive(Serialize)]
struct ModeOut {
    probability: f64,
    /// Index in the model's output.
    output_index: usize,
    manoeuvre_types: Vec<u8>,
    change_times: Vec<f32>,
    step_manoeuvres: Vec<u8>,
    /// `[lat, long]` per step, metres, relative to the last observed centre, road frame.
    positions_road_m: Vec<[f64; 2]>,
    /// `[sigma_lat, sigma_long, rho]` of the position per step, road frame.
    covariances_road: Vec<[f64; 3]>,
    /// Box centre `[x, y]` per step in the recording's image coordinates (metres).
    positions_image_m: Vec<[f64; 2]>,
    /// `[[var_x, cov_xy], [cov_xy, var_y]]` per step, image coordinates, m^2.
    covariances_image_m2: Vec<[[f64; 2]; 2]>,
}

#[derive(Serialize)]
struct VehicleOut {
    vehicle: u32,
    direction: u8,
    /// Box centre at the frame, image coordinates.
    origin_image_m: [f64; 2],
    /// Observed box centres (3 s at 5 Hz) ending at the frame, image coordinates.
    history_image_m: Vec<[f64; 2]>,
    modes: Vec<ModeOut>,
}

#[derive(Serialize)]
struct RecordingOut {
    recording: String,
    checkpoint: String,
    frame: i64,
    step_s: f64,
    frame_choice: &'static str,
    vehicles: Vec<VehicleOut>,
}

/// First and last frame at which `track` can be a target: a step frame with `obs - 1` steps
/// before it.
fn eligible_frames(track: &mmntp_data::Track, dec: i64, obs: usize) -> Option<(i64, i64)> {
    let first = track.frame.first()?;
    let last = track.frame.last()?;
    let first_step = first.div_euclid(dec) * dec + if first.rem_euclid(dec) == 0 { 0 } else { dec };
    let last_step = last.div_euclid(dec) * dec;
    let start = first_step + (obs as i64 - 1) * dec;
    (start <= last_step).then_some((start, last_step))
}

pub fn predict_recording(
    args: &PredictArgs,
    checkpoint: &Checkpoint,
    format: Format,
    input: &Path,
) -> Result<(), String> {
    let config = &checkpoint.config;
    if config.features != FEATURES {
        return Err(format!(
            "{}: the model takes {} features, the pipeline makes {FEATURES}",
            args.out().display(),
            config.features
        ));
    }
    let recording = read_recording(format, input, args.recording())?;
    let window = WindowConfig {
        observed: config.obs_len,
        ..WindowConfig::default()
    };
    let index = RecordingIndex::new(&recording, window.step_rate).map_err(|e| e.to_string())?;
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
            let mut best = (0usize, i64::MAX, mid);
            let mut f = a.div_euclid(dec) * dec;
            while f <= b {
                let n = ranges
                    .iter()
                    .filter(|(_, s, e)| (*s..=*e).contains(&f))
                    .count();
                let key = (n, -(f - mid).abs());
                if key > (best.0, -best.1) {
                    best = (n, (f - mid).abs(), f);
                }
                f += dec;
            }
            (
                best.2,
                "most vehicles with 3 s of history between 25 % and 75 % of the recording",
            )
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
    let mut flat = Vec::with_capacity(targets.len() * config.obs_len * FEATURES);
    let mut last = Vec::with_capacity(targets.len());
    let mut meta = Vec::with_capacity(targets.len());
    for &id in &targets {
        let track = index
            .track(id)
            .ok_or_else(|| format!("{}: no vehicle {id}", input.display()))?;
        let samples = track_samples(&index, track, &window);
        let steps = &samples.steps;
        let s = steps
            .frame
            .iter()
            .position(|&f| f == frame)
            .ok_or_else(|| format!("vehicle {id} has no step at frame {frame}"))?;
        let a = s + 1 - config.obs_len;
        for features in &samples.features[a..=s] {
            flat.extend_from_slice(features);
        }
        // The same displacement rule as the data crate's windows: into step s from s - 1,
        // or the recorded velocity times one step at a track's first step.
        last.push(if s == 0 {
            [
                (steps.lat_velocity[0] * glue::STEP_S) as f32,
                (steps.long_velocity[0] * glue::STEP_S) as f32,
            ]
        } else {
            [
                (steps.lat[s] - steps.lat[s - 1]) as f32,
                (steps.long[s] - steps.long[s - 1]) as f32,
            ]
        });
        let history: Vec<[f64; 2]> = (a..=s)
            .map(|k| {
                let (x, y) = track.centre(steps.row[k]);
                [x, y]
            })
            .collect();
        meta.push((track, track.centre(steps.row[s]), history));
    }
    normalise(&checkpoint.normalisation, FEATURES, &mut flat, &mut last);
    let predictor = Predictor::new(checkpoint, args.threads());
    let predictions = predictor
        .predict(&flat, &last)
        .map_err(|e| format!("{}: {e}", args.out().display()))?;
    let mut vehicles = Vec::with_capacity(targets.len());
    for (p, (track, (ox, oy), history)) in predictions.iter().zip(meta) {
        let sign = mmntp_data::features::direction_sign(track.direction);
        let scored = glue::metrics_prediction(p, &checkpoint.normalisation)?;
        let modes = p
            .modes
            .iter()
            .zip(&scored.modes)
            .map(|(m, g)| {
                let covs = g.position_covariances.clone().unwrap_or_default();
                ModeOut {
                    probability: g.probability,
                    output_index: m.mode,
                    manoeuvre_types: m.manoeuvre.types.clone(),
                    change_times: m.manoeuvre.change_times.clone(),
                    step_manoeuvres: m.step_manoeuvres.clone(),
                    positions_road_m: g.positions.iter().map(|q| [q.lat, q.long]).collect(),
                    covariances_road: covs
                        .iter()
                        .map(|c| [c.sigma_lat, c.sigma_long, c.rho])
                        .collect(),
                    // x = ox - s long, y = oy + s lat (the data crate's to_image).
                    positions_image_m: g
                        .positions
                        .iter()
                        .map(|q| {
                            let (dx, dy) =
                                mmntp_data::features::to_image(track.direction, q.lat, q.long);
                            [ox + dx, oy + dy]
                        })
                        .collect(),
                    // Jacobian diag(-s, s) on (long, lat): var_x = s_long^2, var_y = s_lat^2,
                    // cov_xy = -s^2 rho s_lat s_long = -rho s_lat s_long.
                    covariances_image_m2: covs
                        .iter()
                        .map(|c| {
                            let cxy = -sign * sign * c.rho * c.sigma_lat * c.sigma_long;
                            [
                                [c.sigma_long * c.sigma_long, cxy],
                                [cxy, c.sigma_lat * c.sigma_lat],
                            ]
                        })
                        .collect(),
                }
            })
            .collect();
        vehicles.push(VehicleOut {
            vehicle: track.id,
            direction: track.direction.code(),
            origin_image_m: [ox, oy],
            history_image_m: history,
            modes,
        });
    }
    let out = RecordingOut {
        recording: recording.name.clone(),
        checkpoint: args_checkpoint_name(args),
        frame,
        step_s: glue::STEP_S,
        frame_choice: choice,
        vehicles,
    };
    eprintln!(
        "predicted {} vehicles at frame {frame} of {} ({choice})",
        out.vehicles.len(),
        recording.name
    );
    write_json(args.out(), &out)
}

fn args_checkpoint_name(args: &PredictArgs) -> String {
    args.checkpoint_path().display().to_string()
}
