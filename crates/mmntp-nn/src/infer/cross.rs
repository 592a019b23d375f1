//! Cross-attention against the fixed encoder memory, folded into per-target tables (item 2 of
//! the [`super`] module doc): built once per call for every layer, then read at every step.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

use super::plan::DecLayer;
use super::Predictor;
use crate::kernels::linear;
use mmntp_tensor::simd::{rows_times_kn, rows_times_nk, NkOperands, FEW_ROWS};

/// Cross-attention of one decoder layer folded into per-target tables (the memory is fixed):
/// `score[h, s] = x . G[h, s] + g0[h, s]` with `G[h, s] = Wq_h^T K[s, h]`, and the attended
/// output projected `sum_{h,s} a[h, s] U[h, s] + b_o` with `U[h, s] = Wo_h V[s, h]`.
pub(super) struct CrossTables {
    /// `G` per target, `[B, H * S, d]`.
    g: Vec<f32>,
    /// `[B, H * S]`.
    g0: Vec<f32>,
    /// `[B, H * S, d]`.
    u: Vec<f32>,
    /// Output-projection bias `[d]`.
    bo: Vec<f32>,
}

impl Predictor {
    /// Cross-attention tables of the memory: once per target and layer.
    pub(super) fn all_cross_tables(&self, memory: &[f32], b: usize) -> Vec<CrossTables> {
        self.plan
            .dec
            .iter()
            .map(|layer| self.cross_tables(layer, memory, b))
            .collect()
    }

    /// Folds one layer's cross-attention projections into per-target tables.
    pub(super) fn cross_tables(&self, layer: &DecLayer, memory: &[f32], b: usize) -> CrossTables {
        let c = &self.config;
        let (d, s_len, heads, hd) = (c.d_model, c.obs_len, c.heads, c.head_dim());
        let hs = heads * s_len;
        let (wq, bq) = layer.ca.part(0, d);
        let (wk, bk) = layer.ca.part(1, d);
        let (wv, bv) = layer.ca.part(2, d);
        let wo = MatRef::from_row_major_slice(&layer.ca.out.w, d, d);
        // The score side (keys, G, g0) and the output side (values, U) are independent: one
        // per thread, each with sequential products.
        let par = if self.threads > 1 { Par::Seq } else { self.par };
        let score_side = || {
            let mut k = vec![0.0; b * s_len * d];
            linear(&mut k, memory, b * s_len, wk, bk, d, d, par);
            let mut g = vec![0.0; hs * d];
            let mut gs = Vec::with_capacity(b * hs * d);
            let mut g0 = vec![0.0; b * hs];
            for t in 0..b {
                let kt = &k[t * s_len * d..(t + 1) * s_len * d];
                let k_mat = MatRef::from_row_major_slice(kt, s_len, d);
                for h in 0..heads {
                    // G_h [S, d] = K[:, h] [S, hd] x Wq[h rows] [hd, d].
                    let wq_h =
                        MatRef::from_row_major_slice(&wq[h * hd * d..(h + 1) * hd * d], hd, d);
                    let rows = h * s_len * d..(h + 1) * s_len * d;
                    matmul(
                        MatMut::from_row_major_slice_mut(&mut g[rows], s_len, d),
                        Accum::Replace,
                        k_mat.subcols(h * hd, hd),
                        wq_h,
                        1.0f32,
                        Par::Seq,
                    );
                    for (s, key) in kt.chunks_exact(d).enumerate() {
                        g0[t * hs + h * s_len + s] =
                            crate::kernels::dot(&bq[h * hd..(h + 1) * hd], &key[h * hd..][..hd]);
                    }
                }
                gs.extend_from_slice(&g);
            }
            (gs, g0)
        };
        let output_side = || {
            let mut v = vec![0.0; b * s_len * d];
            linear(&mut v, memory, b * s_len, wv, bv, d, d, par);
            let mut u = vec![0.0; b * hs * d];
            for t in 0..b {
                let vt =
                    MatRef::from_row_major_slice(&v[t * s_len * d..(t + 1) * s_len * d], s_len, d);
                for h in 0..heads {
                    // U_h [S, d] = V[:, h] [S, hd] x Wo[:, h]^T [hd, d].
                    let rows = (t * hs + h * s_len) * d..(t * hs + (h + 1) * s_len) * d;
                    matmul(
                        MatMut::from_row_major_slice_mut(&mut u[rows], s_len, d),
                        Accum::Replace,
                        vt.subcols(h * hd, hd),
                        wo.subcols(h * hd, hd).transpose(),
                        1.0f32,
                        Par::Seq,
                    );
                }
            }
            u
        };
        let ((g, g0), u) = self.join(score_side, output_side);
        CrossTables {
            g,
            g0,
            u,
            bo: layer.ca.out.b.clone(),
        }
    }

