//! The prediction file of any model (`mmntp evaluate --predictions FILE`): one set of arrays,
//! written as JSON or as a NumPy `.npz`, so a PyTorch model is scored by the same metric code
//! as mmntp. `docs/PREDICTIONS.md` documents it; [`PredictionArrays`] is its one in-memory
//! form.
//!
//! Shapes (`n` scored windows, `M` modes, `T` predicted steps), all in the target vehicle's
//! road frame, metres, relative to its last observed position, axis order `[lat, long]`
//! (`lat` to the driver's left, `long` along travel), step `t` at `(t + 1) * 0.2 s`:
//!
//! | key | shape | |
//! |-----|-------|-|
//! | `probabilities` | `n x M` | mode probabilities (each row sums to 1 within 1e-3) |
//! | `means` | `n x M x T x 2` | mean positions |
//! | `covariances` | `n x M x T x 2 x 2` | position covariances (optional: no meanNLL, coverage) |
//! | `manoeuvres` | `n x M x T` | per-step manoeuvre, 0 LK, 1 RLC, 2 LLC (optional: no maxACC) |
//! | `windows` | `n` | index of each row in the scored set (optional: `0..n`) |
//!
//! The JSON form holds the same keys as nested arrays, plus `"format": "mmntp-predictions"`,
//! `"version": 1` and an optional `"model"` name.

use std::io::{Read, Seek, Write};
use std::path::Path;

use mmntp_metrics::{Covariance, Manoeuvre, Mode, Position, Prediction};
use serde::{Deserialize, Serialize};

/// The `"format"` of the JSON form.
pub const FORMAT: &str = "mmntp-predictions";
/// The version this code reads and writes.
pub const VERSION: u32 = 1;

/// Predictions of `samples` windows with `modes` modes of `steps` steps each, as flat
/// row-major arrays (see the module documentation for the layout).
#[derive(Debug, Clone, PartialEq)]
pub struct PredictionArrays {
    pub samples: usize,
    pub modes: usize,
    pub steps: usize,
    /// The model's name in the tables (JSON `"model"`); `None`: the file's stem.
    pub model: Option<String>,
    /// Row `i` predicts window `windows[i]` of the scored set; `None`: row `i` is window `i`.
    pub windows: Option<Vec<usize>>,
    /// `samples x modes`.
    pub probabilities: Vec<f64>,
    /// `samples x modes x steps x 2`, `[lat, long]`.
    pub means: Vec<f64>,
    /// `samples x modes x steps x 2 x 2`, `[[lat lat, lat long], [long lat, long long]]`.
    pub covariances: Option<Vec<f64>>,
    /// `samples x modes x steps`, labels 0, 1, 2.
    pub manoeuvres: Option<Vec<u8>>,
}

/// Per window, per mode, per step: a 2 x 2 matrix.
type Matrices = Vec<Vec<Vec<[[f64; 2]; 2]>>>;

/// The JSON form: the same arrays, nested.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct PredictionJson {
    format: String,
    version: u32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    model: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    windows: Option<Vec<usize>>,
    probabilities: Vec<Vec<f64>>,
    means: Vec<Vec<Vec<[f64; 2]>>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    covariances: Option<Matrices>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    manoeuvres: Option<Vec<Vec<Vec<u8>>>>,
}

