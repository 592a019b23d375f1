//! The encoder (eval mode) and the manoeuvre generator: run once per target, before decoding.

use faer::Par;

use super::Predictor;
use crate::kernels::{add_layer_norm, attention, linear, relu, AttentionInputs};

impl Predictor {
    /// The encoder (eval mode): memory `[B*obs_len, d]`.
    pub(super) fn encoder_memory(&self, windows: &[f32], b: usize) -> Vec<f32> {
        let c = &self.config;
        let (d, t) = (c.d_model, c.obs_len);
        let rows = b * t;
        let mut x = vec![0.0; rows * d];
        self.plan.enc_emb.apply(&mut x, windows, rows, self.par);
        for (i, row) in x.chunks_exact_mut(d).enumerate() {
            let p = &self.plan.pe[(i % t) * d..(i % t + 1) * d];
            for (v, pe) in row.iter_mut().zip(p) {
                *v += pe;
            }
        }
        let mut qkv = vec![0.0; rows * 3 * d];
        let mut att = vec![0.0; rows * d];
        let mut tmp = vec![0.0; rows * d];
        let mut hidden = vec![0.0; rows * c.ff];
        let mut scores = vec![0.0; t];
        for layer in &self.plan.enc {
            linear(
                &mut qkv,
                &x,
                rows,
                &layer.sa.in_w,
                &layer.sa.in_b,
                3 * d,
                d,
                self.par,
            );
            let inp = AttentionInputs {
                q: &qkv,
                q_stride: 3 * d,
                k: &qkv[d..],
                v: &qkv[2 * d..],
                kv_stride: 3 * d,
                kv_len: t,
            };
            attention(
                &mut att,
                &inp,
                b,
                t,
                0,
                false,
                |r| r,
                c.heads,
                c.head_dim(),
                &mut scores,
            );
            layer.sa.out.apply(&mut tmp, &att, rows, self.par);
            add_layer_norm(&mut x, &tmp, &layer.n1.g, &layer.n1.b, d, c.layer_norm_eps);
            layer.l1.apply(&mut hidden, &x, rows, self.par);
            relu(&mut hidden);
            layer.l2.apply(&mut tmp, &hidden, rows, self.par);
            add_layer_norm(&mut x, &tmp, &layer.n2.g, &layer.n2.b, d, c.layer_norm_eps);
        }
        x
    }

    /// The manoeuvre generator on the flattened memory: raw outputs `[B, 12N]`. Runs beside
    /// the cross-attention tables, so its products stay on one thread.
    pub(super) fn manoeuvre_outputs(&self, memory: &[f32], b: usize) -> Vec<f32> {
        let c = &self.config;
        let par = if self.threads > 1 { Par::Seq } else { self.par };
        let mut h = vec![0.0; b * c.man_hidden];
        self.plan.fc1.apply(&mut h, memory, b, par);
        relu(&mut h);
        let mut man = vec![0.0; b * self.plan.fc2.n_out];
        self.plan.fc2.apply(&mut man, &h, b, par);
        man
    }
}
