//! Conversions between the three library crates, which do not know each other: a prepared
//! dataset's windows become the trainer's samples and the metrics' ground truths, and the
//! predictor's output becomes the metrics' predictions.
//!
//! Frames: the data crate, the model and the metrics all use `[lat, long]` in metres in the
//! target vehicle's common frame (`long` along travel, `lat` to the driver's left), relative to
//! the last observed position. The data crate stores per-step displacements; the model
//! predicts per-step displacement Gaussians whose cumulative sum is a position; the metrics
//! take positions. So the only conversions are (de)normalisation and cumulative sums.

use mmntp_data::{Statistics, WindowSet, FEATURES};
use mmntp_metrics::{
    constant_velocity_from_displacement, Covariance, GroundTruth, LateralBounds, LinearBaseline,
    LinearLayout, LinearSample, LinearWindow, Manoeuvre, Mode, Position, Prediction, RoadBounds,
    StepGaussian, TimeGrid, VehicleBox, VehicleSize, Velocity,
};
use mmntp_nn::{Anchor, Distances, ModelConfig, Normalisation, TrainingSample};

/// Seconds per step after decimation to 5 Hz (SPEC 1.2).
pub const STEP_S: f64 = 0.2;

/// The checkpoint's normalisation from the training split's statistics.
pub fn normalisation(stats: &Statistics) -> Normalisation {
    Normalisation {
        input_min: stats.input_min.to_vec(),
        input_max: stats.input_max.to_vec(),
        target_min: stats.target_min,
        target_max: stats.target_max,
    }
}

/// Checks that a model can consume the dataset's windows.
pub fn check_layout(config: &ModelConfig, windows: &WindowSet) -> Result<(), String> {
    if config.features != FEATURES
        || config.obs_len != windows.observed
        || config.pred_len != windows.predicted
        || config.change_periods != windows.change_periods
    {
        return Err(format!(
            "the model takes {} x {} inputs and predicts {} steps with {} change periods, \
             the dataset has {} x {} and {} steps with {} change periods",
            config.obs_len,
            config.features,
            config.pred_len,
            config.change_periods,
            windows.observed,
            FEATURES,
            windows.predicted,
            windows.change_periods
        ));
    }
    Ok(())
}

/// A checkpoint's normalisation as the data crate's statistics, so that model inputs go
/// through the data crate's one normalisation ([`Statistics::normalised`]: min-max, a channel
/// constant in training maps to 0). Fails when the checkpoint does not take the pipeline's 18
/// features.
pub fn checkpoint_statistics(norm: &Normalisation) -> Result<Statistics, String> {
    let features = |v: &[f32]| -> Result<[f32; FEATURES], String> {
        v.try_into().map_err(|_| {
            format!(
                "the checkpoint's normalisation has {} input features, the pipeline makes {FEATURES}",
                v.len()
            )
        })
    };
    Ok(Statistics {
        input_min: features(&norm.input_min)?,
        input_max: features(&norm.input_max)?,
        target_min: norm.target_min,
        target_max: norm.target_max,
    })
}

/// The proximity scale of [`Distances::Proximity`], m: a gap of this size is 0.5.
pub const PROXIMITY_M: f32 = 10.0;

/// The proximity `10 / (10 + d)` of a distance `d` in metres (negative distances count as 0).
pub fn proximity(d: f32) -> f32 {
    PROXIMITY_M / (PROXIMITY_M + d.max(0.0))
}

/// The features that are longitudinal distances (`long_dist_*`).
fn long_distance_features() -> impl Iterator<Item = usize> {
    mmntp_data::FEATURE_NAMES
        .iter()
        .enumerate()
        .filter(|(_, name)| name.starts_with("long_dist"))
        .map(|(f, _)| f)
}