impl PredictionArrays {
    /// From mmntp's own predictions (metres; the position covariances of
    /// [`mmntp_nn::ModePrediction::position_covariances_m`] as 2 x 2 matrices). Every
    /// prediction must have the same number of modes and steps.
    pub fn from_model(predictions: &[mmntp_nn::Prediction]) -> Result<Self, String> {
        let modes = predictions.first().map_or(0, |p| p.modes.len());
        let steps = predictions
            .first()
            .and_then(|p| p.modes.first())
            .map_or(0, |m| m.positions_m.len());
        let mut out = PredictionArrays {
            samples: predictions.len(),
            modes,
            steps,
            model: None,
            windows: None,
            probabilities: Vec::with_capacity(predictions.len() * modes),
            means: Vec::with_capacity(predictions.len() * modes * steps * 2),
            covariances: Some(Vec::with_capacity(predictions.len() * modes * steps * 4)),
            manoeuvres: Some(Vec::with_capacity(predictions.len() * modes * steps)),
        };
        let covariances = out.covariances.as_mut().expect("set above");
        let manoeuvres = out.manoeuvres.as_mut().expect("set above");
        for (i, p) in predictions.iter().enumerate() {
            if p.modes.len() != modes {
                return Err(format!(
                    "prediction {i} has {} modes, the first has {modes}",
                    p.modes.len()
                ));
            }
            for m in &p.modes {
                if m.positions_m.len() != steps || m.position_covariances_m.len() != steps {
                    return Err(format!(
                        "prediction {i} has a mode of {} steps, the first has {steps}",
                        m.positions_m.len()
                    ));
                }
                out.probabilities.push(m.probability as f64);
                for (mean, c) in m.positions_m.iter().zip(&m.position_covariances_m) {
                    out.means.extend([mean[0] as f64, mean[1] as f64]);
                    let (a, b, rho) = (c[0] as f64, c[1] as f64, c[2] as f64);
                    let cov = rho * a * b;
                    covariances.extend([a * a, cov, cov, b * b]);
                }
                manoeuvres.extend(&m.step_manoeuvres);
            }
        }
        Ok(out)
    }

    /// Checks that every array has its shape; `what` names the file in the error.
    pub fn validate(&self, what: &str) -> Result<(), String> {
        let (n, m, t) = (self.samples, self.modes, self.steps);
        let check = |key: &str, len: usize, shape: &str, expected: usize| {
            if len == expected {
                Ok(())
            } else {
                Err(format!(
                    "{what}: `{key}` holds {len} values, expected {shape} = {expected}"
                ))
            }
        };
        if n == 0 || m == 0 || t == 0 {
            return Err(format!(
                "{what}: no predictions ({n} windows x {m} modes x {t} steps)"
            ));
        }
        check(
            "probabilities",
            self.probabilities.len(),
            &format!("{n} x {m}"),
            n * m,
        )?;
        check(
            "means",
            self.means.len(),
            &format!("{n} x {m} x {t} x 2"),
            n * m * t * 2,
        )?;
        if let Some(c) = &self.covariances {
            check(
                "covariances",
                c.len(),
                &format!("{n} x {m} x {t} x 2 x 2"),
                n * m * t * 4,
            )?;
        }
        if let Some(l) = &self.manoeuvres {
            check(
                "manoeuvres",
                l.len(),
                &format!("{n} x {m} x {t}"),
                n * m * t,
            )?;
            if let Some(bad) = l.iter().position(|&v| v > 2) {
                return Err(format!(
                    "{what}: `manoeuvres` value {} at flat index {bad} is not 0 (LK), 1 (RLC) \
                     or 2 (LLC)",
                    l[bad]
                ));
            }
        }
        if let Some(w) = &self.windows {
            check("windows", w.len(), &format!("{n}"), n)?;
        }
        Ok(())
    }

    /// The window each row predicts, checked against a scored set of `available` windows.
    pub fn window_indices(&self, available: usize, what: &str) -> Result<Vec<usize>, String> {
        match &self.windows {
            None if self.samples == available => Ok((0..available).collect()),
            None => Err(format!(
                "{what}: {} predictions for {available} scored windows; give `windows` (the \
                 index of each row in the scored set) or predict every window",
                self.samples
            )),
            Some(w) => {
                if let Some(i) = w.iter().position(|&v| v >= available) {
                    return Err(format!(
                        "{what}: `windows[{i}]` = {} is past the {available} scored windows",
                        w[i]
                    ));
                }
                let mut seen = vec![false; available];
                for (i, &v) in w.iter().enumerate() {
                    if std::mem::replace(&mut seen[v], true) {
                        return Err(format!("{what}: window {v} appears twice (row {i})"));
                    }
                }
                Ok(w.clone())
            }
        }
    }

