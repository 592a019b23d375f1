//! Which rows are decoded together: rows sharing a memory, a first input and the manoeuvres
//! so far are one group decoded once (item 3 of the [`super`] module doc), the two-thread
//! split of the rows balances the decoded row-steps, and the step loop feeds each step's
//! means back as the next inputs.

use faer::Par;

use super::cross::CrossTables;
use super::decoder::DecoderScratch;
use super::output::{gaussian_from_head, StepGaussian};
use super::{Decoding, Predictor};
use crate::config::{TrajNll, HEAD_OUTPUTS};

impl Predictor {
    /// [`Self::decode`] with the memory's cross-attention tables already built.
    ///
    /// Rows with the same memory, first input and manoeuvres before step `t` have the same
    /// decoder state at step `t` (each fed-back mean comes from the same state through the
    /// same head), so with the KV cache each such group is decoded once: all modes of a
    /// target share step 0, and modes that keep the current manoeuvre share the steps before
    /// they change. Each target's rows are sorted by their manoeuvre sequence so that every
    /// group is a run of adjacent rows.
    pub(super) fn decode_with_tables(
        &self,
        cross: &[CrossTables],
        first: &[[f32; 2]],
        step_manoeuvres: &[u8],
        memory_of: impl Fn(usize) -> usize + Copy + Send + Sync,
        decoding: Decoding,
    ) -> Vec<StepGaussian> {
        let tp = self.config.pred_len;
        let rows = first.len();
        let manoeuvres = |r: usize| &step_manoeuvres[r * tp..(r + 1) * tp];
        let mut order: Vec<usize> = (0..rows).collect();
        if decoding == Decoding::KvCache {
            order.sort_by(|&a, &b| {
                (memory_of(a), first[a][0].to_bits(), first[a][1].to_bits())
                    .cmp(&(memory_of(b), first[b][0].to_bits(), first[b][1].to_bits()))
                    .then_with(|| manoeuvres(a).cmp(manoeuvres(b)))
            });
        }
        let memories: Vec<usize> = order.iter().map(|&r| memory_of(r)).collect();
        let firsts: Vec<[f32; 2]> = order.iter().map(|&r| first[r]).collect();
        let sorted_manoeuvres: Vec<u8> =
            order.iter().flat_map(|&r| manoeuvres(r)).copied().collect();
        // parts[i]: the first step at which sorted rows i - 1 and i are decoded apart (a row
        // whose manoeuvres first differ at step j gets a different input at step j + 1; in
        // the position form the inputs never differ).
        let parts: Vec<usize> = (0..rows)
            .map(|i| {
                let (a, b) = (i.wrapping_sub(1), i);
                if i == 0
                    || decoding == Decoding::FullPrefix
                    || memories[a] != memories[b]
                    || firsts[a].map(f32::to_bits) != firsts[b].map(f32::to_bits)
                {
                    return 0;
                }
                if self.config.traj_nll == TrajNll::Position {
                    // Every input is the first: the rows never part.
                    return tp;
                }
                let (ma, mb) = (
                    &sorted_manoeuvres[a * tp..b * tp],
                    &sorted_manoeuvres[b * tp..],
                );
                ma.iter()
                    .zip(mb)
                    .position(|(x, y)| x != y)
                    .map_or(tp, |j| j + 1)
            })
            .collect();
        let sorted = if self.threads > 1 && rows >= 2 {
            // Two threads, each decoding a fixed range of rows: the result cannot depend on
            // timing. The split balances the decoded row-steps: a range's first row costs
            // `tp`, each further row `tp - parts[i]`.
            let mut prefix = vec![0usize; rows];
            for i in 1..rows {
                prefix[i] = prefix[i - 1] + tp - parts[i];
            }
            let cost = |lo: usize, hi: usize| tp + prefix[hi - 1] - prefix[lo];
            let split = (1..rows)
                .min_by_key(|&m| cost(0, m).max(cost(m, rows)))
                .expect("at least two rows");
            let (a, b) = rayon::join(
                || {
                    self.decode_rows(
                        cross,
                        &firsts[..split],
                        &sorted_manoeuvres[..split * tp],
                        &parts[..split],
                        |r| memories[r],
                        decoding,
                        Par::Seq,
                    )
                },
                || {
                    self.decode_rows(
                        cross,
                        &firsts[split..],
                        &sorted_manoeuvres[split * tp..],
                        &parts[split..],
                        |r| memories[r + split],
                        decoding,
                        Par::Seq,
                    )
                },
            );
            a.into_iter().chain(b).collect()
        } else {
            self.decode_rows(
                cross,
                &firsts,
                &sorted_manoeuvres,
                &parts,
                |r| memories[r],
                decoding,
                self.par,
            )
        };
        let mut out = vec![[0.0f32; 5]; rows * tp];
        for (k, &r) in order.iter().enumerate() {
            out[r * tp..(r + 1) * tp].copy_from_slice(&sorted[k * tp..(k + 1) * tp]);
        }
        out
    }

