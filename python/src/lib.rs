//! `import mmntp`: the project's readers, preparation, predictor and metrics for Python, numpy
//! arrays in and out. Thin: every computation is the library crates' (and `mmntp_cli`'s glue
//! and scoring), the same code the `mmntp` binary runs.

use std::path::{Path, PathBuf};

use numpy::{PyArray1, PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::{PyKeyError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use mmntp_cli::glue;
use mmntp_cli::predictions::PredictionArrays;
use mmntp_cli::protocol::{self, SplitArg};
use mmntp_cli::scoring::{self, BalanceArg, ModelPredictions, PlausibilityArg, ScoreOptions};
use mmntp_data::source::{Format, ReadOptions, SourceRecording};
use mmntp_data::{Recording, Split, WindowSet, FEATURES, FEATURE_NAMES};

fn err(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// A flat vector as a numpy array of `shape`.
fn array<'py, T: numpy::Element>(
    py: Python<'py>,
    values: Vec<T>,
    shape: &[usize],
) -> PyResult<Bound<'py, PyAny>> {
    Ok(PyArray1::from_vec(py, values).reshape(shape)?.into_any())
}

/// Any array-like as C-ordered `dtype` values and its shape.
fn values<T: numpy::Element + Copy>(
    obj: &Bound<'_, PyAny>,
    dtype: &str,
    what: &str,
) -> PyResult<(Vec<usize>, Vec<T>)> {
    let np = obj.py().import("numpy")?;
    let a = np
        .call_method1("ascontiguousarray", (obj, dtype))
        .map_err(|e| err(format!("{what}: not a numeric array ({e})")))?;
    let a = a.downcast::<PyArrayDyn<T>>()?;
    let ro = a.readonly();
    Ok((a.shape().to_vec(), ro.as_slice()?.to_vec()))
}

fn item<'py>(d: &Bound<'py, PyDict>, key: &str, what: &str) -> PyResult<Bound<'py, PyAny>> {
    d.get_item(key)?
        .ok_or_else(|| PyKeyError::new_err(format!("{what} has no `{key}` array")))
}

fn parse_format(name: &str) -> PyResult<Format> {
    match name.to_ascii_lowercase().replace('-', "").as_str() {
        "highd" | "synthetic" => Ok(Format::Highd),
        "ngsim" => Ok(Format::Ngsim),
        "commonroad" => Ok(Format::CommonRoad),
        "exid" => Ok(Format::Exid),
        _ => Err(err(format!(
            "unknown format {name:?}: use highd, ngsim, commonroad or exid"
        ))),
    }
}

fn paths_of(inputs: &Bound<'_, PyAny>) -> PyResult<Vec<PathBuf>> {
    if let Ok(p) = inputs.extract::<PathBuf>() {
        return Ok(vec![p]);
    }
    inputs
        .extract::<Vec<PathBuf>>()
        .map_err(|_| err("inputs: a path or a list of paths"))
}

/// Reads every input in `format` (told from the inputs' files when `None`), each
/// recording's motion checked (or repaired) as the CLI does, with unique recording names;
/// and the format read.
fn read_sources(
    paths: &[PathBuf],
    format: Option<&str>,
    location: Option<String>,
    repair: bool,
) -> PyResult<(Format, Vec<SourceRecording>)> {
    if paths.is_empty() {
        return Err(err("no input paths"));
    }
    // Left out, the format is the one every input's files show (the CLI's rule).
    let format = match format {
        Some(f) => parse_format(f)?,
        None => Format::detect(paths).map_err(err)?,
    };
    let options = ReadOptions { location, repair };
    let mut out = Vec::new();
    for unit in format.inputs(paths).map_err(err)? {
        // The data crate checks (or with repair mends) every recording's motion.
        let read = format.read(&unit, &options).map_err(|e| match &e {
            mmntp_data::DataError::ImpossibleMotion { .. } if !repair => err(format!(
                "{}: {e} (repair=True mends short glitches)",
                unit.label()
            )),
            mmntp_data::DataError::ImpossibleMotion { .. } => {
                err(format!("{}: {e}", unit.label()))
            }
            _ => err(e),
        })?;
        out.extend(read);
    }
    if out.is_empty() {
        return Err(err(format!(
            "no {} recordings in the inputs",
            format.name()
        )));
    }
    let names: Vec<String> = out.iter().map(|s| s.recording.name.clone()).collect();
    let files: Vec<&Path> = out.iter().map(|s| s.path.as_path()).collect();
    let unique = mmntp_data::source::unique_names(&names, &files);
    for (s, name) in out.iter_mut().zip(unique) {
        s.recording.name = name;
    }
    Ok((format, out))
}