    /// The metrics' predictions, one per row. A covariance matrix becomes standard
    /// deviations and a correlation; one that is not symmetric positive definite is an
    /// error naming the row, mode and step. Probabilities are divided by their sum (in
    /// f64), as for mmntp's own predictions.
    pub fn to_metrics(&self, what: &str) -> Result<Vec<Prediction>, String> {
        self.validate(what)?;
        let (m, t) = (self.modes, self.steps);
        (0..self.samples)
            .map(|i| {
                let probabilities = &self.probabilities[i * m..][..m];
                let total: f64 = probabilities.iter().sum();
                let modes = (0..m)
                    .map(|k| {
                        let row = (i * m + k) * t;
                        let positions: Vec<Position> = (0..t)
                            .map(|s| {
                                let p = &self.means[(row + s) * 2..][..2];
                                Position::new(p[0], p[1])
                            })
                            .collect();
                        let mut mode = Mode::from_positions(probabilities[k] / total, positions);
                        if let Some(c) = &self.covariances {
                            let spreads = (0..t)
                                .map(|s| {
                                    covariance(&c[(row + s) * 4..][..4]).map_err(|e| {
                                        format!(
                                            "{what}: covariance of row {i}, mode {k}, step {s}: {e}"
                                        )
                                    })
                                })
                                .collect::<Result<Vec<_>, _>>()?;
                            mode.position_covariances = Some(spreads);
                        }
                        if let Some(l) = &self.manoeuvres {
                            mode.manoeuvres = Some(
                                l[row..][..t]
                                    .iter()
                                    .map(|&v| Manoeuvre::ALL[v as usize])
                                    .collect(),
                            );
                        }
                        Ok(mode)
                    })
                    .collect::<Result<Vec<_>, String>>()?;
                Ok(Prediction::new(modes))
            })
            .collect()
    }

    /// The metrics' predictions of the scored windows `scored` (indices into a set of
    /// `available` windows, `mmntp evaluate`'s test split or recordings): row `i` predicts
    /// window `windows[i]` (or `i`), and every scored window needs a row.
    pub fn for_windows(
        &self,
        scored: &[usize],
        available: usize,
        what: &str,
    ) -> Result<Vec<Prediction>, String> {
        let rows = self.window_indices(available, what)?;
        let mut row_of = vec![usize::MAX; available];
        for (row, &w) in rows.iter().enumerate() {
            row_of[w] = row;
        }
        let all = self.to_metrics(what)?;
        scored
            .iter()
            .map(|&w| match row_of.get(w) {
                Some(&row) if row != usize::MAX => Ok(all[row].clone()),
                _ => Err(format!(
                    "{what}: no prediction for scored window {w} (the file's `windows` lists \
                     the {} windows it predicts)",
                    rows.len()
                )),
            })
            .collect()
    }

