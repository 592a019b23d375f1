//! The plan of the decode: the weights of a built [`MmntpModel`] copied off its own layers
//! into the layouts the slice kernels read (so no parameter name is spelled here: they live in
//! `params.rs` and the layer constructors), and the first decoder layer's projections folded
//! through its 2-wide embedding once, at load time (the module doc of [`super`] has the
//! algebra).

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

use crate::config::ModelConfig;
use crate::kernels::{linear, positional_encoding};
use crate::layers::{DecoderLayer, EncoderLayer, LayerNorm, Linear, MultiheadAttention};
use crate::model::MmntpModel;

/// A `Linear` as `[out, in]` weight and bias.
pub(super) struct Lin {
    pub(super) w: Vec<f32>,
    pub(super) b: Vec<f32>,
    pub(super) n_out: usize,
    pub(super) n_in: usize,
}

impl From<&Linear> for Lin {
    fn from(l: &Linear) -> Self {
        let shape = l.weight.shape();
        Self {
            w: l.weight.to_vec(),
            b: l.bias.to_vec(),
            n_out: shape[0],
            n_in: shape[1],
        }
    }
}

impl Lin {
    pub(super) fn apply(&self, out: &mut [f32], x: &[f32], rows: usize, par: Par) {
        linear(out, x, rows, &self.w, &self.b, self.n_out, self.n_in, par);
    }
}

/// `m [rows, cols]` row-major, transposed to `[cols, rows]` row-major.
fn transposed(m: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut t = vec![0.0; m.len()];
    for r in 0..rows {
        for c in 0..cols {
            t[c * rows + r] = m[r * cols + c];
        }
    }
    t
}

/// A `LayerNorm`'s gain and bias.
pub(super) struct Norm {
    pub(super) g: Vec<f32>,
    pub(super) b: Vec<f32>,
}

impl From<&LayerNorm> for Norm {
    fn from(n: &LayerNorm) -> Self {
        Self {
            g: n.weight.to_vec(),
            b: n.bias.to_vec(),
        }
    }
}

/// Packed `[3d, d]` projection plus output projection, PyTorch `MultiheadAttention` layout.
pub(super) struct Attn {
    pub(super) in_w: Vec<f32>,
    pub(super) in_b: Vec<f32>,
    pub(super) out: Lin,
}

impl From<&MultiheadAttention> for Attn {
    fn from(a: &MultiheadAttention) -> Self {
        Self {
            in_w: a.in_proj_weight.to_vec(),
            in_b: a.in_proj_bias.to_vec(),
            out: Lin::from(&a.out_proj),
        }
    }
}

impl Attn {
    /// Rows `[part * d, (part + 1) * d)` of the packed projection (0 = q, 1 = k, 2 = v).
    pub(super) fn part(&self, part: usize, d: usize) -> (&[f32], &[f32]) {
        (
            &self.in_w[part * d * d..(part + 1) * d * d],
            &self.in_b[part * d..(part + 1) * d],
        )
    }
}

pub(super) struct EncLayer {
    pub(super) sa: Attn,
    pub(super) l1: Lin,
    pub(super) l2: Lin,
    pub(super) n1: Norm,
    pub(super) n2: Norm,
}

impl From<&EncoderLayer> for EncLayer {
    fn from(l: &EncoderLayer) -> Self {
        Self {
            sa: Attn::from(&l.self_attn),
            l1: Lin::from(&l.linear1),
            l2: Lin::from(&l.linear2),
            n1: Norm::from(&l.norm1),
            n2: Norm::from(&l.norm2),
        }
    }
}

pub(super) struct DecLayer {
    pub(super) sa: Attn,
    pub(super) ca: Attn,
    pub(super) l1: Lin,
    pub(super) l2: Lin,
    pub(super) n1: Norm,
    pub(super) n2: Norm,
    pub(super) n3: Norm,
}

impl From<&DecoderLayer> for DecLayer {
    fn from(l: &DecoderLayer) -> Self {
        Self {
            // The first layer's self-attention output is folded into `first_out` and every
            // layer's cross-attention output into the per-target tables.
            sa: Attn::from(&l.self_attn),
            ca: Attn::from(&l.multihead_attn),
            l1: Lin::from(&l.linear1),
            l2: Lin::from(&l.linear2),
            n1: Norm::from(&l.norm1),
            n2: Norm::from(&l.norm2),
            n3: Norm::from(&l.norm3),
        }
    }
}

/// The weights of one model laid out for the slice kernels, with the load-time folds.
pub(super) struct Plan {
    pub(super) enc_emb: Lin,
    pub(super) enc: Vec<EncLayer>,
    pub(super) dec: Vec<DecLayer>,
    pub(super) fc1: Lin,
    pub(super) fc2: Lin,
    pub(super) heads: Vec<Lin>,
    pub(super) pe: Vec<f32>,
    /// The first decoder layer's packed projection folded into the 2-wide embedding:
    /// `qkv = A y + c[t]` with `A = W_in W_emb` `[3d, 2]` and
    /// `c[t] = W_in (b_emb + pe[t]) + b_in` `[max_len, 3d]`.
    pub(super) first_qkv_c: Vec<f32>,
    /// `A` as two planes `[2, 3d]` (channel-major), and the decoder embedding's weight as
    /// `[2, d]`: the per-step loops then run over contiguous rows.
    pub(super) first_qkv_a_t: Vec<f32>,
    pub(super) emb_t: Vec<f32>,
    /// `b_emb + pe[t]`, `[max_len, d]`.
    pub(super) emb_shift: Vec<f32>,
    /// The first layer's self-attention output projection folded over the values: with
    /// `v_s = A_v y_s + c_v[s]`,
    /// `out = sum_{h,s} a[h,s] Wo_h c_v[s,h] + sum_h Wo_h A_v,h ybar_h + b_o`,
    /// `ybar_h = sum_s a[h,s] y_s`. Rows: `2 H` of `Wo_h A_v,h` (row `2 h + channel`),
    /// then `H * pred_len` of `Wo_h c_v[s,h]` (row `2 H + s H + h`, position-major, so that
    /// the first `t` steps only need the first `2 H + t H` rows); `[2 H + H * pred_len, d]`,
    /// kept transposed (`[d, 2 H + H * pred_len]`: the few-row kernel's weight layout, each
    /// output's row starting with the columns every step uses).
    pub(super) first_out_t: Vec<f32>,
}