    /// Decodes `first.len()` rows; row `r` joins the group of row `r - 1` until step
    /// `parts[r]` (the first row of a range always leads its own group).
    #[allow(clippy::too_many_arguments)]
    pub(super) fn decode_rows(
        &self,
        cross: &[CrossTables],
        first: &[[f32; 2]],
        step_manoeuvres: &[u8],
        parts: &[usize],
        memory_of: impl Fn(usize) -> usize + Copy + Send + Sync,
        decoding: Decoding,
        par: Par,
    ) -> Vec<StepGaussian> {
        let c = &self.config;
        let (d, tp, to) = (c.d_model, c.pred_len, c.obs_len);
        let rows = first.len();
        let max_tokens = match decoding {
            Decoding::KvCache => rows,
            Decoding::FullPrefix => rows * tp,
        };
        let mut s = DecoderScratch {
            x: vec![0.0; max_tokens * d],
            qkv: vec![0.0; max_tokens * 3 * d],
            att: vec![0.0; max_tokens * d],
            tmp: vec![0.0; max_tokens * d],
            hidden: vec![0.0; max_tokens * c.ff],
            scores: vec![0.0; (tp.max(to)).max(max_tokens * c.heads * to)],
            y_cache: vec![0.0; rows * tp * 2],
            features: vec![0.0; max_tokens * c.heads * (tp + 2)],
            cache_k: vec![vec![0.0; rows * tp * d]; self.plan.dec.len()],
            cache_v: vec![vec![0.0; rows * tp * d]; self.plan.dec.len()],
        };
        // Decoder inputs of every row and step: the first is given, the rest fed back.
        let mut tokens = vec![0.0f32; rows * tp * 2];
        for (r, f) in first.iter().enumerate() {
            tokens[r * tp * 2..r * tp * 2 + 2].copy_from_slice(f);
        }
        let mut out = vec![[0.0f32; 5]; rows * tp];
        let mut input = vec![0.0f32; max_tokens * 2];
        let mut head_out = [0.0f32; HEAD_OUTPUTS];
        // `leaders`: the rows decoded at this step; `leader[r]`: the group row `r` is in;
        // `slot[r]`: that leader's index in `leaders`.
        let mut leaders: Vec<usize> = Vec::with_capacity(rows);
        let mut leader = vec![0usize; rows];
        let mut slot = vec![0usize; rows];
        for t in 0..tp {
            let (t0, tq) = match decoding {
                Decoding::KvCache => (t, 1),
                Decoding::FullPrefix => (0, t + 1),
            };
            leaders.clear();
            for r in 0..rows {
                if r == 0 || parts[r] <= t {
                    if r > 0 && parts[r] == t && t > 0 {
                        // Leaving its group: until now the group's leader held its cache.
                        let from = leader[r];
                        let span = |row: usize, w: usize| row * tp * w..(row * tp + t) * w;
                        for cache in s.cache_k.iter_mut().chain(s.cache_v.iter_mut()) {
                            cache.copy_within(span(from, d), r * tp * d);
                        }
                        s.y_cache.copy_within(span(from, 2), r * tp * 2);
                    }
                    leader[r] = r;
                    leaders.push(r);
                } else {
                    leader[r] = leader[r - 1];
                }
                slot[r] = leaders.len() - 1;
            }
            for (k, &r) in leaders.iter().enumerate() {
                for i in 0..tq {
                    let src = (r * tp + t0 + i) * 2;
                    input[(k * tq + i) * 2..(k * tq + i) * 2 + 2]
                        .copy_from_slice(&tokens[src..src + 2]);
                }
            }
            self.decoder_layers(&mut s, &input, cross, &leaders, t0, tq, memory_of, par);
            for r in 0..rows {
                let man = step_manoeuvres[r * tp + t] as usize;
                let k = slot[r];
                let last = &s.x[(k * tq + tq - 1) * d..(k * tq + tq) * d];
                let head = &self.plan.heads[man];
                for (o, v) in head_out.iter_mut().enumerate() {
                    *v = crate::kernels::dot(&head.w[o * d..(o + 1) * d], last) + head.b[o];
                }
                let mut g = gaussian_from_head(&head_out);
                let here = (r * tp + t) * 2;
                if c.cv_residual {
                    // The mean is an offset from this step's input.
                    g[0] += tokens[here];
                    g[1] += tokens[here + 1];
                }
                out[r * tp + t] = g;
                if t + 1 < tp {
                    // Paper: feed back the mean; position form: every input is the first.
                    let next = match c.traj_nll {
                        TrajNll::Paper => [g[0], g[1]],
                        TrajNll::Position => [tokens[here], tokens[here + 1]],
                    };
                    tokens[here + 2..here + 4].copy_from_slice(&next);
                }
            }
        }
        out
    }
}
