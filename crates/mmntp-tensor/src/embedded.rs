//! A packed projection of embedded, position-encoded, dropped-out features, folded through
//! the embedding: `y = W dropout(W_emb u + b_emb + pe[pos]) + b` for raw features `u` with
//! few columns `k` (the first transformer layer's q/k/v projection of the model's inputs).
//!
//! Composed from primitives, the projection is a `[tokens, d] x [d, n]` product forward and
//! two more backward (weight and input gradients): the largest share of a one-layer model's
//! training work. But its input has rank at most `k + T` before dropout (`k` features plus
//! one shift per position), so with `A = W W_emb` and `P = W (b_emb + pe)`, exactly,
//!
//! ```text
//! y_t   = (A u_t + P[pos t] - sum_{j in D_t} z_tj W[:, j]) / (1 - p) + b
//! dW    = ((sum_t dy_t u_t^T) W_emb^T + sum_pos S_pos (b_emb + pe[pos])^T
//!          - sum_t sum_{j in D_t} z_tj dy_t e_j^T) / (1 - p),   S_pos = sum_{t at pos} dy_t
//! dW_emb = (W^T (sum_t dy_t u_t^T) - sum_t sum_{j in D_t} (W[:, j] . dy_t) e_j u_t^T) / (1 - p)
//! ```
//!
//! (`z_t` the embedded token before dropout, `D_t` its dropped entries, `db_emb` likewise
//! with `u_t` replaced by 1). The dense products shrink from inner size `d` to `k + T`, and
//! the dropped entries (a fraction `p`) cost axpys and dots along rows of `W^T`.
//!
//! The dropped-entry passes walk `n` in panels of [`BLOCK`] columns: `W^T` is stored panel
//! by panel (`[d, BLOCK]` contiguous each) and each panel of `dy` is copied out contiguous
//! first, so the rows a pass jumps between stay in L2 (rows of the plain `[d, n]` layout
//! sit 6 KiB apart, a stride that maps them onto a few cache sets and evicts them), and a
//! panel's accumulators stay in registers. They run on the calling thread, in a fixed
//! order: results never depend on the thread count.

use crate::op::Op;
use crate::rng::DropMask;
use crate::tensor::Tensor;
use crate::Shape;
use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

/// Columns of `n` per panel of the dropped-entry kernels: eight AVX2 registers of
/// accumulators, and 128 KiB of `W^T` (at `d = 512`) per panel.
pub(crate) const BLOCK: usize = 64;

/// The embedding, positions, dropout and projection of one [`Tensor::embedded_projection`].
#[derive(Clone, Copy, Debug)]
pub struct EmbeddedProjection<'a> {
    /// `W_emb`, `[d, k]` (an `nn.Linear(k, d)` weight).
    pub embedding_weight: &'a Tensor,
    /// `b_emb`, `[d]`.
    pub embedding_bias: &'a Tensor,
    /// Positional encodings, `[P, d]` with `P >= T`; a constant (no gradient flows into it).
    pub positions: &'a Tensor,
    /// Dropout `(p, seed)` on the embedded tokens `[B, T, d]`, as `.dropout(p, seed)` on them
    /// would apply it.
    pub dropout: Option<(f32, u64)>,
    /// `W`, `[n, d]` (a packed `in_proj_weight`).
    pub weight: &'a Tensor,
    /// `b`, `[n]`.
    pub bias: &'a Tensor,
}

#[derive(Clone, Copy, Debug)]
pub(crate) struct Dims {
    pub(crate) tokens: usize,
    /// Positions (tokens per batch item); token `i` sits at position `i % t`.
    pub(crate) t: usize,
    pub(crate) k: usize,
    pub(crate) d: usize,
    pub(crate) n: usize,
}

/// What the backward pass needs besides the op's inputs.
pub(crate) struct Saved {
    dims: Dims,
    /// `[W_emb^T; b_emb + pe[..T]]`, `[k + T, d]`: the rows the folded products use.
    lifted: Vec<f32>,
    dropped: Option<Dropped>,
}

/// The dropped entries of the embedded tokens, per token (CSR), with `W^T` for their passes.
pub(crate) struct Dropped {
    pub(crate) scale: f32,
    /// `W^T` by panels: `[ceil(n / BLOCK), d, BLOCK]`, zero past column `n`; a dropped
    /// entry `j` uses row `j` of every panel.
    pub(crate) panels: Vec<f32>,
    /// Entries `start[i]..start[i + 1]` belong to token `i`.
    pub(crate) start: Vec<usize>,
    pub(crate) feature: Vec<u32>,
    /// `z_tj`, the embedded value before dropout.
    pub(crate) value: Vec<f32>,
}

impl Drop for Saved {
    fn drop(&mut self) {
        if let Some(d) = &mut self.dropped {
            crate::pool::give(std::mem::take(&mut d.panels));
        }
    }
}