    /// Cross-attention of `rows x tq` tokens `x` through the folded tables into `out`
    /// (output projection and its bias included). Rows sharing a memory must be adjacent.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn cross_attend(
        &self,
        out: &mut [f32],
        x: &[f32],
        scores: &mut [f32],
        tables: &CrossTables,
        rows: usize,
        tq: usize,
        memory_of: impl Fn(usize) -> usize,
        par: Par,
    ) {
        let c = &self.config;
        let (d, s_len, heads) = (c.d_model, c.obs_len, c.heads);
        let hs = heads * s_len;
        let scale = 1.0 / (c.head_dim() as f32).sqrt();
        let bo = &tables.bo;
        let mut r0 = 0;
        while r0 < rows {
            let t = memory_of(r0);
            let mut r1 = r0 + 1;
            while r1 < rows && memory_of(r1) == t {
                r1 += 1;
            }
            let n = (r1 - r0) * tq;
            let xs = &x[r0 * tq * d..r1 * tq * d];
            let g = &tables.g[t * hs * d..(t + 1) * hs * d];
            let sc = &mut scores[..n * hs];
            if n <= FEW_ROWS {
                let operands = NkOperands {
                    x: xs,
                    x_stride: d,
                    w: g,
                    w_stride: d,
                    n_in: d,
                };
                rows_times_nk(sc, n, hs, operands, None);
            } else {
                matmul(
                    MatMut::from_row_major_slice_mut(sc, n, hs),
                    Accum::Replace,
                    MatRef::from_row_major_slice(xs, n, d),
                    MatRef::from_row_major_slice(g, hs, d).transpose(),
                    1.0f32,
                    par,
                );
            }
            let g0 = &tables.g0[t * hs..(t + 1) * hs];
            for row in sc.chunks_exact_mut(hs) {
                for (head, z) in row.chunks_exact_mut(s_len).zip(g0.chunks_exact(s_len)) {
                    let mut max = f32::NEG_INFINITY;
                    for (v, z0) in head.iter_mut().zip(z) {
                        *v = (*v + z0) * scale;
                        max = max.max(*v);
                    }
                    let mut total = 0.0;
                    for v in head.iter_mut() {
                        *v = (*v - max).exp();
                        total += *v;
                    }
                    for v in head.iter_mut() {
                        *v /= total;
                    }
                }
            }
            let u = &tables.u[t * hs * d..(t + 1) * hs * d];
            let dst = &mut out[r0 * tq * d..r1 * tq * d];
            if n <= FEW_ROWS {
                rows_times_kn(dst, sc, hs, n, u, hs, d, Some(bo));
            } else {
                matmul(
                    MatMut::from_row_major_slice_mut(dst, n, d),
                    Accum::Replace,
                    MatRef::from_row_major_slice(sc, n, hs),
                    MatRef::from_row_major_slice(u, hs, d),
                    1.0f32,
                    par,
                );
                for row in dst.chunks_exact_mut(d) {
                    for (v, b) in row.iter_mut().zip(bo) {
                        *v += b;
                    }
                }
            }
            r0 = r1;
        }
    }
}
