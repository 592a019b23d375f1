//! MMnTP (Mozaffari et al., RA-L 2023): the model, its losses and training loop, a fast
//! KV-cached inference path and PyTorch-compatible safetensors checkpoints.
//!
//! See `README.md` for the architecture and the API tour.

pub mod checkpoint;
pub mod config;
mod error;
pub mod infer;
mod kernels;
pub mod layers;
pub mod loss;
pub mod manoeuvre;
pub mod model;
pub mod optim;
pub mod params;
pub mod sample;
pub mod train;

pub use checkpoint::{
    load_checkpoint, load_checkpoint_for, save_checkpoint, save_checkpoint_with_prior, Checkpoint,
};
pub use config::{
    Anchor, ChangeTimeDecoding, Distances, ModelConfig, MtpWinner, Prior, TimeLoss, TrajNll,
    TrajReduction, Variant,
};
pub use error::NnError;
pub use infer::{Decoding, ModePrediction, Prediction, Predictor};
pub use manoeuvre::{DecodedMode, ManoeuvreVector};
pub use model::MmntpModel;
pub use params::{ParamStore, Prefix};
pub use sample::{Normalisation, TrainingSample};
pub use train::{LossPartSums, LossParts, TrainConfig, TrainEvent, Trainer};
