//! safetensors checkpoints with PyTorch `state_dict` names (SPEC section 7).
//!
//! Model files hold exactly the model's tensors, so `torch.load_state_dict(strict=True)`
//! accepts them; the config and normalisation statistics are JSON strings in the metadata
//! (`mmntp.config`, `mmntp.normalisation`, and `mmntp.prior` for a model with a
//! [`crate::Prior`]). Training state for resuming lives in a separate
//! file (see [`crate::train`]) so that model files stay loadable by PyTorch unchanged.

use std::collections::{HashMap, HashSet};
use std::path::Path;

use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use crate::config::ModelConfig;
use crate::params::{param_specs, Param, ParamStore};
use crate::sample::Normalisation;
use crate::NnError;

/// Metadata key of the model config JSON.
pub const CONFIG_KEY: &str = "mmntp.config";
/// Metadata key of the normalisation statistics JSON.
pub const NORMALISATION_KEY: &str = "mmntp.normalisation";
/// Metadata key of the prior's JSON (present exactly when the config names a prior).
pub const PRIOR_KEY: &str = "mmntp.prior";
/// Metadata key of the format marker.
pub const FORMAT_KEY: &str = "format";

/// A loaded model: config, statistics and weights.
#[derive(Clone, Debug, PartialEq)]
pub struct Checkpoint {
    /// The architecture.
    pub config: ModelConfig,
    /// Statistics to de-normalise predictions.
    pub normalisation: Normalisation,
    /// Weights in `state_dict` order.
    pub params: ParamStore,
    /// The fitted prior the outputs are added to, as the JSON its owner wrote (for
    /// [`crate::Prior::Linear`] the CLI's linear baseline); `None` when the config names no
    /// prior. This crate stores it and never reads it.
    pub prior: Option<String>,
}

/// Checks that a prior is stored exactly when the config names one.
pub(crate) fn check_prior(config: &ModelConfig, prior: Option<&str>) -> Result<(), String> {
    match (config.prior, prior) {
        (crate::Prior::None, Some(_)) => {
            Err("holds a prior but the config names none (prior = \"none\")".into())
        }
        (p @ crate::Prior::Linear, None) => Err(format!(
            "the config names the prior {p:?} but none is stored"
        )),
        _ => Ok(()),
    }
}

/// Writes `bytes` to `path` through the project's one output module ([`mmntp_io::write_file`]:
/// atomic for a regular file, through a device or FIFO, never over a link or an input).
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), NnError> {
    mmntp_io::write_file(path, bytes).map_err(|source| NnError::Io {
        path: path.to_path_buf(),
        source,
    })
}

