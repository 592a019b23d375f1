//! The crate's error type: every failure names the file, tensor or sample it concerns.

use std::path::PathBuf;

/// Errors of `mmntp-nn`.
#[derive(Debug, thiserror::Error)]
pub enum NnError {
    /// An invalid model or training configuration.
    #[error("invalid configuration: {0}")]
    Config(String),
    /// Reading or writing a file failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The file is not a readable safetensors checkpoint (truncated, bad header, ...).
    #[error(
        "{}: not an mmntp checkpoint, or a corrupt or truncated one (a `.safetensors` file \
         that `mmntp train` writes; the reader says: {reason})",
        path.display()
    )]
    CorruptCheckpoint {
        /// The file.
        path: PathBuf,
        /// What the parser found.
        reason: String,
    },
    /// A required metadata entry is absent or unreadable.
    #[error("{}: metadata `{key}`: {reason}", path.display())]
    Metadata {
        /// The file.
        path: PathBuf,
        /// The metadata key.
        key: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The checkpoint's config differs from the one asked for.
    #[error("{}: config mismatch: {reason}", path.display())]
    ConfigMismatch {
        /// The file.
        path: PathBuf,
        /// Which fields differ.
        reason: String,
    },
    /// A tensor the model needs is not in the file.
    #[error("{}: missing tensor `{name}`", path.display())]
    MissingTensor {
        /// The file.
        path: PathBuf,
        /// The tensor name.
        name: String,
    },
    /// The file holds a tensor the model does not have.
    #[error("{}: unexpected tensor `{name}`", path.display())]
    UnexpectedTensor {
        /// The file.
        path: PathBuf,
        /// The tensor name.
        name: String,
    },
    /// A tensor has the wrong shape.
    #[error("{}: tensor `{name}` has shape {found:?}, expected {expected:?}", path.display())]
    WrongShape {
        /// The file.
        path: PathBuf,
        /// The tensor name.
        name: String,
        /// The shape the model needs.
        expected: Vec<usize>,
        /// The shape in the file.
        found: Vec<usize>,
    },
    /// A tensor is not stored as little-endian f32.
    #[error("{}: tensor `{name}` has dtype {found}, expected F32", path.display())]
    WrongDtype {
        /// The file.
        path: PathBuf,
        /// The tensor name.
        name: String,
        /// The dtype in the file.
        found: String,
    },
    /// A tensor holds NaN or infinity.
    #[error("{}: tensor `{name}` holds a non-finite value", path.display())]
    NonFiniteTensor {
        /// The file.
        path: PathBuf,
        /// The tensor name.
        name: String,
    },
    /// A sample or inference input is malformed.
    #[error("sample {index}: {reason}")]
    InvalidSample {
        /// Index of the sample in its list.
        index: usize,
        /// What is wrong.
        reason: String,
    },
    /// Training produced a non-finite loss or gradient; the last good checkpoint is kept.
    #[error("training diverged at epoch {epoch}, step {step}: non-finite {what}")]
    Diverged {
        /// Epoch (0-based).
        epoch: usize,
        /// Global optimiser step.
        step: u64,
        /// `loss` or `gradient of <parameter>`.
        what: String,
    },
}