fn recording_dict<'py>(py: Python<'py>, r: &Recording) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("name", &r.name)?;
    d.set_item("source", format!("{:?}", r.source))?;
    d.set_item("frame_rate", r.frame_rate)?;
    d.set_item(
        "upper_lane_markings",
        array(
            py,
            r.upper_lane_markings.clone(),
            &[r.upper_lane_markings.len()],
        )?,
    )?;
    d.set_item(
        "lower_lane_markings",
        array(
            py,
            r.lower_lane_markings.clone(),
            &[r.lower_lane_markings.len()],
        )?,
    )?;
    let tracks = PyList::empty(py);
    for t in &r.tracks {
        let n = t.len();
        let td = PyDict::new(py);
        td.set_item("id", t.id)?;
        td.set_item("length", t.length)?;
        td.set_item("width", t.width)?;
        td.set_item("class", t.class.highd_name())?;
        td.set_item("direction", t.direction.code())?;
        td.set_item("frame", array(py, t.frame.clone(), &[n])?)?;
        for (key, v) in [
            ("x", &t.x),
            ("y", &t.y),
            ("x_velocity", &t.x_velocity),
            ("y_velocity", &t.y_velocity),
            ("x_acceleration", &t.x_acceleration),
            ("y_acceleration", &t.y_acceleration),
        ] {
            td.set_item(key, array(py, v.clone(), &[v.len()])?)?;
        }
        td.set_item("lane_id", array(py, t.lane_id.clone(), &[t.lane_id.len()])?)?;
        let neighbours: Vec<u32> = t.neighbours.iter().flatten().copied().collect();
        td.set_item(
            "neighbours",
            array(py, neighbours, &[t.neighbours.len(), 8])?,
        )?;
        tracks.append(td)?;
    }
    d.set_item("tracks", tracks)?;
    Ok(d)
}

/// read(path, format=None, location=None, repair=False) -> list of recordings.
///
/// Each recording is a dict (`name`, `source`, `frame_rate`, `upper_lane_markings`,
/// `lower_lane_markings`, `tracks`); each track a dict of numpy arrays in highD axes (metres,
/// y down, box upper-left corner: `frame`, `x`, `y`, `x_velocity`, ..., `lane_id`,
/// `neighbours` n x 8) plus `id`, `length`, `width`, `class`, `direction`.
#[pyfunction]
#[pyo3(signature = (path, format=None, location=None, repair=false))]
fn read<'py>(
    py: Python<'py>,
    path: &Bound<'py, PyAny>,
    format: Option<&str>,
    location: Option<String>,
    repair: bool,
) -> PyResult<Bound<'py, PyList>> {
    let paths = paths_of(path)?;
    let (_, sources) = py.allow_threads(|| read_sources(&paths, format, location, repair))?;
    let out = PyList::empty(py);
    for s in &sources {
        out.append(recording_dict(py, &s.recording)?)?;
    }
    Ok(out)
}

/// A prepared dataset: the windows of the train, val and test splits and the training
/// split's statistics, as `mmntp prepare` writes them.
#[pyclass(module = "mmntp", frozen)]
struct Dataset {
    inner: mmntp_data::Dataset,
}

fn split_of(name: &str) -> PyResult<Split> {
    Split::ALL
        .into_iter()
        .find(|s| s.name() == name)
        .ok_or_else(|| err(format!("unknown split {name:?}: train, val or test")))
}