/// The model inputs of one observation for a model configured as `model`: `raw` features
/// (`18` per step, physical units) normalised with `stats` (the checkpoint's, see
/// [`checkpoint_statistics`]), the longitudinal distances as proximities first where the model
/// takes them so ([`Distances`]), and the decoder input `last` (`[d_lat, d_long]` in metres,
/// see [`anchor_displacement`]). Every path that feeds a model (train, evaluate, predict,
/// plot) normalises here.
pub fn normalise_observation(
    stats: &Statistics,
    model: &ModelConfig,
    raw: &[f32],
    last: [f32; 2],
) -> (Vec<f32>, [f32; 2]) {
    let v = stats.normalise_targets(&last);
    let mut inputs = stats.normalised(raw);
    if model.distances == Distances::Proximity {
        for f in long_distance_features() {
            // Proximity falls as the distance grows: the largest distance is the smallest.
            let (lo, hi) = (proximity(stats.input_max[f]), proximity(stats.input_min[f]));
            for (x, &d) in inputs.iter_mut().zip(raw).skip(f).step_by(FEATURES) {
                *x = if hi > lo {
                    (proximity(d) - lo) / (hi - lo)
                } else {
                    0.0
                };
            }
        }
    }
    (inputs, [v[0], v[1]])
}

/// The last observed displacement of window `w` in metres: the decoder's first input and the
/// constant-velocity baseline's velocity.
pub fn last_displacement(windows: &WindowSet, w: usize) -> [f32; 2] {
    let h = windows.history(w);
    [h[h.len() - 2], h[h.len() - 1]]
}

/// The decoder's first input of window `w` in metres, by the model's [`Anchor`]: the last
/// observed displacement, or the recorded velocity times one step where the format has one.
pub fn anchor_displacement(anchor: Anchor, windows: &WindowSet, w: usize) -> [f32; 2] {
    anchor_of(
        anchor,
        last_displacement(windows, w),
        windows.recorded_velocity(w),
    )
}

/// The decoder input by `anchor` from an observation's last displacement (m) and recorded
/// velocity (m/s, `None` where the format records none): the one rule for dataset windows
/// ([`anchor_displacement`]) and `predict`'s windows at a frame.
pub fn anchor_of(
    anchor: Anchor,
    last_displacement: [f32; 2],
    recorded_velocity: Option<[f32; 2]>,
) -> [f32; 2] {
    match (anchor, recorded_velocity) {
        (Anchor::Velocity, Some([lat, long])) => {
            [(lat as f64 * STEP_S) as f32, (long as f64 * STEP_S) as f32]
        }
        _ => last_displacement,
    }
}

/// The trainer's sample of window `w` for a model configured as `model`: its raw inputs
/// normalised with `stats` (when training starts, the training split's statistics, which the
/// checkpoint then stores), its decoder input by the model's anchor.
pub fn training_sample(
    windows: &WindowSet,
    stats: &Statistics,
    model: &ModelConfig,
    w: usize,
) -> TrainingSample {
    let (inputs, history_last) = normalise_observation(
        stats,
        model,
        windows.input(w),
        anchor_displacement(model.anchor, windows, w),
    );
    TrainingSample {
        inputs,
        history_last,
        targets: stats.normalise_targets(windows.target(w)),
        labels: windows.future_labels(w).to_vec(),
        man_types: windows.man_types[w * (windows.change_periods + 1)..]
            [..windows.change_periods + 1]
            .to_vec(),
        man_times: windows.man_times[w * windows.change_periods..][..windows.change_periods]
            .to_vec(),
    }
}

/// Every window of a split as trainer samples, at most `limit` of them (evenly spaced, so a
/// limited set still covers every part of the split).
pub fn training_samples(
    windows: &WindowSet,
    stats: &Statistics,
    model: &ModelConfig,
    limit: Option<usize>,
) -> Vec<TrainingSample> {
    subset(windows.len(), limit)
        .into_iter()
        .map(|w| training_sample(windows, stats, model, w))
        .collect()
}

