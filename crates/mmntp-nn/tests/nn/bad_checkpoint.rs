//! Bad checkpoints through the public loaders (issue #7): every way a file can be broken
//! is a typed `NnError` naming the file (and the tensor or metadata key), never a panic.

use crate::common;

use std::collections::HashMap;
use std::path::Path;

use mmntp_nn::{
    load_checkpoint, load_checkpoint_for, save_checkpoint, ModelConfig, NnError, Normalisation,
    ParamStore, TrainConfig, Trainer,
};
use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};

fn tiny() -> ModelConfig {
    common::tiny(1)
}

fn saved(dir: &Path) -> (std::path::PathBuf, ModelConfig) {
    let config = tiny();
    let path = dir.join("model.safetensors");
    save_checkpoint(
        &path,
        &config,
        &Normalisation::identity(config.features),
        &ParamStore::init(&config, 3),
    )
    .unwrap();
    (path, config)
}

/// The checkpoint at `path` rewritten with `edit` applied to its tensors (name -> shape,
/// bytes), metadata kept.
fn rewrite(path: &Path, out: &Path, edit: impl FnOnce(&mut Vec<(String, Vec<usize>, Vec<u8>)>)) {
    let bytes = std::fs::read(path).unwrap();
    let (_, meta) = SafeTensors::read_metadata(&bytes).unwrap();
    let metadata: Option<HashMap<String, String>> = meta.metadata().clone();
    let file = SafeTensors::deserialize(&bytes).unwrap();
    let mut tensors: Vec<(String, Vec<usize>, Vec<u8>)> = file
        .tensors()
        .into_iter()
        .map(|(name, view)| (name, view.shape().to_vec(), view.data().to_vec()))
        .collect();
    edit(&mut tensors);
    let views: Vec<(String, TensorView)> = tensors
        .iter()
        .map(|(n, shape, data)| {
            (
                n.clone(),
                TensorView::new(Dtype::F32, shape.clone(), data).unwrap(),
            )
        })
        .collect();
    std::fs::write(out, safetensors::serialize(views, &metadata).unwrap()).unwrap();
}

#[test]
fn every_prefix_of_a_checkpoint_is_an_error_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let (path, _) = saved(dir.path());
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.path().join("cut.safetensors");
    // Every length in the header, then every 97th into the tensor data.
    let lengths = (0..200.min(bytes.len())).chain((200..bytes.len()).step_by(97));
    for n in lengths {
        std::fs::write(&cut, &bytes[..n]).unwrap();
        let err = load_checkpoint(&cut)
            .err()
            .unwrap_or_else(|| panic!("{n} bytes loaded"));
        assert!(err.to_string().contains("cut.safetensors"), "{n}: {err}");
    }
}

#[test]
fn a_missing_tensor_and_a_wrong_shape_name_the_tensor() {
    let dir = tempfile::tempdir().unwrap();
    let (path, _) = saved(dir.path());
    let missing = dir.path().join("missing.safetensors");
    let mut removed = String::new();
    rewrite(&path, &missing, |t| removed = t.remove(0).0);
    match load_checkpoint(&missing) {
        Err(NnError::MissingTensor { name, path }) => {
            assert_eq!(name, removed);
            assert!(path.ends_with("missing.safetensors"));
        }
        other => panic!("{other:?}"),
    }
    let reshaped = dir.path().join("reshaped.safetensors");
    let mut flattened = String::new();
    rewrite(&path, &reshaped, |t| {
        let matrix = t.iter_mut().find(|(_, s, _)| s.len() == 2).unwrap();
        flattened = matrix.0.clone();
        matrix.1 = vec![matrix.1[0] * matrix.1[1]];
    });
    let err = load_checkpoint(&reshaped).unwrap_err();
    assert!(matches!(err, NnError::WrongShape { .. }), "{err}");
    assert!(err.to_string().contains(&flattened), "{err}");
}

#[test]
fn a_config_that_does_not_match_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let (path, config) = saved(dir.path());
    let other = ModelConfig { modes: 3, ..config };
    let err = load_checkpoint_for(&path, &other).unwrap_err();
    assert!(matches!(err, NnError::ConfigMismatch { .. }), "{err}");
    assert!(err.to_string().contains("model.safetensors"), "{err}");
}

#[test]
fn a_truncated_or_foreign_resume_state_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let config = tiny();
    let trainer = Trainer::new(
        &config,
        Normalisation::identity(config.features),
        TrainConfig::default(),
    )
    .unwrap();
    let state = dir.path().join("last.train.safetensors");
    trainer.save_state(&state).unwrap();
    let bytes = std::fs::read(&state).unwrap();
    std::fs::write(&state, &bytes[..bytes.len() - 40]).unwrap();
    let err = Trainer::resume(&state).unwrap_err();
    assert!(err.to_string().contains("last.train.safetensors"), "{err}");
    // A plain checkpoint is not a resume state: its Adam moments are absent.
    let (plain, _) = saved(dir.path());
    let err = Trainer::resume(&plain).unwrap_err();
    assert!(err.to_string().contains("model.safetensors"), "{err}");
}