impl Plan {
    /// The weights of `model`, laid out and folded for inference.
    pub(super) fn new(model: &MmntpModel) -> Self {
        let config = &model.config;
        let enc = model.encoder_layers.iter().map(EncLayer::from).collect();
        let mut dec: Vec<DecLayer> = model.decoder_layers.iter().map(DecLayer::from).collect();
        let d = config.d_model;
        let max_len = config.obs_len.max(config.pred_len);
        let pe = positional_encoding(max_len, d);
        let dec_emb = Lin::from(&model.decoder_embedding);
        let first: &DecLayer = &dec[0];
        // A^T [2, 3d] = W_emb^T [2, d] W_in^T.
        let emb_t: Vec<f32> = (0..2)
            .flat_map(|c| (0..d).map(move |j| (c, j)))
            .map(|(c, j)| dec_emb.w[j * 2 + c])
            .collect();
        let mut a_t = vec![0.0; 2 * 3 * d];
        linear(
            &mut a_t,
            &emb_t,
            2,
            &first.sa.in_w,
            &vec![0.0; 3 * d],
            3 * d,
            d,
            Par::Seq,
        );
        let first_qkv_a: Vec<f32> = (0..3 * d).flat_map(|o| [a_t[o], a_t[3 * d + o]]).collect();
        let shifted: Vec<f32> = (0..max_len * d).map(|i| pe[i] + dec_emb.b[i % d]).collect();
        let mut first_qkv_c = vec![0.0; max_len * 3 * d];
        linear(
            &mut first_qkv_c,
            &shifted,
            max_len,
            &first.sa.in_w,
            &first.sa.in_b,
            3 * d,
            d,
            Par::Seq,
        );
        let first_out = fold_first_out(config, first, &first_qkv_a, &first_qkv_c);
        let first_out_t = transposed(&first_out, first_out.len() / d, d);
        // Folded into the tables above: the first layer never projects its inputs itself.
        dec[0].sa.in_w = Vec::new();
        Self {
            enc_emb: Lin::from(&model.encoder_embedding),
            enc,
            dec,
            first_qkv_c,
            first_qkv_a_t: a_t,
            emb_t,
            emb_shift: shifted,
            first_out_t,
            // 7680 inputs, 7.5 MB: memory-bound for a few targets, where the few-row kernel
            // reads it once for all rows (2-3x faster than faer's matrix-vector path).
            fc1: Lin::from(&model.dec_man_fc1),
            fc2: Lin::from(&model.dec_man_fc2),
            heads: model.heads.iter().map(Lin::from).collect(),
            pe,
        }
    }
}

fn fold_first_out(c: &ModelConfig, first: &DecLayer, a: &[f32], cq: &[f32]) -> Vec<f32> {
    let (d, tp, heads, hd) = (c.d_model, c.pred_len, c.heads, c.head_dim());
    let wo = MatRef::from_row_major_slice(&first.sa.out.w, d, d);
    let mut table = vec![0.0; (heads * tp + 2 * heads) * d];
    // c_v [tp, d]: the value part of c at every position; A_v^T [2, d].
    let cv = MatRef::from_row_major_slice_with_stride(&cq[2 * d..], tp, d, 3 * d);
    let av_t: Vec<f32> = (0..2)
        .flat_map(|ch| (0..d).map(move |j| a[(2 * d + j) * 2 + ch]))
        .collect();
    let av_t = MatRef::from_row_major_slice(&av_t, 2, d);
    let (p_rows, q_rows) = table.split_at_mut(2 * heads * d);
    for h in 0..heads {
        let wo_h = wo.subcols(h * hd, hd).transpose();
        // Head h's rows 2H + s H + h for every s, computed contiguously and then spread
        // out (faer 0.24 wrote past the end of a strided destination view here).
        let mut head_rows = vec![0.0f32; tp * d];
        matmul(
            MatMut::from_row_major_slice_mut(&mut head_rows, tp, d),
            Accum::Replace,
            cv.subcols(h * hd, hd),
            wo_h,
            1.0f32,
            Par::Seq,
        );
        for (s_pos, row) in head_rows.chunks_exact(d).enumerate() {
            let dst = (s_pos * heads + h) * d;
            q_rows[dst..dst + d].copy_from_slice(row);
        }
        let dst = MatMut::from_row_major_slice_mut(&mut p_rows[h * 2 * d..(h + 1) * 2 * d], 2, d);
        matmul(
            dst,
            Accum::Replace,
            av_t.subcols(h * hd, hd),
            wo_h,
            1.0f32,
            Par::Seq,
        );
    }
    table
}
