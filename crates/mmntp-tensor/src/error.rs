//! Typed errors for tensors built from outside data.

use thiserror::Error;

/// Errors returned by the fallible constructors (data coming from files, users, other crates).
///
/// Programmer errors inside a graph (mismatched shapes passed to an op) panic instead, naming
/// the op and both shapes, like candle and PyTorch.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum TensorError {
    /// The number of values does not match the product of the dimensions.
    #[error("tensor data has {len} values but shape {shape:?} needs {expected}")]
    LengthMismatch {
        len: usize,
        shape: Vec<usize>,
        expected: usize,
    },
    /// More dimensions than the fixed inline shape can hold.
    #[error("shape {shape:?} has rank {rank}, more than the supported {max}")]
    RankTooLarge {
        shape: Vec<usize>,
        rank: usize,
        max: usize,
    },
    /// A value is NaN or infinite where finite data is required.
    #[error("tensor `{name}` has a non-finite value {value} at flat index {index}")]
    NonFinite {
        name: String,
        index: usize,
        value: f32,
    },
}
