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
use mmntp_nn::{Anchor, Checkpoint, Distances, ModelConfig, Normalisation, Prior, TrainingSample};

/// Seconds per step after decimation to 5 Hz (SPEC 1.2), the shared vocabulary's.
pub use mmntp_vocab::STEP_S;

/// How many windows [`Forecaster::predict`] runs through the network at once.
pub const PREDICT_BATCH: usize = 512;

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
/// checkpoint then stores), its decoder input by the model's anchor, its targets less the
/// `prior`'s offsets where the model has one ([`prior_targets`]).
pub fn training_sample(
    windows: &WindowSet,
    stats: &Statistics,
    model: &ModelConfig,
    prior: Option<&LinearBaseline>,
    w: usize,
) -> Result<TrainingSample, String> {
    let anchor = anchor_displacement(model.anchor, windows, w);
    let (inputs, history_last) = normalise_observation(stats, model, windows.input(w), anchor);
    let targets = match prior {
        Some(prior) => {
            let offsets = prior_positions(prior, linear_window(windows, w), anchor)
                .map_err(|e| format!("window {w}: {e}"))?;
            prior_targets(windows.target(w), &offsets)
        }
        None => windows.target(w).to_vec(),
    };
    Ok(TrainingSample {
        inputs,
        history_last,
        targets: stats.normalise_targets(&targets),
        labels: windows.future_labels(w).to_vec(),
        man_types: windows.man_types[w * (windows.change_periods + 1)..]
            [..windows.change_periods + 1]
            .to_vec(),
        man_times: windows.man_times[w * windows.change_periods..][..windows.change_periods]
            .to_vec(),
    })
}

/// One observation in physical units, as every prediction path hands it to a model: a
/// dataset window ([`observation`]), a vehicle at a frame of a recording, a windows file or
/// Python's arrays.
#[derive(Clone, Copy, Debug)]
pub struct Observation<'a> {
    /// `observed x 18` raw features, oldest step first.
    pub features: &'a [f32],
    /// The displacement `[lat, long]` into the last observed step, m.
    pub last_displacement: [f32; 2],
    /// The `observed` per-step displacements `[d_lat, d_long]` (m), oldest first, where the
    /// caller has them: only a model with a prior needs them.
    pub history: Option<&'a [f32]>,
    /// The recorded velocity `[lat, long]` at the last observed step (m/s), where the format
    /// records one.
    pub recorded_velocity: Option<[f32; 2]>,
}

/// Window `w` as an [`Observation`].
pub fn observation(windows: &WindowSet, w: usize) -> Observation<'_> {
    Observation {
        features: windows.input(w),
        last_displacement: last_displacement(windows, w),
        history: Some(windows.history(w)),
        recorded_velocity: windows.recorded_velocity(w),
    }
}

/// A checkpoint ready to predict from raw observations: its network, its statistics (every
/// input is normalised with them, [`normalise_observation`]) and its prior, added to every
/// output ([`prior_positions`]). Every path that runs a model goes through
/// [`Forecaster::predict`].
#[derive(Debug)]
pub struct Forecaster {
    config: ModelConfig,
    stats: Statistics,
    prior: Option<LinearBaseline>,
    predictor: mmntp_nn::Predictor,
}

