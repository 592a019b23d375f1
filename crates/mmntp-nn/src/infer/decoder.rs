//! One decoder step of every layer over the rows a step decodes: the token embedding, the
//! first layer's folded self-attention, the cached self-attention of the later layers, the
//! cross-attention tables and the feed-forward blocks.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

use super::cross::CrossTables;
use super::Predictor;
use crate::kernels::{add_layer_norm, attention, linear, relu, AttentionInputs};
use mmntp_tensor::simd::{rows_times_nk, NkOperands, FEW_ROWS};

/// Scratch buffers of one decoder run, allocated once per call.
pub(super) struct DecoderScratch {
    pub(super) x: Vec<f32>,
    pub(super) qkv: Vec<f32>,
    pub(super) att: Vec<f32>,
    pub(super) tmp: Vec<f32>,
    pub(super) hidden: Vec<f32>,
    pub(super) scores: Vec<f32>,
    /// Decoder inputs seen so far, `[rows, pred_len, 2]`.
    pub(super) y_cache: Vec<f32>,
    /// First-layer attention features `[tokens, H * pred_len + 2 H]`.
    pub(super) features: Vec<f32>,
    pub(super) cache_k: Vec<Vec<f32>>,
    pub(super) cache_v: Vec<Vec<f32>>,
}

