//! The closed set of differentiable ops (as candle's `op.rs`): every `Op` variant with the
//! inputs and saved values its backward pass needs, and the two lists of its inputs (the
//! differentiable ones, for the backward walk; every held tensor, for the iterative drop).
//! The forward of each op is in `ops/`, `fused.rs`, `attention.rs` or `embedded.rs`; its
//! backward arm in `backprop.rs`.

use std::sync::Arc;

use crate::ops::Reduction;
use crate::shape::{Shape, MAX_RANK};
use crate::tensor::Tensor;

/// Shapes of one (batched) matrix product, recorded for its backward pass.
#[derive(Clone, Copy, Debug)]
pub(crate) struct MatmulDims {
    pub batch: usize,
    pub a_rows: usize,
    pub a_cols: usize,
    pub b_rows: usize,
    pub b_cols: usize,
    pub m: usize,
    pub n: usize,
    pub trans_a: bool,
    pub trans_b: bool,
    pub a_batched: bool,
    pub b_batched: bool,
    /// First row of `b`'s storage used (`b_rows` rows from there): a row block of a weight.
    pub b_start: usize,
}

/// Every differentiable op with the inputs (and only the saved values) its backward needs.
/// Ops whose derivative is a function of their output (exp, tanh, sigmoid, sqrt, softmax,
/// log-softmax) read it from the output node itself instead of saving a copy.
pub(crate) enum Op {
    Add(Tensor, Tensor),
    Sub(Tensor, Tensor),
    Mul(Tensor, Tensor),
    Div(Tensor, Tensor),
    AddScalar(Tensor),
    MulScalar(Tensor, f32),
    Powf(Tensor, f32),
    Neg(Tensor),
    Exp(Tensor),
    Log(Tensor),
    Tanh(Tensor),
    Sigmoid(Tensor),
    Relu(Tensor),
    Sqrt(Tensor),
    /// Sum (times `scale`: 1 for sum, 1/count for mean) down to `keep`, the input shape with
    /// reduced dims set to 1.
    Sum {
        input: Tensor,
        keep: Shape,
        scale: f32,
    },
    /// `op(a) op(b)`, plus `bias` (the same row block as `b`'s) broadcast over rows when
    /// present (a fused linear layer).
    Matmul {
        a: Tensor,
        b: Tensor,
        dims: MatmulDims,
        bias: Option<Tensor>,
    },
    Reshape(Tensor),
    Permute {
        input: Tensor,
        perm: [usize; MAX_RANK],
    },
    Narrow {
        input: Tensor,
        axis: usize,
        start: usize,
    },
    Cat {
        inputs: Vec<Tensor>,
        axis: usize,
    },
    IndexSelect {
        input: Tensor,
        axis: usize,
        indices: Arc<[usize]>,
    },
    Gather {
        input: Tensor,
        axis: usize,
        indices: Arc<[usize]>,
    },
    MaskedFill {
        input: Tensor,
        mask: Tensor,
    },
    Dropout {
        input: Tensor,
        p: f32,
        seed: u64,
    },
    /// Plain or masked softmax over the last axis (an additive mask has no gradient).
    Softmax(Tensor),
    LogSoftmax(Tensor),
    CrossEntropy {
        logits: Tensor,
        targets: Arc<[usize]>,
        weights: Option<Arc<[f32]>>,
        lse: Arc<[f32]>,
        reduction: Reduction,
        scale: f32,
    },
    LayerNorm {
        input: Tensor,
        gamma: Tensor,
        beta: Tensor,
        /// `(mean, 1/std)` per row.
        stats: Arc<[f32]>,
    },
    BivariateNll {
        params: Tensor,
        targets: Tensor,
    },
    /// Fused multi-head attention; `weights` are the softmax outputs `[B, H, T, S]`.
    Attention {
        q: Tensor,
        k: Tensor,
        v: Tensor,
        dims: crate::attention::AttnDims,
        weights: Arc<[f32]>,
    },
    /// `[u, W_emb, b_emb, W, b]` of a folded embedded projection (`u` takes no gradient).
    EmbeddedProjection {
        inputs: [Tensor; 5],
        saved: Box<crate::embedded::Saved>,
    },
}

