//! mmntp-tensor: row-major contiguous `f32` tensors with reverse-mode autograd.
//!
//! - [`Tensor`] is an `Arc` handle (cheap clone, `Send + Sync`) over shared storage and a
//!   shape. Every op returns a new contiguous tensor; `reshape`, `detach` and `to_param`
//!   share storage (zero-copy), `permute`/`transpose`/`narrow`/`cat` copy.
//! - A closed set of ops (the private `op::Op` enum), each with a hand-written backward; matrix
//!   products go through faer on zero-copy views.
//! - [`Tensor::backward`] returns a [`GradStore`] of leaf gradients keyed by [`TensorId`].
//! - [`no_grad`] switches recording off (per thread); ops record only when an input needs a
//!   gradient.
//!
//! See `README.md` in this crate for the API cheat-sheet.

// Kernels walk several parallel buffers by one index; iterator chains would hide that.
#![allow(clippy::needless_range_loop)]

mod attention;
mod backprop;
mod embedded;
mod error;
mod fused;
mod matmul;
mod op;
mod ops;
mod pool;
mod rng;
mod shape;
pub mod simd;
mod tensor;

pub use attention::AttentionSpec;
pub use backprop::GradStore;
pub use embedded::EmbeddedProjection;
pub use error::TensorError;
pub use fused::{NLL_RHO_MAX, NLL_SIGMA_MIN};
pub use ops::Reduction;
pub use shape::{Shape, MAX_RANK};
pub use tensor::{is_grad_enabled, no_grad, sequential, NoGradGuard, Tensor, TensorId};

pub use simd::vectorised;

#[cfg(test)]
mod send_sync {
    fn assert_send_sync<T: Send + Sync>() {}
    #[test]
    fn tensor_and_grads_are_send_sync() {
        assert_send_sync::<super::Tensor>();
        assert_send_sync::<super::GradStore>();
    }
}