/// The arrays of a window set under the NPZ export's names (`inputs`, `history`, ...).
fn windows_dict<'py>(py: Python<'py>, set: &WindowSet) -> PyResult<Bound<'py, PyDict>> {
    let (n, o, p, c) = (set.len(), set.observed, set.predicted, set.change_periods);
    let d = PyDict::new(py);
    d.set_item("inputs", array(py, set.inputs.clone(), &[n, o, FEATURES])?)?;
    d.set_item(
        "inputs_normalised",
        array(py, set.inputs_normalised.clone(), &[n, o, FEATURES])?,
    )?;
    d.set_item("history", array(py, set.history.clone(), &[n, o, 2])?)?;
    d.set_item("targets", array(py, set.targets.clone(), &[n, p, 2])?)?;
    d.set_item("labels", array(py, set.labels.clone(), &[n, o + p])?)?;
    d.set_item("man_types", array(py, set.man_types.clone(), &[n, c + 1])?)?;
    d.set_item("man_times", array(py, set.man_times.clone(), &[n, c])?)?;
    d.set_item("track_id", array(py, set.track_id.clone(), &[n])?)?;
    d.set_item("recording", array(py, set.recording.clone(), &[n])?)?;
    d.set_item("frame", array(py, set.last_observed_frame.clone(), &[n])?)?;
    d.set_item("direction", array(py, set.direction.clone(), &[n])?)?;
    d.set_item("origin_x", array(py, set.origin_x.clone(), &[n])?)?;
    d.set_item("origin_y", array(py, set.origin_y.clone(), &[n])?)?;
    d.set_item(
        "last_velocity",
        array(py, set.last_velocity.clone(), &[n, 2])?,
    )?;
    Ok(d)
}

#[pymethods]
impl Dataset {
    /// Dataset.load(dir): a dataset directory written by `mmntp prepare` (or `save`).
    #[staticmethod]
    fn load(py: Python<'_>, dir: PathBuf) -> PyResult<Self> {
        let inner = py
            .allow_threads(|| mmntp_data::Dataset::load(&dir))
            .map_err(err)?;
        Ok(Self { inner })
    }

    /// Writes the dataset directory (the one `mmntp train --data` reads).
    fn save(&self, py: Python<'_>, dir: PathBuf) -> PyResult<()> {
        py.allow_threads(|| self.inner.save(&dir)).map_err(err)
    }

    /// split(name) -> dict of numpy arrays: `inputs` n x 15 x 18 (raw features),
    /// `inputs_normalised`, `history` n x 15 x 2, `targets` n x 25 x 2 (per-step displacements
    /// `[lat, long]`, metres), `labels` n x 40, `man_types` n x (C+1), `man_times` n x C
    /// (the manoeuvre vectors), `track_id`, `recording`, `frame`, `direction`, `origin_x`,
    /// `origin_y`, `last_velocity` n x 2.
    fn split<'py>(&self, py: Python<'py>, name: &str) -> PyResult<Bound<'py, PyDict>> {
        windows_dict(py, self.inner.split(split_of(name)?))
    }

    /// The training split's min-max statistics: `input_min`, `input_max` (18), `target_min`,
    /// `target_max` (2).
    #[getter]
    fn statistics<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = &self.inner.statistics;
        let d = PyDict::new(py);
        d.set_item("input_min", array(py, s.input_min.to_vec(), &[FEATURES])?)?;
        d.set_item("input_max", array(py, s.input_max.to_vec(), &[FEATURES])?)?;
        d.set_item("target_min", array(py, s.target_min.to_vec(), &[2])?)?;
        d.set_item("target_max", array(py, s.target_max.to_vec(), &[2])?)?;
        Ok(d)
    }

    #[getter]
    fn recordings(&self) -> Vec<String> {
        self.inner.recordings.clone()
    }

    #[getter]
    fn feature_names(&self) -> Vec<&'static str> {
        FEATURE_NAMES.to_vec()
    }

    /// Windows per split.
    #[getter]
    fn counts(&self) -> std::collections::BTreeMap<&'static str, usize> {
        Split::ALL
            .iter()
            .map(|&s| (s.name(), self.inner.split(s).len()))
            .collect()
    }

    fn __repr__(&self) -> String {
        format!(
            "mmntp.Dataset({} recordings, {} train / {} val / {} test windows)",
            self.inner.recordings.len(),
            self.inner.train.len(),
            self.inner.val.len(),
            self.inner.test.len()
        )
    }
}