/// `n` indices, or `limit` evenly spaced ones.
pub fn subset(n: usize, limit: Option<usize>) -> Vec<usize> {
    match limit {
        Some(k) if k < n => (0..k).map(|i| i * n / k).collect(),
        _ => (0..n).collect(),
    }
}

/// The model inputs and decoder inputs of windows `indices`, as
/// [`mmntp_nn::Predictor::predict`] takes them: the windows' raw inputs normalised with the
/// checkpoint's statistics `norm` (never the dataset's: a dataset prepared from other
/// recordings has other statistics), as the checkpoint's `model` takes them.
pub fn model_inputs(
    windows: &WindowSet,
    norm: &Normalisation,
    model: &ModelConfig,
    indices: &[usize],
) -> Result<(Vec<f32>, Vec<[f32; 2]>), String> {
    let stats = checkpoint_statistics(norm)?;
    let mut flat = Vec::with_capacity(indices.len() * windows.observed * FEATURES);
    let mut last = Vec::with_capacity(indices.len());
    for &w in indices {
        let (inputs, l) = normalise_observation(
            &stats,
            model,
            windows.input(w),
            anchor_displacement(model.anchor, windows, w),
        );
        flat.extend_from_slice(&inputs);
        last.push(l);
    }
    Ok((flat, last))
}

fn manoeuvre(label: u8) -> Result<Manoeuvre, String> {
    Manoeuvre::from_label(label as i64).map_err(|e| e.to_string())
}

/// What happened after window `w`: positions (cumulative target displacements), per-step
/// labels, the TV's size, the SVs present at each step and the road's outer markings.
pub fn ground_truth(windows: &WindowSet, w: usize) -> Result<GroundTruth, String> {
    let mut positions = Vec::with_capacity(windows.predicted);
    let (mut lat, mut long) = (0.0f64, 0.0f64);
    for d in windows.target(w).chunks_exact(2) {
        lat += d[0] as f64;
        long += d[1] as f64;
        positions.push(Position::new(lat, long));
    }
    let labels = windows
        .future_labels(w)
        .iter()
        .map(|&l| manoeuvre(l))
        .collect::<Result<Vec<_>, _>>()?;
    // An absent or departed SV is stored as NaN: it is simply not in that step's list.
    let surrounding = (0..windows.predicted)
        .map(|t| {
            (0..windows.sv_ids(w).len())
                .filter_map(|slot| windows.sv_box(w, t, slot))
                .filter(|b| b.iter().all(|v| v.is_finite()))
                .map(|b| {
                    VehicleBox::new(
                        Position::new(b[0] as f64, b[1] as f64),
                        VehicleSize::new(b[2] as f64, b[3] as f64),
                    )
                })
                .collect()
        })
        .collect();
    let [right, left] = windows.road_bounds(w);
    Ok(GroundTruth::new(positions)
        .with_manoeuvres(labels)
        .with_surrounding(
            VehicleSize::new(windows.tv_length[w] as f64, windows.tv_width[w] as f64),
            surrounding,
        )
        .with_road(RoadBounds::Constant(LateralBounds::new(
            right as f64,
            left as f64,
        ))))
}

/// The metrics' time axis for a window set.
pub fn time_grid(windows: &WindowSet) -> TimeGrid {
    TimeGrid {
        step_s: STEP_S,
        steps: windows.predicted,
    }
}

/// The constant-velocity baseline of window `w`: the recorded velocity at the last
/// observed step where the recording's format has one, else the last observed displacement
/// over one step.
pub fn constant_velocity(windows: &WindowSet, w: usize) -> Prediction {
    let time = time_grid(windows);
    match windows.recorded_velocity(w) {
        Some([lat, long]) => mmntp_metrics::constant_velocity(
            Velocity {
                lat: lat as f64,
                long: long as f64,
            },
            &time,
        ),
        None => {
            let [lat, long] = last_displacement(windows, w);
            constant_velocity_from_displacement(
                Position::new(lat as f64, long as f64),
                STEP_S,
                &time,
            )
        }
    }
}