impl Predictor {
    /// Causal self-attention of the first decoder layer through [`Self::first_out`]: the
    /// attention weights and the weighted inputs `ybar` replace the `d`-wide attended values,
    /// so the output projection is a `[H * (pred_len + 2), d]` product. Result in `out`.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn first_self_attention(
        &self,
        qkv: &[f32],
        cache_k: &[f32],
        y_cache: &[f32],
        features: &mut [f32],
        out: &mut [f32],
        rows: &[usize],
        tq: usize,
        t0: usize,
        par: Par,
    ) {
        let c = &self.config;
        let (d, tp, heads, hd) = (c.d_model, c.pred_len, c.heads, c.head_dim());
        let width = heads * (tp + 2);
        let scale = 1.0 / (hd as f32).sqrt();
        let n_tok = rows.len() * tq;
        // No token of this call sees a key past position t0 + tq - 1: the feature columns from
        // `used` on are zero for all of them, so the product skips them and their table rows.
        let used = 2 * heads + (t0 + tq) * heads;
        for (r, &row) in rows.iter().enumerate() {
            for i in 0..tq {
                let tok = r * tq + i;
                let n_keys = t0 + i + 1;
                let q = &qkv[tok * 3 * d..tok * 3 * d + d];
                let f = &mut features[tok * width..tok * width + used];
                f.fill(0.0);
                let (ybar_cols, weight_cols) = f.split_at_mut(2 * heads);
                for h in 0..heads {
                    // Head h's weight of key sk sits at column sk H + h.
                    let mut max = f32::NEG_INFINITY;
                    for sk in 0..n_keys {
                        let k = &cache_k[(row * tp + sk) * d + h * hd..][..hd];
                        let w = crate::kernels::dot(&q[h * hd..(h + 1) * hd], k) * scale;
                        weight_cols[sk * heads + h] = w;
                        max = max.max(w);
                    }
                    let mut total = 0.0;
                    for sk in 0..n_keys {
                        let w = &mut weight_cols[sk * heads + h];
                        *w = (*w - max).exp();
                        total += *w;
                    }
                    let mut ybar = [0.0f32; 2];
                    for sk in 0..n_keys {
                        let w = &mut weight_cols[sk * heads + h];
                        *w /= total;
                        ybar[0] += *w * y_cache[(row * tp + sk) * 2];
                        ybar[1] += *w * y_cache[(row * tp + sk) * 2 + 1];
                    }
                    ybar_cols[2 * h] = ybar[0];
                    ybar_cols[2 * h + 1] = ybar[1];
                }
            }
        }
        let bo = &self.plan.dec[0].sa.out.b;
        let out = &mut out[..n_tok * d];
        if n_tok <= FEW_ROWS {
            let operands = NkOperands {
                x: features,
                x_stride: width,
                w: &self.plan.first_out_t,
                w_stride: width,
                n_in: used,
            };
            rows_times_nk(out, n_tok, d, operands, Some(bo));
            return;
        }
        let lhs =
            MatRef::from_row_major_slice(&features[..n_tok * width], n_tok, width).subcols(0, used);
        let rhs = MatRef::from_row_major_slice(&self.plan.first_out_t, d, width)
            .subcols(0, used)
            .transpose();
        matmul(
            MatMut::from_row_major_slice_mut(out, n_tok, d),
            Accum::Replace,
            lhs,
            rhs,
            1.0f32,
            par,
        );
        for row in out.chunks_exact_mut(d) {
            for (v, b) in row.iter_mut().zip(bo) {
                *v += b;
            }
        }
    }

    /// Runs every decoder layer on `rows.len() x tq` new tokens at positions `t0..t0+tq`,
    /// token row `i` being decoder row `rows[i]` (whose keys, values and inputs the caches
    /// hold); writes their keys/values into the cache and leaves the result in `s.x`.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn decoder_layers(
        &self,
        s: &mut DecoderScratch,
        input: &[f32],
        cross: &[CrossTables],
        rows: &[usize],
        t0: usize,
        tq: usize,
        memory_of: impl Fn(usize) -> usize + Copy,
        par: Par,
    ) {
        let c = &self.config;
        let (d, tp) = (c.d_model, c.pred_len);
        let n_tok = rows.len() * tq;
        let (a0, a1) = self.plan.first_qkv_a_t.split_at(3 * d);
        let (e0, e1) = self.plan.emb_t.split_at(d);
        for (r, &row) in rows.iter().enumerate() {
            for i in 0..tq {
                let tok = r * tq + i;
                let (y0, y1) = (input[tok * 2], input[tok * 2 + 1]);
                let yc = (row * tp + t0 + i) * 2;
                s.y_cache[yc] = y0;
                s.y_cache[yc + 1] = y1;
                let shift = &self.plan.emb_shift[(t0 + i) * d..(t0 + i + 1) * d];
                let x = &mut s.x[tok * d..(tok + 1) * d];
                for (((v, w0), w1), sh) in x.iter_mut().zip(e0).zip(e1).zip(shift) {
                    *v = w0 * y0 + w1 * y1 + sh;
                }
                // The first layer's q and k straight from the 2-wide input (its values are
                // folded into `first_out`).
                let c = &self.plan.first_qkv_c[(t0 + i) * 3 * d..][..2 * d];
                let qk = &mut s.qkv[tok * 3 * d..][..2 * d];
                for (((v, w0), w1), cc) in qk.iter_mut().zip(a0).zip(a1).zip(c) {
                    *v = w0 * y0 + w1 * y1 + cc;
                }
            }
        }
        for (l, layer) in self.plan.dec.iter().enumerate() {
            let x = &mut s.x[..n_tok * d];
            if l > 0 {
                linear(
                    &mut s.qkv,
                    x,
                    n_tok,
                    &layer.sa.in_w,
                    &layer.sa.in_b,
                    3 * d,
                    d,
                    par,
                );
            }
            for (r, &row) in rows.iter().enumerate() {
                for i in 0..tq {
                    let src = &s.qkv[(r * tq + i) * 3 * d..(r * tq + i + 1) * 3 * d];
                    let dst = (row * tp + t0 + i) * d;
                    s.cache_k[l][dst..dst + d].copy_from_slice(&src[d..2 * d]);
                    if l > 0 {
                        s.cache_v[l][dst..dst + d].copy_from_slice(&src[2 * d..]);
                    }
                }
            }
            let inp = AttentionInputs {
                q: &s.qkv,
                q_stride: 3 * d,
                k: &s.cache_k[l],
                v: &s.cache_v[l],
                kv_stride: d,
                kv_len: tp,
            };
            if l == 0 {
                self.first_self_attention(
                    &s.qkv,
                    &s.cache_k[0],
                    &s.y_cache,
                    &mut s.features,
                    &mut s.tmp,
                    rows,
                    tq,
                    t0,
                    par,
                );
            } else {
                attention(
                    &mut s.att,
                    &inp,
                    rows.len(),
                    tq,
                    t0,
                    true,
                    |r| rows[r],
                    c.heads,
                    c.head_dim(),
                    &mut s.scores,
                );
                layer.sa.out.apply(&mut s.tmp, &s.att, n_tok, par);
            }
            add_layer_norm(
                x,
                &s.tmp[..n_tok * d],
                &layer.n1.g,
                &layer.n1.b,
                d,
                c.layer_norm_eps,
            );

            self.cross_attend(
                &mut s.tmp,
                x,
                &mut s.scores,
                &cross[l],
                rows.len(),
                tq,
                |r| memory_of(rows[r]),
                par,
            );
            add_layer_norm(
                x,
                &s.tmp[..n_tok * d],
                &layer.n2.g,
                &layer.n2.b,
                d,
                c.layer_norm_eps,
            );

            layer.l1.apply(&mut s.hidden, x, n_tok, par);
            relu(&mut s.hidden[..n_tok * c.ff]);
            layer.l2.apply(&mut s.tmp, &s.hidden, n_tok, par);
            add_layer_norm(
                x,
                &s.tmp[..n_tok * d],
                &layer.n3.g,
                &layer.n3.b,
                d,
                c.layer_norm_eps,
            );
        }
    }
}