impl Forecaster {
    /// Fails when the checkpoint's statistics or stored prior do not fit the pipeline.
    pub fn new(checkpoint: &Checkpoint, threads: usize) -> Result<Self, String> {
        Ok(Self {
            config: checkpoint.config.clone(),
            stats: checkpoint_statistics(&checkpoint.normalisation)?,
            prior: checkpoint_prior(checkpoint)?,
            predictor: mmntp_nn::Predictor::new(checkpoint, threads.max(1)),
        })
    }

    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// The predictions of `observations`, in batches of 512. An observation the model cannot
    /// take is [`mmntp_nn::NnError::InvalidSample`] with its index.
    pub fn predict(
        &self,
        observations: &[Observation<'_>],
    ) -> Result<Vec<mmntp_nn::Prediction>, mmntp_nn::NnError> {
        let c = &self.config;
        let per = c.obs_len * c.features;
        let invalid =
            |index: usize, reason: String| mmntp_nn::NnError::InvalidSample { index, reason };
        let mut out = Vec::with_capacity(observations.len());
        for (k, chunk) in observations.chunks(PREDICT_BATCH).enumerate() {
            let mut flat = Vec::with_capacity(chunk.len() * per);
            let mut last = Vec::with_capacity(chunk.len());
            let mut anchors = Vec::with_capacity(chunk.len());
            for (i, o) in chunk.iter().enumerate() {
                if o.features.len() != per {
                    return Err(invalid(
                        k * PREDICT_BATCH + i,
                        format!(
                            "{} raw features, the model takes {} x {}",
                            o.features.len(),
                            c.obs_len,
                            c.features
                        ),
                    ));
                }
                let anchor = anchor_of(c.anchor, o.last_displacement, o.recorded_velocity);
                let (x, l) = normalise_observation(&self.stats, c, o.features, anchor);
                flat.extend_from_slice(&x);
                last.push(l);
                anchors.push(anchor);
            }
            let mut predictions = self.predictor.predict(&flat, &last).map_err(|e| match e {
                mmntp_nn::NnError::InvalidSample { index, reason } => {
                    invalid(k * PREDICT_BATCH + index, reason)
                }
                other => other,
            })?;
            if let Some(prior) = &self.prior {
                for (i, (p, o)) in predictions.iter_mut().zip(chunk).enumerate() {
                    let index = k * PREDICT_BATCH + i;
                    let history = o.history.ok_or_else(|| {
                        invalid(
                            index,
                            "the model's linear prior needs the observation's history".into(),
                        )
                    })?;
                    let window = LinearWindow {
                        features: o.features,
                        history,
                    };
                    let offsets = prior_positions(prior, window, anchors[i])
                        .map_err(|e| invalid(index, e))?;
                    add_prior(p, &offsets);
                }
            }
            out.extend(predictions);
        }
        Ok(out)
    }

    /// The predictions of the vehicles observed at one frame of a recording
    /// ([`mmntp_data::at_frame::windows_at`]: what `predict` and `plot scene` feed the model),
    /// prediction `i` of `windows[i]`.
    pub fn predict_at_frame(
        &self,
        windows: &[mmntp_data::at_frame::ObservedWindow<'_>],
    ) -> Result<Vec<mmntp_nn::Prediction>, mmntp_nn::NnError> {
        let flat: Vec<f32> = windows
            .iter()
            .flat_map(|w| w.features.iter().flatten().copied())
            .collect();
        let per = flat.len() / windows.len().max(1);
        let observations: Vec<Observation<'_>> = windows
            .iter()
            .enumerate()
            .map(|(i, w)| Observation {
                features: &flat[i * per..][..per],
                last_displacement: w.last_displacement,
                history: Some(&w.history),
                recorded_velocity: w.recorded_velocity,
            })
            .collect();
        self.predict(&observations)
    }

    /// The predictions of dataset windows `indices` ([`observation`]).
    pub fn predict_windows(
        &self,
        windows: &WindowSet,
        indices: &[usize],
    ) -> Result<Vec<mmntp_nn::Prediction>, String> {
        let observations: Vec<Observation<'_>> =
            indices.iter().map(|&w| observation(windows, w)).collect();
        self.predict(&observations).map_err(|e| match e {
            mmntp_nn::NnError::InvalidSample { index, reason } => {
                format!("window {}: {reason}", indices[index])
            }
            other => other.to_string(),
        })
    }
}

/// Every window of a split as trainer samples, at most `limit` of them (evenly spaced, so a
/// limited set still covers every part of the split).
pub fn training_samples(
    windows: &WindowSet,
    stats: &Statistics,
    model: &ModelConfig,
    prior: Option<&LinearBaseline>,
    limit: Option<usize>,
) -> Result<Vec<TrainingSample>, String> {
    subset(windows.len(), limit)
        .into_iter()
        .map(|w| training_sample(windows, stats, model, prior, w))
        .collect()
}

/// The fitted prior of a checkpoint whose config names one ([`mmntp_nn::Prior`]): its linear
/// baseline, read from the checkpoint's metadata.
pub fn checkpoint_prior(checkpoint: &Checkpoint) -> Result<Option<LinearBaseline>, String> {
    parse_prior(&checkpoint.config, checkpoint.prior.as_deref())
}

/// The prior a model configured as `config` stores as `json` ([`checkpoint_prior`]; a
/// resumed trainer's [`mmntp_nn::Trainer::prior`]).
pub fn parse_prior(
    config: &ModelConfig,
    json: Option<&str>,
) -> Result<Option<LinearBaseline>, String> {
    match (config.prior, json) {
        (Prior::None, _) => Ok(None),
        (Prior::Linear, Some(json)) => {
            let key = mmntp_nn::checkpoint::PRIOR_KEY;
            let baseline = LinearBaseline::from_json(json)
                .map_err(|e| format!("the stored prior ({key}): {e}"))?;
            baseline
                .check_layout(config.obs_len, config.features, config.pred_len)
                .map_err(|e| format!("the stored prior ({key}): {e}"))?;
            Ok(Some(baseline))
        }
        (Prior::Linear, None) => Err("the config names a linear prior but none is stored".into()),
    }
}

/// The positions a model with a `prior` adds to its own, for one observation (`window`: raw
/// features and history displacements) with decoder input `anchor` (m): at step `t` the
/// baseline's position less `(t + 1) * anchor`, the running sum of the baseline's per-step
/// displacements less the anchor. The network is trained to predict the rest
/// ([`prior_targets`]), so where it predicts the anchor at every step the sum is the baseline.
pub fn prior_positions(
    prior: &LinearBaseline,
    window: LinearWindow<'_>,
    anchor: [f32; 2],
) -> Result<Vec<[f32; 2]>, String> {
    let positions = prior.predict_positions(window).map_err(|e| e.to_string())?;
    Ok(positions
        .iter()
        .enumerate()
        .map(|(t, p)| {
            let k = (t + 1) as f64;
            [
                (p.lat - k * anchor[0] as f64) as f32,
                (p.long - k * anchor[1] as f64) as f32,
            ]
        })
        .collect())
}

/// Per-step target displacements (`[d_lat, d_long]`, m) less the per-step increments of
/// [`prior_positions`]: what a model with a prior is trained on.
pub fn prior_targets(targets: &[f32], offsets: &[[f32; 2]]) -> Vec<f32> {
    let mut previous = [0.0f32; 2];
    targets
        .chunks_exact(2)
        .zip(offsets)
        .flat_map(|(d, o)| {
            let step = [o[0] - previous[0], o[1] - previous[1]];
            previous = *o;
            [d[0] - step[0], d[1] - step[1]]
        })
        .collect()
}

/// Adds [`prior_positions`] to every mode's positions (the Gaussians, the network's spread of
/// the residual, are the position's spread around the sum and stay).
pub fn add_prior(prediction: &mut mmntp_nn::Prediction, offsets: &[[f32; 2]]) {
    for mode in &mut prediction.modes {
        for (p, o) in mode.positions_m.iter_mut().zip(offsets) {
            p[0] += o[0];
            p[1] += o[1];
        }
    }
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