/// `dst (+)= alpha lhs · rhs`, on the rayon pool when large and allowed.
fn gemm(
    dst: MatMut<'_, f32>,
    accum: Accum,
    lhs: MatRef<'_, f32>,
    rhs: MatRef<'_, f32>,
    alpha: f32,
) {
    let work = lhs.nrows() * lhs.ncols() * rhs.ncols();
    if dst.nrows() == 0 || dst.ncols() == 0 {
        return;
    }
    let par = if work >= crate::matmul::PAR_MIN_FLOPS && crate::tensor::parallel_allowed() {
        Par::rayon(0)
    } else {
        Par::Seq
    };
    matmul(dst, accum, lhs, rhs, alpha, par);
}

fn rows(data: &[f32], rows: usize, cols: usize) -> MatRef<'_, f32> {
    MatRef::from_row_major_slice(data, rows, cols)
}

fn rows_mut(data: &mut [f32], rows: usize, cols: usize) -> MatMut<'_, f32> {
    MatMut::from_row_major_slice_mut(data, rows, cols)
}

pub(crate) fn panel_count(n: usize) -> usize {
    n.div_ceil(BLOCK)
}

/// `W [n, d]` transposed into panels of [`BLOCK`] columns (see [`Dropped::panels`]).
fn weight_panels(w: &[f32], n: usize, d: usize) -> Vec<f32> {
    let mut out = crate::pool::zeros(panel_count(n) * d * BLOCK);
    for (i, row) in w.chunks_exact(d.max(1)).enumerate().take(n) {
        let panel = &mut out[(i / BLOCK) * d * BLOCK..(i / BLOCK + 1) * d * BLOCK];
        for (j, &v) in row.iter().enumerate() {
            panel[j * BLOCK + i % BLOCK] = v;
        }
    }
    out
}

impl Tensor {
    /// `dropout(u W_emb^T + b_emb + pe[..T]) W^T + b` for raw features `u` (`self`,
    /// `[B, T, k]`, data: it must not need a gradient) in one op, `[B, T, n]`, computed and
    /// differentiated through the embedding (see the module docs): with few features `k`
    /// this costs a fraction of the composed `linear -> add -> dropout -> linear`, whose
    /// values and gradients (for `W`, `b`, `W_emb`, `b_emb`) it gives up to rounding, with
    /// the same dropout mask.
    ///
    /// The embedded tokens themselves (a model's residual path) are not produced: compute
    /// them with the ordinary ops and the same `(p, seed)`.
    #[track_caller]
    pub fn embedded_projection(&self, spec: &EmbeddedProjection<'_>) -> Tensor {
        let EmbeddedProjection {
            embedding_weight: w_emb,
            embedding_bias: b_emb,
            positions,
            dropout,
            weight,
            bias,
        } = *spec;
        assert!(
            self.rank() == 3,
            "embedded_projection: features must be [B, T, k], got {:?}",
            self.shape()
        );
        let (batch, t, k) = (self.dim(0), self.dim(1), self.dim(2));
        assert!(
            w_emb.rank() == 2 && w_emb.dim(1) == k && b_emb.shape() == [w_emb.dim(0)],
            "embedding_weight {:?} and embedding_bias {:?} do not embed {k} features \
             (expected [d, {k}] and [d])",
            w_emb.shape(),
            b_emb.shape()
        );
        let d = w_emb.dim(0);
        assert!(
            positions.rank() == 2 && positions.dim(1) == d && positions.dim(0) >= t,
            "embedded_projection: positions {:?} do not cover {t} positions of width {d}",
            positions.shape()
        );
        assert!(
            weight.rank() == 2 && weight.dim(1) == d && bias.shape() == [weight.dim(0)],
            "embedded_projection: weight {:?} and bias {:?} do not project width {d} \
             (expected [n, {d}] and [n])",
            weight.shape(),
            bias.shape()
        );
        let needs = [w_emb, b_emb, weight, bias]
            .iter()
            .any(|x| x.requires_grad());
        assert!(
            !(self.requires_grad() && crate::tensor::is_grad_enabled()),
            "embedded_projection: the features {:?} require a gradient, which this op does \
             not compute (compose linear -> add -> dropout -> linear instead)",
            self.shape()
        );
        if let Some((p, _)) = dropout {
            assert!(
                (0.0..1.0).contains(&p),
                "embedded_projection: dropout p = {p} must be in [0, 1)"
            );
        }
        let dropout = dropout.filter(|&(p, _)| p > 0.0);
        let n = weight.dim(0);
        let dims = Dims {
            tokens: batch * t,
            t,
            k,
            d,
            n,
        };
        let we = w_emb.data();
        let mut lifted = vec![0.0f32; (k + t) * d];
        for j in 0..d {
            for l in 0..k {
                lifted[l * d + j] = we[j * k + l];
            }
        }
        for (pos, row) in lifted[k * d..].chunks_exact_mut(d.max(1)).enumerate() {
            let pe = &positions.data()[pos * d..(pos + 1) * d];
            for ((r, &b), &e) in row.iter_mut().zip(b_emb.data()).zip(pe) {
                *r = b + e;
            }
        }
        // [A^T; P] = [W_emb^T; E] W^T: the projection of every feature and position.
        let mut folded = vec![0.0f32; (k + t) * n];
        gemm(
            rows_mut(&mut folded, k + t, n),
            Accum::Replace,
            rows(&lifted, k + t, d),
            rows(weight.data(), n, d).transpose(),
            1.0,
        );
        let mut y = crate::pool::take(dims.tokens * n);
        for (i, row) in y.chunks_exact_mut(n.max(1)).enumerate() {
            let p = &folded[(k + i % t) * n..(k + i % t + 1) * n];
            if dropout.is_some() {
                row.copy_from_slice(p);
            } else {
                row.iter_mut()
                    .zip(p.iter().zip(bias.data()))
                    .for_each(|(o, (&p, &b))| *o = p + b);
            }
        }
        gemm(
            rows_mut(&mut y, dims.tokens, n),
            Accum::Add,
            rows(self.data(), dims.tokens, k),
            rows(&folded[..k * n], k, n),
            1.0,
        );
        let dropped = dropout.map(|(p, seed)| {
            let dropped = find_dropped(self.data(), &lifted, dims, p, seed, weight.data());
            subtract_dropped(&mut y, &dropped, bias.data(), dims);
            dropped
        });
        let saved = Saved {
            dims,
            lifted,
            dropped,
        };
        Tensor::from_op(y, Shape::of(&[batch, t, n]), needs, || {
            Op::EmbeddedProjection {
                inputs: [
                    self.clone(),
                    w_emb.clone(),
                    b_emb.clone(),
                    weight.clone(),
                    bias.clone(),
                ],
                saved: Box::new(saved),
            }
        })
    }
}