impl Op {
    /// Calls `f` on every differentiable input.
    pub(crate) fn for_each_input(&self, mut f: impl FnMut(&Tensor)) {
        match self {
            Op::Add(a, b) | Op::Sub(a, b) | Op::Mul(a, b) | Op::Div(a, b) => {
                f(a);
                f(b);
            }
            Op::Matmul { a, b, bias, .. } => {
                f(a);
                f(b);
                if let Some(c) = bias {
                    f(c);
                }
            }
            Op::AddScalar(x)
            | Op::MulScalar(x, _)
            | Op::Powf(x, _)
            | Op::Neg(x)
            | Op::Exp(x)
            | Op::Log(x)
            | Op::Tanh(x)
            | Op::Sigmoid(x)
            | Op::Relu(x)
            | Op::Sqrt(x)
            | Op::Reshape(x)
            | Op::Softmax(x)
            | Op::LogSoftmax(x) => f(x),
            Op::Sum { input, .. }
            | Op::Permute { input, .. }
            | Op::Narrow { input, .. }
            | Op::IndexSelect { input, .. }
            | Op::Gather { input, .. }
            | Op::MaskedFill { input, .. }
            | Op::Dropout { input, .. } => f(input),
            Op::Cat { inputs, .. } => inputs.iter().for_each(f),
            Op::CrossEntropy { logits, .. } => f(logits),
            Op::LayerNorm {
                input, gamma, beta, ..
            } => {
                f(input);
                f(gamma);
                f(beta);
            }
            Op::BivariateNll { params, .. } => f(params),
            Op::Attention { q, k, v, .. } => {
                f(q);
                f(k);
                f(v);
            }
            Op::EmbeddedProjection { inputs, .. } => inputs.iter().for_each(f),
        }
    }

    /// Moves every held tensor (constants included) into `out`, for the iterative drop.
    pub(crate) fn into_inputs(self, out: &mut Vec<Tensor>) {
        match self {
            Op::Add(a, b) | Op::Sub(a, b) | Op::Mul(a, b) | Op::Div(a, b) => {
                out.push(a);
                out.push(b);
            }
            Op::Matmul { a, b, bias, .. } => {
                out.push(a);
                out.push(b);
                out.extend(bias);
            }
            Op::AddScalar(x)
            | Op::MulScalar(x, _)
            | Op::Powf(x, _)
            | Op::Neg(x)
            | Op::Exp(x)
            | Op::Log(x)
            | Op::Tanh(x)
            | Op::Sigmoid(x)
            | Op::Relu(x)
            | Op::Sqrt(x)
            | Op::Reshape(x)
            | Op::Softmax(x)
            | Op::LogSoftmax(x) => out.push(x),
            Op::Sum { input, .. }
            | Op::Permute { input, .. }
            | Op::Narrow { input, .. }
            | Op::IndexSelect { input, .. }
            | Op::Gather { input, .. }
            | Op::Dropout { input, .. } => out.push(input),
            Op::MaskedFill { input, mask } => {
                out.push(input);
                out.push(mask);
            }
            Op::Cat { inputs, .. } => out.extend(inputs),
            Op::CrossEntropy { logits, .. } => out.push(logits),
            Op::LayerNorm {
                input, gamma, beta, ..
            } => {
                out.push(input);
                out.push(gamma);
                out.push(beta);
            }
            Op::BivariateNll { params, targets } => {
                out.push(params);
                out.push(targets);
            }
            Op::Attention { q, k, v, .. } => {
                out.push(q);
                out.push(k);
                out.push(v);
            }
            Op::EmbeddedProjection { inputs, .. } => out.extend(inputs),
        }
    }
}