/// prepare(inputs, format=None, split=None, seed=0, balance=True, location=None,
/// repair=False, out=None) -> Dataset: the windows, labels, manoeuvre vectors, split and
/// statistics `mmntp prepare` makes of the same inputs (`split` is `prepare --split`:
/// "cs-lstm" or "tracks"; `None` is the CLI's default for the format, cs-lstm for highD and
/// NGSIM, tracks for CommonRoad and exiD); with `out`, also writes the dataset directory.
#[pyfunction]
#[pyo3(signature = (inputs, format=None, split=None, seed=0, balance=true, location=None, repair=false, out=None))]
#[allow(clippy::too_many_arguments)]
fn prepare(
    py: Python<'_>,
    inputs: &Bound<'_, PyAny>,
    format: Option<&str>,
    split: Option<&str>,
    seed: u64,
    balance: bool,
    location: Option<String>,
    repair: bool,
    out: Option<PathBuf>,
) -> PyResult<Dataset> {
    let paths = paths_of(inputs)?;
    let format = format.map(str::to_owned);
    let split = split
        .map(|s| protocol::parse_value::<SplitArg>(s, "split"))
        .transpose()
        .map_err(err)?;
    py.allow_threads(|| {
        let (format, sources) = read_sources(&paths, format.as_deref(), location, repair)?;
        let recordings: Vec<Recording> = sources.into_iter().map(|s| s.recording).collect();
        let config = mmntp_data::PrepareConfig {
            split: mmntp_data::SplitConfig {
                seed,
                balance,
                method: protocol::split_method(split, format),
                ..mmntp_data::SplitConfig::default()
            },
            ..mmntp_data::PrepareConfig::default()
        };
        let inner = mmntp_data::prepare(&recordings, &config).map_err(err)?;
        if let Some(dir) = &out {
            inner.save(dir).map_err(err)?;
        }
        Ok(Dataset { inner })
    })
}

/// load_dataset(dir) -> Dataset.
#[pyfunction]
fn load_dataset(py: Python<'_>, dir: PathBuf) -> PyResult<Dataset> {
    Dataset::load(py, dir)
}

/// A trained checkpoint ready to predict.
#[pyclass(module = "mmntp", frozen)]
struct Predictor {
    checkpoint: mmntp_nn::Checkpoint,
    forecaster: glue::Forecaster,
}

#[pymethods]
impl Predictor {
    #[new]
    #[pyo3(signature = (checkpoint, threads=1))]
    fn new(checkpoint: PathBuf, threads: usize) -> PyResult<Self> {
        let ckpt = mmntp_nn::load_checkpoint(&checkpoint).map_err(err)?;
        let forecaster = glue::Forecaster::new(&ckpt, threads)
            .map_err(|e| err(format!("{}: {e}", checkpoint.display())))?;
        Ok(Self {
            checkpoint: ckpt,
            forecaster,
        })
    }