pub(crate) fn f32_bytes(data: &[f32]) -> Vec<u8> {
    data.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// Serialises named f32 tensors plus metadata into safetensors bytes.
pub(crate) fn serialise(
    tensors: &[(String, Vec<usize>, Vec<u8>)],
    metadata: HashMap<String, String>,
) -> Result<Vec<u8>, NnError> {
    let views = tensors
        .iter()
        .map(|(name, shape, bytes)| {
            TensorView::new(Dtype::F32, shape.clone(), bytes)
                .map(|v| (name.clone(), v))
                .map_err(|e| NnError::Config(format!("tensor `{name}`: {e}")))
        })
        .collect::<Result<Vec<_>, _>>()?;
    safetensors::serialize(views, &Some(metadata))
        .map_err(|e| NnError::Config(format!("serialising: {e}")))
}

/// Saves a model checkpoint without a prior atomically.
pub fn save_checkpoint(
    path: &Path,
    config: &ModelConfig,
    normalisation: &Normalisation,
    params: &ParamStore,
) -> Result<(), NnError> {
    save_checkpoint_with_prior(path, config, normalisation, None, params)
}

/// Saves a model checkpoint atomically, with the prior's JSON where the config names one.
pub fn save_checkpoint_with_prior(
    path: &Path,
    config: &ModelConfig,
    normalisation: &Normalisation,
    prior: Option<&str>,
    params: &ParamStore,
) -> Result<(), NnError> {
    check_prior(config, prior).map_err(|reason| NnError::Metadata {
        path: path.to_path_buf(),
        key: PRIOR_KEY.into(),
        reason,
    })?;
    let tensors: Vec<_> = params
        .iter()
        .map(|p| (p.name.clone(), p.shape.clone(), f32_bytes(&p.data)))
        .collect();
    let mut metadata = HashMap::from([
        (FORMAT_KEY.to_string(), "pt".to_string()),
        (CONFIG_KEY.to_string(), config.to_json()),
        (
            NORMALISATION_KEY.to_string(),
            serde_json::to_string(normalisation).expect("normalisation serialises"),
        ),
    ]);
    if let Some(prior) = prior {
        metadata.insert(PRIOR_KEY.to_string(), prior.to_string());
    }
    write_atomically(path, &serialise(&tensors, metadata)?)
}

/// Largest safetensors JSON header read (the header of the paper model is a few KB).
const MAX_HEADER: u64 = 16 << 20;

/// Reads a checkpoint or resume state, bounded by what its own header says: the file must
/// be a regular file, and before the tensors are read the JSON header is read on its own and
/// the model configuration in it validated ([`ModelConfig::validate`]'s limits), so a file
/// much longer than such a model needs (weights plus two Adam moments) is refused without
/// being read. Files whose header cannot be read that way are read whole only up to
/// `MAX_HEADER`, for [`parse`] to report what is wrong with them.
pub(crate) fn read_file(path: &Path) -> Result<Vec<u8>, NnError> {
    let io = |source| NnError::Io {
        path: path.to_path_buf(),
        source,
    };
    let corrupt = |reason: String| NnError::CorruptCheckpoint {
        path: path.to_path_buf(),
        reason,
    };
    let len = mmntp_io::regular_input(path, "a checkpoint").map_err(io)?;
    let mut file = std::fs::File::open(path).map_err(io)?;
    let limit = match header_config(&mut file, len) {
        Some(Ok(config)) => {
            let params = config
                .check_parameter_count()
                .map_err(|e| NnError::Metadata {
                    path: path.to_path_buf(),
                    key: CONFIG_KEY.into(),
                    reason: e.to_string(),
                })? as u64;
            // Weights and two Adam moments (a resume state), plus the header and slack.
            8 + MAX_HEADER + 3 * 4 * params + (1 << 16)
        }
        Some(Err(reason)) => {
            return Err(NnError::Metadata {
                path: path.to_path_buf(),
                key: CONFIG_KEY.into(),
                reason,
            })
        }
        None => MAX_HEADER,
    };
    if len > limit {
        return Err(corrupt(format!(
            "the file is {len} bytes, more than the {limit} bytes a checkpoint of its \
             header's configuration can hold"
        )));
    }
    std::io::Seek::seek(&mut file, std::io::SeekFrom::Start(0)).map_err(io)?;
    mmntp_io::read_limited(&mut file, len).map_err(io)
}

/// The model configuration in a safetensors header, read from the start of `file` without
/// reading the tensors: `None` when there is no readable header with one (the full parse
/// then says why), `Some(Err)` when the configuration is there but invalid.
fn header_config(file: &mut std::fs::File, len: u64) -> Option<Result<ModelConfig, String>> {
    use std::io::Read;
    let mut word = [0u8; 8];
    file.read_exact(&mut word).ok()?;
    let n = u64::from_le_bytes(word);
    if n > MAX_HEADER || n > len.saturating_sub(8) {
        return None;
    }
    let mut header = vec![0u8; n as usize];
    file.read_exact(&mut header).ok()?;
    let value: serde_json::Value = serde_json::from_slice(&header).ok()?;
    let text = value.get("__metadata__")?.get(CONFIG_KEY)?.as_str()?;
    Some(
        serde_json::from_str::<ModelConfig>(text)
            .map_err(|e| e.to_string())
            .and_then(|c| c.validate().map(|()| c).map_err(|e| e.to_string())),
    )
}

pub(crate) fn parse<'a>(
    path: &Path,
    bytes: &'a [u8],
) -> Result<(SafeTensors<'a>, HashMap<String, String>), NnError> {
    let corrupt = |e: safetensors::SafeTensorError| NnError::CorruptCheckpoint {
        path: path.to_path_buf(),
        reason: e.to_string(),
    };
    let (_, metadata) = SafeTensors::read_metadata(bytes).map_err(corrupt)?;
    let tensors = SafeTensors::deserialize(bytes).map_err(corrupt)?;
    Ok((tensors, metadata.metadata().clone().unwrap_or_default()))
}