/// The dropped entries of `z = u W_emb^T + b_emb + pe` under the mask of `(p, seed)` on the
/// flat `[tokens, d]` index, with their values `z_tj`.
fn find_dropped(u: &[f32], lifted: &[f32], dims: Dims, p: f32, seed: u64, w: &[f32]) -> Dropped {
    let Dims { tokens, t, k, d, n } = dims;
    let mask = DropMask::new(seed, p);
    let ones = vec![1.0f32; d];
    let mut kept = vec![0.0f32; d];
    let mut start = Vec::with_capacity(tokens + 1);
    let expected = (tokens as f32 * d as f32 * p * 1.2) as usize + 16;
    let mut feature = Vec::with_capacity(expected);
    let mut value = Vec::with_capacity(expected);
    start.push(0);
    for i in 0..tokens {
        // Kept entries come out as 1/(1-p) > 0, dropped ones as 0.
        mask.apply(i * d, &ones, &mut kept);
        let ui = &u[i * k..(i + 1) * k];
        let shift = &lifted[(k + i % t) * d..(k + i % t + 1) * d];
        for (j, _) in kept.iter().enumerate().filter(|(_, &m)| m == 0.0) {
            let mut z = shift[j];
            for (l, &x) in ui.iter().enumerate() {
                z += x * lifted[l * d + j];
            }
            feature.push(j as u32);
            value.push(z);
        }
        start.push(feature.len());
    }
    Dropped {
        scale: 1.0 / (1.0 - p),
        panels: weight_panels(w, n, d),
        start,
        feature,
        value,
    }
}

/// `y_t = (y_t - sum_{j in D_t} z_tj W^T[j]) / (1 - p) + b` for every token.
fn subtract_dropped(y: &mut [f32], dropped: &Dropped, bias: &[f32], dims: Dims) {
    crate::simd::dropped::dispatch_subtract(crate::simd::dropped::Subtract {
        y,
        dropped,
        bias,
        dims,
    })
}

/// The dropped entries regrouped by feature `j` (tokens ascending within each).
pub(crate) struct ByFeature {
    pub(crate) start: Vec<usize>,
    pub(crate) token: Vec<u32>,
    pub(crate) value: Vec<f32>,
}

fn by_feature(dropped: &Dropped, dims: Dims) -> ByFeature {
    let mut start = vec![0usize; dims.d + 1];
    for &j in &dropped.feature {
        start[j as usize + 1] += 1;
    }
    for j in 0..dims.d {
        start[j + 1] += start[j];
    }
    let mut next = start.clone();
    let total = dropped.feature.len();
    let mut token = vec![0u32; total];
    let mut value = vec![0.0f32; total];
    for i in 0..dims.tokens {
        for e in dropped.start[i]..dropped.start[i + 1] {
            let j = dropped.feature[e] as usize;
            token[next[j]] = i as u32;
            value[next[j]] = dropped.value[e];
            next[j] += 1;
        }
    }
    ByFeature {
        start,
        token,
        value,
    }
}