    /// The model's configuration as a dict (its TOML keys).
    #[getter]
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let json = serde_json::to_string(&self.checkpoint.config).map_err(err)?;
        py.import("json")?.call_method1("loads", (json,))
    }

    /// predict(windows) -> dict of arrays. `windows` holds `inputs` (n x 15 x 18 raw
    /// features) and `history` (n x 15 x 2), and optionally `last_velocity` (n x 2, NaN
    /// where the format records none), as `Dataset.split` gives them; they are normalised with
    /// the checkpoint's statistics, as `mmntp evaluate` does. Returns, modes most probable
    /// first: `probabilities` n x M, `means` n x M x 25 x 2 (positions `[lat, long]` in
    /// metres from the last observed position), `covariances` n x M x 25 x 2 x 2 (position
    /// covariances, same axis order), `manoeuvres` n x M x 25 (0 LK, 1 RLC, 2 LLC),
    /// `manoeuvre_types` n x M x (C+1), `change_times` n x M x C (normalised), `mode_index`
    /// n x M (the mode's output index). The first four are the prediction file's arrays:
    /// `numpy.savez(f, **p)` writes a file `mmntp evaluate --predictions` reads.
    fn predict<'py>(
        &self,
        py: Python<'py>,
        windows: &Bound<'py, PyDict>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let c = &self.checkpoint.config;
        let (shape, inputs) =
            values::<f32>(&item(windows, "inputs", "windows")?, "float32", "inputs")?;
        if shape.len() != 3 || shape[1] != c.obs_len || shape[2] != FEATURES {
            return Err(err(format!(
                "inputs is {shape:?}, the model takes n x {} x {FEATURES}",
                c.obs_len
            )));
        }
        let n = shape[0];
        let (hshape, history) =
            values::<f32>(&item(windows, "history", "windows")?, "float32", "history")?;
        if hshape != [n, c.obs_len, 2] {
            return Err(err(format!(
                "history is {hshape:?}, expected [{n}, {}, 2]",
                c.obs_len
            )));
        }
        let velocity = match windows.get_item("last_velocity")? {
            None => None,
            Some(v) => {
                let (vshape, v) = values::<f32>(&v, "float32", "last_velocity")?;
                if vshape != [n, 2] {
                    return Err(err(format!(
                        "last_velocity is {vshape:?}, expected [{n}, 2]"
                    )));
                }
                Some(v)
            }
        };
        let per = c.obs_len * FEATURES;
        let predictions = py.allow_threads(|| {
            let observations: Vec<glue::Observation<'_>> = (0..n)
                .map(|i| {
                    let h = &history[i * c.obs_len * 2..][..c.obs_len * 2];
                    glue::Observation {
                        features: &inputs[i * per..][..per],
                        last_displacement: [h[h.len() - 2], h[h.len() - 1]],
                        history: Some(h),
                        recorded_velocity: velocity
                            .as_ref()
                            .map(|v| [v[2 * i], v[2 * i + 1]])
                            .filter(|v| v.iter().all(|x| x.is_finite())),
                    }
                })
                .collect();
            self.forecaster.predict(&observations).map_err(err)
        })?;
        let arrays = PredictionArrays::from_model(&predictions).map_err(err)?;
        let (m, t) = (c.modes, c.pred_len);
        let d = PyDict::new(py);
        let probabilities: Vec<f32> = predictions
            .iter()
            .flat_map(|p| p.modes.iter().map(|m| m.probability))
            .collect();
        d.set_item("probabilities", array(py, probabilities, &[n, m])?)?;
        d.set_item("means", array(py, arrays.means, &[n, m, t, 2])?)?;
        d.set_item(
            "covariances",
            array(py, arrays.covariances.unwrap_or_default(), &[n, m, t, 2, 2])?,
        )?;
        d.set_item(
            "manoeuvres",
            array(py, arrays.manoeuvres.unwrap_or_default(), &[n, m, t])?,
        )?;
        let modes = predictions.iter().flat_map(|p| &p.modes);
        let types: Vec<u8> = modes
            .clone()
            .flat_map(|m| m.manoeuvre.types.iter().copied())
            .collect();
        let times: Vec<f32> = modes
            .clone()
            .flat_map(|m| m.manoeuvre.change_times.iter().copied())
            .collect();
        let index: Vec<i64> = modes.map(|m| m.mode as i64).collect();
        let cp = c.change_periods;
        d.set_item("manoeuvre_types", array(py, types, &[n, m, cp + 1])?)?;
        d.set_item("change_times", array(py, times, &[n, m, cp])?)?;
        d.set_item("mode_index", array(py, index, &[n, m])?)?;
        Ok(d)
    }
}