fn metadata_json<T: serde::de::DeserializeOwned>(
    path: &Path,
    metadata: &HashMap<String, String>,
    key: &str,
) -> Result<T, NnError> {
    let err = |reason: String| NnError::Metadata {
        path: path.to_path_buf(),
        key: key.to_string(),
        reason,
    };
    let text = metadata.get(key).ok_or_else(|| err("absent".into()))?;
    serde_json::from_str(text).map_err(|e| err(e.to_string()))
}

/// Reads the tensors named by `specs` from `tensors`, checking names, shapes and dtypes.
/// `extra_ok` names prefixes of tensors that may be present besides the model's.
pub(crate) fn read_params(
    path: &Path,
    tensors: &SafeTensors<'_>,
    config: &ModelConfig,
    extra_ok: &[&str],
) -> Result<ParamStore, NnError> {
    let specs = param_specs(config);
    let wanted: HashSet<&str> = specs.iter().map(|s| s.name.as_str()).collect();
    let mut names: Vec<&str> = tensors.iter().map(|(n, _)| n).collect();
    names.sort_unstable();
    if let Some(extra) = names
        .iter()
        .find(|n| !wanted.contains(*n) && !extra_ok.iter().any(|p| n.starts_with(p)))
    {
        return Err(NnError::UnexpectedTensor {
            path: path.to_path_buf(),
            name: extra.to_string(),
        });
    }
    let params = specs
        .into_iter()
        .map(|spec| {
            let data = read_f32(path, tensors, &spec.name, &spec.shape)?;
            Ok(Param {
                name: spec.name,
                shape: spec.shape,
                data,
            })
        })
        .collect::<Result<Vec<_>, NnError>>()?;
    Ok(ParamStore::from_params(params))
}

pub(crate) fn read_f32(
    path: &Path,
    tensors: &SafeTensors<'_>,
    name: &str,
    shape: &[usize],
) -> Result<Vec<f32>, NnError> {
    let view = tensors.tensor(name).map_err(|_| NnError::MissingTensor {
        path: path.to_path_buf(),
        name: name.to_string(),
    })?;
    if view.dtype() != Dtype::F32 {
        return Err(NnError::WrongDtype {
            path: path.to_path_buf(),
            name: name.to_string(),
            found: format!("{:?}", view.dtype()),
        });
    }
    if view.shape() != shape {
        return Err(NnError::WrongShape {
            path: path.to_path_buf(),
            name: name.to_string(),
            expected: shape.to_vec(),
            found: view.shape().to_vec(),
        });
    }
    let data: Vec<f32> = view
        .data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    if data.iter().any(|v| !v.is_finite()) {
        return Err(NnError::NonFiniteTensor {
            path: path.to_path_buf(),
            name: name.to_string(),
        });
    }
    Ok(data)
}

/// Loads a model checkpoint, taking the architecture from its metadata.
pub fn load_checkpoint(path: &Path) -> Result<Checkpoint, NnError> {
    let bytes = read_file(path)?;
    let (tensors, metadata) = parse(path, &bytes)?;
    let config: ModelConfig = metadata_json(path, &metadata, CONFIG_KEY)?;
    config.validate().map_err(|e| NnError::Metadata {
        path: path.to_path_buf(),
        key: CONFIG_KEY.into(),
        reason: e.to_string(),
    })?;
    let normalisation: Normalisation = metadata_json(path, &metadata, NORMALISATION_KEY)?;
    normalisation
        .validate(&config)
        .map_err(|e| NnError::Metadata {
            path: path.to_path_buf(),
            key: NORMALISATION_KEY.into(),
            reason: e.to_string(),
        })?;
    let prior = metadata.get(PRIOR_KEY).cloned();
    check_prior(&config, prior.as_deref()).map_err(|reason| NnError::Metadata {
        path: path.to_path_buf(),
        key: PRIOR_KEY.into(),
        reason,
    })?;
    let params = read_params(path, &tensors, &config, &[])?;
    Ok(Checkpoint {
        config,
        normalisation,
        params,
        prior,
    })
}