    /// Reads a prediction file: `.npz` by its name, anything else as JSON.
    pub fn read(path: &Path) -> Result<Self, String> {
        let what = path.display().to_string();
        let bytes = mmntp_io::read_input_bytes(path).map_err(|e| format!("{what}: {e}"))?;
        let is_npz = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("npz"))
            || bytes.starts_with(b"PK\x03\x04");
        let mut arrays = if is_npz {
            Self::from_npz(std::io::Cursor::new(bytes), &what)?
        } else {
            Self::from_json(&bytes, &what)?
        };
        if arrays.model.is_none() {
            arrays.model = path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .filter(|s| !s.is_empty());
        }
        arrays.validate(&what)?;
        Ok(arrays)
    }

    /// The JSON form.
    pub fn from_json(bytes: &[u8], what: &str) -> Result<Self, String> {
        let json: PredictionJson = serde_json::from_slice(bytes)
            .map_err(|e| format!("{what}: not a prediction file ({e})"))?;
        if json.format != FORMAT {
            return Err(format!(
                "{what}: `format` is {:?}, expected {FORMAT:?}",
                json.format
            ));
        }
        if json.version != VERSION {
            return Err(format!(
                "{what}: prediction file version {}, this mmntp reads version {VERSION}",
                json.version
            ));
        }
        let samples = json.probabilities.len();
        let modes = json.probabilities.first().map_or(0, Vec::len);
        let steps = json
            .means
            .first()
            .and_then(|m| m.first())
            .map_or(0, Vec::len);
        let ragged = |key: &str| {
            format!("{what}: `{key}` is ragged: every row needs {modes} modes of {steps} steps")
        };
        if json.probabilities.iter().any(|p| p.len() != modes) {
            return Err(ragged("probabilities"));
        }
        if json.means.len() != samples
            || json
                .means
                .iter()
                .any(|r| r.len() != modes || r.iter().any(|s| s.len() != steps))
        {
            return Err(ragged("means"));
        }
        let covariances = match json.covariances {
            None => None,
            Some(c) => {
                if c.len() != samples
                    || c.iter()
                        .any(|r| r.len() != modes || r.iter().any(|s| s.len() != steps))
                {
                    return Err(ragged("covariances"));
                }
                Some(
                    c.into_iter()
                        .flatten()
                        .flatten()
                        .flatten()
                        .flatten()
                        .collect(),
                )
            }
        };
        let manoeuvres = match json.manoeuvres {
            None => None,
            Some(l) => {
                if l.len() != samples
                    || l.iter()
                        .any(|r| r.len() != modes || r.iter().any(|s| s.len() != steps))
                {
                    return Err(ragged("manoeuvres"));
                }
                Some(l.into_iter().flatten().flatten().collect())
            }
        };
        Ok(Self {
            samples,
            modes,
            steps,
            model: json.model,
            windows: json.windows,
            probabilities: json.probabilities.into_iter().flatten().collect(),
            means: json
                .means
                .into_iter()
                .flatten()
                .flatten()
                .flatten()
                .collect(),
            covariances,
            manoeuvres,
        })
    }

    /// The JSON form as text.
    pub fn to_json(&self) -> Result<String, String> {
        self.validate("predictions")?;
        let (m, t) = (self.modes, self.steps);
        let json = PredictionJson {
            format: FORMAT.into(),
            version: VERSION,
            model: self.model.clone(),
            windows: self.windows.clone(),
            probabilities: self.probabilities.chunks(m).map(<[f64]>::to_vec).collect(),
            means: self
                .means
                .chunks(m * t * 2)
                .map(|r| {
                    r.chunks(t * 2)
                        .map(|s| s.chunks(2).map(|p| [p[0], p[1]]).collect())
                        .collect()
                })
                .collect(),
            covariances: self.covariances.as_ref().map(|c| {
                c.chunks(m * t * 4)
                    .map(|r| {
                        r.chunks(t * 4)
                            .map(|s| s.chunks(4).map(|v| [[v[0], v[1]], [v[2], v[3]]]).collect())
                            .collect()
                    })
                    .collect()
            }),
            manoeuvres: self.manoeuvres.as_ref().map(|l| {
                l.chunks(m * t)
                    .map(|r| r.chunks(t).map(<[u8]>::to_vec).collect())
                    .collect()
            }),
        };
        serde_json::to_string(&json).map_err(|e| e.to_string())
    }

    /// The NPZ form: one `.npy` entry per key (`probabilities.npy`, ...), floats as `<f8`,
    /// `manoeuvres` as `|u1`, `windows` as `<i8`, `model` as a unicode scalar... as
    /// `numpy.savez` writes them; any float or integer dtype is accepted.
    pub fn from_npz<R: Read + Seek>(reader: R, what: &str) -> Result<Self, String> {
        let mut zip = zip::ZipArchive::new(reader)
            .map_err(|e| format!("{what}: not an .npz archive ({e})"))?;
        let mut entry = |key: &str| -> Result<Option<(Vec<u64>, Number)>, String> {
            let mut file = match zip.by_name(&format!("{key}.npy")) {
                Ok(f) => f,
                Err(zip::result::ZipError::FileNotFound) => return Ok(None),
                Err(e) => return Err(format!("{what}: `{key}`: {e}")),
            };
            let mut bytes = Vec::new();
            file.read_to_end(&mut bytes)
                .map_err(|e| format!("{what}: `{key}`: {e}"))?;
            number_array(&bytes)
                .map(Some)
                .map_err(|e| format!("{what}: `{key}`: {e}"))
        };
        let (p_shape, probabilities) =
            entry("probabilities")?.ok_or_else(|| format!("{what}: no `probabilities` array"))?;
        let (m_shape, means) =
            entry("means")?.ok_or_else(|| format!("{what}: no `means` array"))?;
        if p_shape.len() != 2 || m_shape.len() != 4 || m_shape[3] != 2 {
            return Err(format!(
                "{what}: `probabilities` must be n x M and `means` n x M x T x 2, found {p_shape:?} \
                 and {m_shape:?}"
            ));
        }
        let (samples, modes, steps) = (m_shape[0], m_shape[1], m_shape[2]);
        if p_shape != [samples, modes] {
            return Err(format!(
                "{what}: `probabilities` is {p_shape:?}, `means` says {samples} x {modes}"
            ));
        }
        let shaped = |key: &str, found: &[u64], expected: &[u64]| {
            if found == expected {
                Ok(())
            } else {
                Err(format!(
                    "{what}: `{key}` is {found:?}, expected {expected:?}"
                ))
            }
        };
        let covariances = match entry("covariances")? {
            None => None,
            Some((shape, c)) => {
                shaped("covariances", &shape, &[samples, modes, steps, 2, 2])?;
                Some(c.floats())
            }
        };
        let manoeuvres = match entry("manoeuvres")? {
            None => None,
            Some((shape, l)) => {
                shaped("manoeuvres", &shape, &[samples, modes, steps])?;
                Some(l.labels(&format!("{what}: `manoeuvres`"))?)
            }
        };
        let windows = match entry("windows")? {
            None => None,
            Some((shape, w)) => {
                shaped("windows", &shape, &[samples])?;
                Some(w.indices(&format!("{what}: `windows`"))?)
            }
        };
        Ok(Self {
            samples: samples as usize,
            modes: modes as usize,
            steps: steps as usize,
            model: None,
            windows,
            probabilities: probabilities.floats(),
            means: means.floats(),
            covariances,
            manoeuvres,
        })
    }

    /// Writes the NPZ form (uncompressed, as `numpy.savez`).
    pub fn write_npz<W: Write + Seek>(&self, writer: W) -> Result<W, String> {
        self.validate("predictions")?;
        let (n, m, t) = (self.samples as u64, self.modes as u64, self.steps as u64);
        let mut zip = zip::ZipWriter::new(writer);
        let mut put = |name: &str, shape: &[u64], data: NumberRef| -> Result<(), String> {
            let options = zip::write::SimpleFileOptions::default()
                .compression_method(zip::CompressionMethod::Stored);
            zip.start_file(format!("{name}.npy"), options)
                .map_err(|e| e.to_string())?;
            match data {
                NumberRef::F64(v) => write_npy(&mut zip, shape, v),
                NumberRef::U8(v) => write_npy(&mut zip, shape, v),
                NumberRef::I64(v) => write_npy(&mut zip, shape, v),
            }
            .map_err(|e| e.to_string())
        };
        put(
            "probabilities",
            &[n, m],
            NumberRef::F64(&self.probabilities),
        )?;
        put("means", &[n, m, t, 2], NumberRef::F64(&self.means))?;
        if let Some(c) = &self.covariances {
            put("covariances", &[n, m, t, 2, 2], NumberRef::F64(c))?;
        }
        if let Some(l) = &self.manoeuvres {
            put("manoeuvres", &[n, m, t], NumberRef::U8(l))?;
        }
        if let Some(w) = &self.windows {
            let w: Vec<i64> = w.iter().map(|&v| v as i64).collect();
            put("windows", &[n], NumberRef::I64(&w))?;
        }
        zip.finish().map_err(|e| e.to_string())
    }
}