/// The prediction arrays of a dict (`probabilities`, `means`, optional `covariances`,
/// `manoeuvres`, `windows`).
fn prediction_arrays(p: &Bound<'_, PyDict>, name: &str) -> PyResult<PredictionArrays> {
    let (pshape, probabilities) = values::<f64>(
        &item(p, "probabilities", "predictions")?,
        "float64",
        "probabilities",
    )?;
    let (mshape, means) = values::<f64>(&item(p, "means", "predictions")?, "float64", "means")?;
    if pshape.len() != 2 || mshape.len() != 4 || mshape[..2] != pshape[..] || mshape[3] != 2 {
        return Err(err(format!(
            "probabilities must be n x M and means n x M x T x 2; got {pshape:?} and {mshape:?}"
        )));
    }
    let (n, m, t) = (mshape[0], mshape[1], mshape[2]);
    let covariances = match p.get_item("covariances")? {
        None => None,
        Some(c) => {
            let (shape, c) = values::<f64>(&c, "float64", "covariances")?;
            if shape != [n, m, t, 2, 2] {
                return Err(err(format!(
                    "covariances is {shape:?}, expected [{n}, {m}, {t}, 2, 2]"
                )));
            }
            Some(c)
        }
    };
    let manoeuvres = match p.get_item("manoeuvres")? {
        None => None,
        Some(l) => {
            let (shape, l) = values::<i64>(&l, "int64", "manoeuvres")?;
            if shape != [n, m, t] {
                return Err(err(format!(
                    "manoeuvres is {shape:?}, expected [{n}, {m}, {t}]"
                )));
            }
            Some(
                l.into_iter()
                    .map(|v| {
                        u8::try_from(v)
                            .ok()
                            .filter(|&v| v <= 2)
                            .ok_or_else(|| err(format!("manoeuvre label {v} is not 0, 1 or 2")))
                    })
                    .collect::<PyResult<Vec<u8>>>()?,
            )
        }
    };
    let windows = match p.get_item("windows")? {
        None => None,
        Some(w) => {
            let (shape, w) = values::<i64>(&w, "int64", "windows")?;
            if shape != [n] {
                return Err(err(format!("windows is {shape:?}, expected [{n}]")));
            }
            Some(
                w.into_iter()
                    .map(|v| usize::try_from(v).map_err(|_| err(format!("window {v} < 0"))))
                    .collect::<PyResult<Vec<_>>>()?,
            )
        }
    };
    Ok(PredictionArrays {
        samples: n,
        modes: m,
        steps: t,
        model: Some(name.to_string()),
        windows,
        probabilities,
        means,
        covariances,
        manoeuvres,
    })
}

/// The predictions of a dict for windows `indices` of `windows` (row `i` predicts window
/// `windows[i]` of the split, or window `i`).
fn predictions_for(
    p: &Bound<'_, PyDict>,
    name: &str,
    windows: &WindowSet,
    indices: &[usize],
    what: &str,
) -> PyResult<Vec<mmntp_metrics::Prediction>> {
    let arrays = prediction_arrays(p, name)?;
    if arrays.steps != windows.predicted {
        return Err(err(format!(
            "{what}: {} predicted steps, the windows have {}",
            arrays.steps, windows.predicted
        )));
    }
    arrays
        .for_windows(indices, windows.len(), what)
        .map_err(err)
}