/// Per dropped entry `(t, j)` (in [`ByFeature`] order) `W^T[j] . dy_t` when `dots` is given;
/// `dW[:, j] -= scale sum_t z_tj dy_t` when `dw` is given.
fn backward_dropped(
    g: &[f32],
    dropped: &Dropped,
    groups: &ByFeature,
    dims: Dims,
    dots: Option<&mut [f32]>,
    dw: Option<&mut [f32]>,
) {
    crate::simd::dropped::dispatch_backward(crate::simd::dropped::Backward {
        g,
        dropped,
        groups,
        dims,
        dots,
        dw,
    })
}

/// Pushes the gradients of `W_emb`, `b_emb`, `W` and `b` (those that need one) for the output
/// gradient `g` `[tokens, n]`.
pub(crate) fn backward(
    inputs: &[Tensor; 5],
    saved: &Saved,
    g: &[f32],
    push: &mut dyn FnMut(&Tensor, Vec<f32>),
) {
    let [u, w_emb, b_emb, weight, bias] = inputs;
    let dims = saved.dims;
    let Dims { tokens, t, k, d, n } = dims;
    let scale = saved.dropped.as_ref().map_or(1.0, |x| x.scale);
    let wants_emb = w_emb.requires_grad() || b_emb.requires_grad();
    // [U^T dy; S_pos]: the output gradient seen by the feature and position rows.
    let mut lifted_grad = vec![0.0f32; (k + t) * n];
    let (by_features, by_positions) = lifted_grad.split_at_mut(k * n);
    for (i, gi) in g.chunks_exact(n.max(1)).enumerate() {
        let s = &mut by_positions[(i % t) * n..(i % t + 1) * n];
        s.iter_mut().zip(gi).for_each(|(s, &v)| *s += v);
    }
    let mut db = vec![0.0f32; n];
    for s in by_positions.chunks_exact(n.max(1)) {
        db.iter_mut().zip(s).for_each(|(a, &v)| *a += v);
    }
    if weight.requires_grad() || wants_emb {
        gemm(
            rows_mut(by_features, k, n),
            Accum::Replace,
            rows(u.data(), tokens, k).transpose(),
            rows(g, tokens, n),
            1.0,
        );
    }
    let groups = saved.dropped.as_ref().map(|x| (x, by_feature(x, dims)));
    let mut dots = groups
        .as_ref()
        .filter(|_| wants_emb)
        .map(|(_, grp)| vec![0.0f32; grp.token.len()]);
    if weight.requires_grad() {
        let mut dw = crate::pool::take(n * d);
        gemm(
            rows_mut(&mut dw, n, d),
            Accum::Replace,
            rows(&lifted_grad, k + t, n).transpose(),
            rows(&saved.lifted, k + t, d),
            scale,
        );
        if let Some((dropped, grp)) = &groups {
            backward_dropped(g, dropped, grp, dims, dots.as_deref_mut(), Some(&mut dw));
        }
        push(weight, dw);
    } else if let (Some((dropped, grp)), Some(dots)) = (&groups, dots.as_deref_mut()) {
        backward_dropped(g, dropped, grp, dims, Some(dots), None);
    }
    if wants_emb {
        // W^T [dy u^T | dy 1] through the mask: the embedding's share of the gradient.
        let mut dwe = vec![0.0f32; d * k];
        let mut dbe = vec![0.0f32; d];
        let wt = rows(weight.data(), n, d).transpose();
        gemm(
            rows_mut(&mut dwe, d, k),
            Accum::Replace,
            wt,
            rows(&lifted_grad[..k * n], k, n).transpose(),
            scale,
        );
        gemm(
            rows_mut(&mut dbe, d, 1),
            Accum::Replace,
            wt,
            rows(&db, n, 1),
            scale,
        );
        if let (Some((_, grp)), Some(dots)) = (&groups, &dots) {
            let u = u.data();
            for j in 0..d {
                for e in grp.start[j]..grp.start[j + 1] {
                    let c = scale * dots[e];
                    let i = grp.token[e] as usize;
                    dbe[j] -= c;
                    for l in 0..k {
                        dwe[j * k + l] -= c * u[i * k + l];
                    }
                }
            }
        }
        if w_emb.requires_grad() {
            push(w_emb, dwe);
        }
        if b_emb.requires_grad() {
            push(b_emb, dbe);
        }
    }
    if bias.requires_grad() {
        push(bias, db);
    }
}