fn write_npy<T: npyz::AutoSerialize + Copy, W: Write>(
    w: &mut W,
    shape: &[u64],
    data: &[T],
) -> std::io::Result<()> {
    use npyz::WriterBuilder;
    let mut writer = npyz::WriteOptions::new()
        .default_dtype()
        .shape(shape)
        .writer(w)
        .begin_nd()?;
    writer.extend(data.iter().copied())?;
    writer.finish()
}

enum NumberRef<'a> {
    F64(&'a [f64]),
    U8(&'a [u8]),
    I64(&'a [i64]),
}

/// An array read from an `.npy` entry: floats or integers, whatever their width.
enum Number {
    Float(Vec<f64>),
    Int(Vec<i64>),
}

impl Number {
    fn floats(self) -> Vec<f64> {
        match self {
            Number::Float(v) => v,
            Number::Int(v) => v.into_iter().map(|x| x as f64).collect(),
        }
    }

    fn integers(self, what: &str) -> Result<Vec<i64>, String> {
        match self {
            Number::Int(v) => Ok(v),
            Number::Float(v) => v
                .into_iter()
                .enumerate()
                .map(|(i, x)| {
                    if x.fract() == 0.0 && x.is_finite() {
                        Ok(x as i64)
                    } else {
                        Err(format!(
                            "{what}: value {x} at flat index {i} is not an integer"
                        ))
                    }
                })
                .collect(),
        }
    }

    fn labels(self, what: &str) -> Result<Vec<u8>, String> {
        self.integers(what)?
            .into_iter()
            .enumerate()
            .map(|(i, v)| {
                u8::try_from(v).ok().filter(|&l| l <= 2).ok_or_else(|| {
                    format!("{what}: value {v} at flat index {i} is not 0 (LK), 1 (RLC) or 2 (LLC)")
                })
            })
            .collect()
    }

    fn indices(self, what: &str) -> Result<Vec<usize>, String> {
        self.integers(what)?
            .into_iter()
            .enumerate()
            .map(|(i, v)| {
                usize::try_from(v)
                    .map_err(|_| format!("{what}: value {v} at flat index {i} is negative"))
            })
            .collect()
    }
}

/// Shape and values of one `.npy` file of any float or integer dtype.
fn number_array(bytes: &[u8]) -> Result<(Vec<u64>, Number), String> {
    let npy = npyz::NpyFile::new(bytes).map_err(|e| format!("not a .npy array ({e})"))?;
    let shape = npy.shape().to_vec();
    if npy.order() == npyz::Order::Fortran {
        return Err("Fortran-ordered arrays are not read; write it C-ordered".into());
    }
    let type_str = match npy.dtype() {
        npyz::DType::Plain(t) => t,
        other => return Err(format!("dtype {} is not a number", other.descr())),
    };
    let size = type_str.size_field();
    use npyz::TypeChar;
    let number = match (type_str.type_char(), size) {
        (TypeChar::Float, 8) => Number::Float(npy.into_vec::<f64>().map_err(|e| e.to_string())?),
        (TypeChar::Float, 4) => Number::Float(
            npy.into_vec::<f32>()
                .map_err(|e| e.to_string())?
                .into_iter()
                .map(f64::from)
                .collect(),
        ),
        (TypeChar::Int, 8) => Number::Int(npy.into_vec::<i64>().map_err(|e| e.to_string())?),
        (TypeChar::Int, 4) => Number::Int(int(npy.into_vec::<i32>())?),
        (TypeChar::Int, 2) => Number::Int(int(npy.into_vec::<i16>())?),
        (TypeChar::Int, 1) => Number::Int(int(npy.into_vec::<i8>())?),
        (TypeChar::Uint, 8) => Number::Int(
            npy.into_vec::<u64>()
                .map_err(|e| e.to_string())?
                .into_iter()
                .map(|v| i64::try_from(v).unwrap_or(i64::MAX))
                .collect(),
        ),
        (TypeChar::Uint, 4) => Number::Int(int(npy.into_vec::<u32>())?),
        (TypeChar::Uint, 2) => Number::Int(int(npy.into_vec::<u16>())?),
        (TypeChar::Uint, 1) | (TypeChar::Bool, 1) => Number::Int(int(npy.into_vec::<u8>())?),
        _ => return Err(format!("dtype {type_str} is not a float or integer")),
    };
    Ok((shape, number))
}

fn int<T: Into<i64>>(v: std::io::Result<Vec<T>>) -> Result<Vec<i64>, String> {
    Ok(v.map_err(|e| e.to_string())?
        .into_iter()
        .map(Into::into)
        .collect())
}

/// A 2 x 2 covariance `[a, b, c, d]` (row-major) as sigmas and a correlation.
fn covariance(v: &[f64]) -> Result<Covariance, String> {
    let (a, b, c, d) = (v[0], v[1], v[2], v[3]);
    if !v.iter().all(|x| x.is_finite()) {
        return Err(format!("{v:?} is not finite"));
    }
    if (b - c).abs() > 1e-9 * (1.0 + b.abs().max(c.abs())) {
        return Err(format!("{v:?} is not symmetric"));
    }
    if a <= 0.0 || d <= 0.0 || a * d - b * c <= 0.0 {
        return Err(format!("{v:?} is not positive definite"));
    }
    let (sa, sd) = (a.sqrt(), d.sqrt());
    Ok(Covariance::new(sa, sd, b / (sa * sd)))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> PredictionArrays {
        PredictionArrays {
            samples: 2,
            modes: 2,
            steps: 3,
            model: Some("M".into()),
            windows: Some(vec![3, 1]),
            probabilities: vec![0.75, 0.25, 0.5, 0.5],
            means: (0..24).map(|v| v as f64 * 0.5).collect(),
            covariances: Some(
                (0..12)
                    .flat_map(|k| {
                        let s = 1.0 + k as f64;
                        [s * s, 0.3 * s, 0.3 * s, 4.0]
                    })
                    .collect(),
            ),
            manoeuvres: Some(vec![0, 1, 2, 0, 0, 0, 2, 2, 2, 1, 1, 0]),
        }
    }

    #[test]
    fn json_and_npz_round_trip_the_same_arrays() {
        let a = sample();
        let json = a.to_json().unwrap();
        assert_eq!(
            PredictionArrays::from_json(json.as_bytes(), "x").unwrap(),
            a
        );
        let bytes = a
            .write_npz(std::io::Cursor::new(Vec::new()))
            .unwrap()
            .into_inner();
        let mut b = PredictionArrays::from_npz(std::io::Cursor::new(bytes), "x").unwrap();
        b.model = a.model.clone();
        assert_eq!(b, a);
    }

    #[test]
    fn matrices_become_sigmas_and_correlations() {
        let p = sample().to_metrics("x").unwrap();
        let c = p[0].modes[0].position_covariances.as_ref().unwrap()[0];
        // [[1, 0.3], [0.3, 4]]: sigmas 1 and 2, rho 0.3 / 2.
        assert!((c.sigma_lat - 1.0).abs() < 1e-15 && (c.sigma_long - 2.0).abs() < 1e-15);
        assert!((c.rho - 0.15).abs() < 1e-15);
        assert_eq!(p[0].modes[0].positions[1], Position::new(1.0, 1.5));
        assert_eq!(
            p[0].modes[0].manoeuvres.as_deref().unwrap()[1],
            Manoeuvre::RightLaneChange
        );
    }

    #[test]
    fn bad_files_are_named_errors() {
        let mut a = sample();
        a.covariances.as_mut().unwrap()[1] = 5.0;
        let e = a.to_metrics("f.npz").unwrap_err();
        assert!(
            e.contains("f.npz") && e.contains("row 0, mode 0, step 0"),
            "{e}"
        );
        let mut a = sample();
        a.means.pop();
        assert!(a.validate("f").unwrap_err().contains("`means`"));
        let e = sample().window_indices(3, "f").unwrap_err();
        assert!(e.contains("windows[0]"), "{e}");
        let e = PredictionArrays::from_json(
            br#"{"format":"other","version":1,"probabilities":[],"means":[]}"#,
            "f.json",
        )
        .unwrap_err();
        assert!(e.contains("f.json") && e.contains("format"), "{e}");
    }
}