/// evaluate(predictions, ground_truth, split="test", name="model", validation=None,
/// balance=None, balance_seed=42, plausibility_modes=None, max_samples=None) -> dict.
///
/// Scores `predictions` (a dict of arrays as `Predictor.predict` returns and the prediction
/// file holds; row `i` predicts window `windows[i]` of the split, or window `i`) against the
/// windows of `split` of `ground_truth` (a `Dataset` or a dataset directory), with CV beside
/// it, by the code `mmntp evaluate --data` runs: collisions against every vehicle (the
/// dataset's surroundings), Table II on the subset `balance` picks ("steps", the CLI's
/// default, or "classes") with `balance_seed`, CollisionRate and OffroadRate over
/// `plausibility_modes` ("top-3", the default, or "all"), and, for the test split of a
/// dataset whose val split holds windows, Table III on the val split: CV's, and the model's
/// when `validation` holds its predictions of the val split (same keys). `max_samples`
/// scores the CLI's evenly spaced subset of each split. Returns `results` (the rows of
/// `results.json`, each with its `split`), `tables` (the text the CLI prints) and
/// `balanced_windows`.
#[pyfunction]
#[pyo3(signature = (predictions, ground_truth, split="test", name="model", validation=None, balance=None, balance_seed=scoring::DEFAULT_BALANCE_SEED, plausibility_modes=None, max_samples=None))]
#[allow(clippy::too_many_arguments)]
fn evaluate<'py>(
    py: Python<'py>,
    predictions: &Bound<'py, PyDict>,
    ground_truth: &Bound<'py, PyAny>,
    split: &str,
    name: &str,
    validation: Option<&Bound<'py, PyDict>>,
    balance: Option<&str>,
    balance_seed: u64,
    plausibility_modes: Option<&str>,
    max_samples: Option<usize>,
) -> PyResult<Bound<'py, PyDict>> {
    let split = split_of(split)?;
    let defaults = ScoreOptions::default();
    let options = ScoreOptions {
        balance: balance
            .map(|b| protocol::parse_value::<BalanceArg>(b, "balance"))
            .transpose()
            .map_err(err)?
            .unwrap_or(defaults.balance),
        balance_seed,
        plausibility_modes: plausibility_modes
            .map(|m| protocol::parse_value::<PlausibilityArg>(m, "plausibility_modes"))
            .transpose()
            .map_err(err)?
            .unwrap_or(defaults.plausibility_modes),
    };
    // Table III goes on the val split when the test split is scored, as `evaluate --data`.
    let with_val = split == Split::Test;
    let owned;
    let (dataset, what): (&mmntp_data::Dataset, String) = match ground_truth.downcast::<Dataset>() {
        Ok(d) => (&d.get().inner, format!("{} split", split.name())),
        Err(_) => {
            let dir: PathBuf = ground_truth
                .extract()
                .map_err(|_| err("ground_truth: a mmntp.Dataset or a dataset directory"))?;
            let splits: &[Split] = if with_val {
                &[split, Split::Val]
            } else {
                &[split]
            };
            owned = py
                .allow_threads(|| mmntp_data::Dataset::load_splits(&dir, splits))
                .map_err(err)?;
            (
                &owned,
                format!("{} split of {}", split.name(), dir.display()),
            )
        }
    };
    let windows = dataset.split(split);
    if windows.is_empty() {
        return Err(err(format!("the {} split holds no windows", split.name())));
    }
    let val_windows = (with_val && !dataset.val.is_empty()).then_some(&dataset.val);
    if validation.is_some() && val_windows.is_none() {
        return Err(err(if with_val {
            "validation: the dataset's val split holds no windows".to_string()
        } else {
            format!(
                "validation: Table III goes on the val split when the test split is scored,                  not the {} split",
                split.name()
            )
        }));
    }
    let scene = scoring::Scene::Dataset(&dataset.surroundings);
    let test_indices = glue::subset(windows.len(), max_samples);
    let preds = predictions_for(predictions, name, windows, &test_indices, "predictions")?;
    let val_part = match val_windows {
        Some(val) => {
            let indices = glue::subset(val.len(), max_samples);
            let preds = validation
                .map(|v| predictions_for(v, name, val, &indices, "validation"))
                .transpose()?;
            Some((val, indices, preds))
        }
        None => None,
    };
    let no_validation_note = if with_val {
        "Table III is on the test split: the dataset's validation split holds no windows".into()
    } else {
        format!("Table III is on the {} split", split.name())
    };
    let scored = py.allow_threads(|| {
        let test = scoring::ScoredSplit::new(windows, test_indices, Some(&scene), split.name())
            .map_err(err)?;
        let (val, val_preds) = match val_part {
            Some((val, indices, preds)) => (
                Some(scoring::ScoredSplit::new(val, indices, None, "val").map_err(err)?),
                preds,
            ),
            None => (None, None),
        };
        let models = [ModelPredictions {
            name: name.to_string(),
            test: preds,
            validation: val_preds,
            note: None,
        }];
        scoring::score(&scoring::ScoreInput {
            test: &test,
            validation: val.as_ref(),
            models: &models,
            options,
            what,
            no_validation_note: Some(no_validation_note),
        })
        .map_err(err)
    })?;
    let json = scored.report.results().to_json().map_err(err)?;
    let d = PyDict::new(py);
    d.set_item(
        "results",
        py.import("json")?.call_method1("loads", (json,))?,
    )?;
    d.set_item("tables", scored.text)?;
    d.set_item("balanced_windows", scored.balanced.indices.len())?;
    Ok(d)
}

#[pymodule]
fn mmntp(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(read, m)?)?;
    m.add_function(wrap_pyfunction!(prepare, m)?)?;
    m.add_function(wrap_pyfunction!(load_dataset, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate, m)?)?;
    m.add_class::<Dataset>()?;
    m.add_class::<Predictor>()?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add(
        "FEATURE_NAMES",
        FEATURE_NAMES
            .iter()
            .map(|s| s.to_string())
            .collect::<Vec<_>>(),
    )?;
    Ok(())
}