/// Loads a checkpoint and checks that its architecture is `expected`.
pub fn load_checkpoint_for(path: &Path, expected: &ModelConfig) -> Result<Checkpoint, NnError> {
    let ckpt = load_checkpoint(path)?;
    if &ckpt.config != expected {
        return Err(NnError::ConfigMismatch {
            path: path.to_path_buf(),
            reason: format!(
                "file has {}, expected {}",
                ckpt.config.to_json(),
                expected.to_json()
            ),
        });
    }
    Ok(ckpt)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> ModelConfig {
        ModelConfig {
            d_model: 8,
            heads: 2,
            ff: 6,
            man_hidden: 5,
            ..ModelConfig::small()
        }
    }

    #[test]
    fn round_trip_is_bit_exact() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.safetensors");
        let c = tiny();
        let params = ParamStore::init(&c, 3);
        let norm = Normalisation {
            target_min: [-0.5, 0.1],
            target_max: [0.5, 7.25],
            ..Normalisation::identity(18)
        };
        save_checkpoint(&path, &c, &norm, &params).unwrap();
        let back = load_checkpoint_for(&path, &c).unwrap();
        assert_eq!(back.params, params);
        assert_eq!(back.normalisation, norm);
        let other = ModelConfig { modes: 3, ..c };
        assert!(matches!(
            load_checkpoint_for(&path, &other),
            Err(NnError::ConfigMismatch { .. })
        ));
    }

    fn write_with(
        path: &Path,
        c: &ModelConfig,
        edit: impl FnOnce(&mut Vec<(String, Vec<usize>, Vec<u8>)>),
    ) {
        let params = ParamStore::init(c, 3);
        let mut t: Vec<_> = params
            .iter()
            .map(|p| (p.name.clone(), p.shape.clone(), f32_bytes(&p.data)))
            .collect();
        edit(&mut t);
        let meta = HashMap::from([
            (CONFIG_KEY.to_string(), c.to_json()),
            (
                NORMALISATION_KEY.to_string(),
                serde_json::to_string(&Normalisation::identity(18)).unwrap(),
            ),
        ]);
        std::fs::write(path, serialise(&t, meta).unwrap()).unwrap();
    }

    #[test]
    fn bad_files_name_the_tensor() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.safetensors");
        let c = tiny();
        write_with(&path, &c, |t| {
            let i = t
                .iter()
                .position(|x| x.0 == "decoder_embedding.weight")
                .unwrap();
            t[i].1 = vec![2, 8];
            t[i].2 = f32_bytes(&[0.0; 16]);
        });
        let msg = load_checkpoint(&path).unwrap_err().to_string();
        assert!(
            msg.contains("decoder_embedding.weight")
                && msg.contains("[2, 8]")
                && msg.contains("[8, 2]"),
            "{msg}"
        );

        write_with(&path, &c, |t| t.retain(|x| x.0 != "rlc_trajectory_fc.bias"));
        let err = load_checkpoint(&path).unwrap_err();
        assert!(
            matches!(&err, NnError::MissingTensor { name, .. } if name == "rlc_trajectory_fc.bias"),
            "{err}"
        );

        write_with(&path, &c, |t| {
            t.push(("extra.weight".into(), vec![1], f32_bytes(&[1.0])))
        });
        assert!(matches!(
            load_checkpoint(&path),
            Err(NnError::UnexpectedTensor { .. })
        ));

        let good = dir.path().join("good.safetensors");
        save_checkpoint(
            &good,
            &c,
            &Normalisation::identity(18),
            &ParamStore::init(&c, 1),
        )
        .unwrap();
        let bytes = std::fs::read(&good).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 10]).unwrap();
        let err = load_checkpoint(&path).unwrap_err();
        assert!(matches!(err, NnError::CorruptCheckpoint { .. }), "{err}");
        assert!(err.to_string().contains("bad.safetensors"));
        std::fs::write(&path, &bytes[..5]).unwrap();
        assert!(matches!(
            load_checkpoint(&path),
            Err(NnError::CorruptCheckpoint { .. })
        ));
    }
}