/// What CV's velocity comes from on windows `indices`, as a note for the tables.
pub fn constant_velocity_note(windows: &WindowSet, indices: &[usize]) -> String {
    let recorded = indices
        .iter()
        .filter(|&&w| windows.recorded_velocity(w).is_some())
        .count();
    if recorded == indices.len() {
        "CV = constant velocity from the recorded velocity at the last observed step".into()
    } else if recorded == 0 {
        format!(
            "CV = constant velocity from the last observed displacement over {STEP_S} s \
             (the format records no velocity)"
        )
    } else {
        format!(
            "CV = constant velocity from the recorded velocity at the last observed step for \
             {recorded} of {} windows, from the last observed displacement over {STEP_S} s \
             for the others (formats without a recorded velocity)",
            indices.len()
        )
    }
}

/// The linear baseline's layout for a window set (15 x 18 inputs, 25 steps).
pub fn linear_layout(windows: &WindowSet) -> LinearLayout {
    LinearLayout::new(windows.observed, FEATURES, windows.predicted)
}

/// Window `w`'s raw inputs as the linear baseline reads them.
pub fn linear_window(windows: &WindowSet, w: usize) -> LinearWindow<'_> {
    LinearWindow {
        features: windows.input(w),
        history: windows.history(w),
    }
}

/// Window `w` with its targets, for fitting the linear baseline.
pub fn linear_sample(windows: &WindowSet, w: usize) -> LinearSample<'_> {
    LinearSample {
        window: linear_window(windows, w),
        targets: windows.target(w),
    }
}

/// The linear baseline's prediction of window `w`.
pub fn linear_prediction(
    baseline: &LinearBaseline,
    windows: &WindowSet,
    w: usize,
) -> Result<Prediction, String> {
    baseline
        .predict(linear_window(windows, w))
        .map_err(|e| format!("window {w}: {e}"))
}

/// A model prediction in metres for the metrics: the predictor's position Gaussians (mean
/// positions and [`mmntp_nn::ModePrediction::position_covariances_m`], which are the running
/// sums of the step Gaussians in the paper's form and the model's own position spreads in the
/// `position` form), with the per-step manoeuvres. Probabilities are renormalised in f64 so
/// the f32 softmax's rounding cannot trip the metrics' sum check.
pub fn metrics_prediction(
    p: &mmntp_nn::Prediction,
    _norm: &Normalisation,
) -> Result<Prediction, String> {
    let total: f64 = p.modes.iter().map(|m| m.probability as f64).sum();
    let modes = p
        .modes
        .iter()
        .map(|m| {
            let steps: Vec<StepGaussian> = m
                .positions_m
                .iter()
                .zip(&m.position_covariances_m)
                .map(|(mean, c)| StepGaussian {
                    mean: Position::new(mean[0] as f64, mean[1] as f64),
                    covariance: Covariance::new(c[0] as f64, c[1] as f64, c[2] as f64),
                })
                .collect();
            let labels = m
                .step_manoeuvres
                .iter()
                .map(|&l| manoeuvre(l))
                .collect::<Result<Vec<_>, _>>()?;
            Ok(
                Mode::from_position_gaussians(m.probability as f64 / total, &steps)
                    .with_manoeuvres(labels),
            )
        })
        .collect::<Result<Vec<_>, String>>()?;
    Ok(Prediction::new(modes))
}

/// The model's name in tables: `MMnTP-N6`, `MMnTP-MTP-N3`, ...
pub fn model_name(config: &ModelConfig) -> String {
    match config.variant {
        mmntp_nn::Variant::Mmntp => format!("MMnTP-N{}", config.modes),
        mmntp_nn::Variant::Mtp => format!("MMnTP-MTP-N{}", config.modes),
    }
}
