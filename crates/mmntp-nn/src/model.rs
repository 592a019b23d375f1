//! The MMnTP network on the autograd tensor core (SPEC section 2): encoder, manoeuvre
//! generator, shared decoder and the three manoeuvre-specific heads.

use mmntp_tensor::{EmbeddedProjection, Tensor};

use crate::config::{ModelConfig, HEAD_OUTPUTS, MANOEUVRE_CLASSES};
use crate::kernels::positional_encoding;
use crate::layers::{
    DecoderLayer, EncoderLayer, ForwardCtx, Linear, MultiheadAttention, TransformerLayerConfig,
    Visitor,
};
use crate::params::{names, Param, ParamStore, Prefix, HEAD_NAMES};

/// Whether the first encoder and decoder layers take their self-attention's packed q/k/v
/// projection straight from the raw inputs ([`Tensor::embedded_projection`], folded through
/// the embedding and the positional encoding) instead of from the embedded tokens.
///
/// Both give the same values and gradients up to rounding, and consume the same dropout
/// seeds. The fold replaces products of inner size `d` by ones of inner size
/// `features + positions` (plus the dropped entries): it pays for batches of more than a few
/// windows at widths well above the feature count (the paper's preset), not for tiny models.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum InputFold {
    /// Fold where the estimated work is smaller (see [`fold_pays`]).
    #[default]
    Auto,
    /// Fold whenever the inputs take no gradient (tests of the fold itself).
    Always,
    /// Never fold.
    Never,
}

/// Whether computing a `[tokens, d] x [d, n]` projection of embedded `features` through the
/// embedding costs less than the product itself. Per output column, the composed product
/// costs `tokens d` multiply-adds (forward and each of the two backward products); the fold
/// `(features + positions) d` for the folded weights, `tokens features` for the product with
/// the raw features and about three times `p tokens d` for the dropped entries (axpys and
/// dots along rows of `W^T`, which run at about a third of a GEMM's rate).
pub fn fold_pays(tokens: usize, positions: usize, features: usize, d: usize, p: f32) -> bool {
    let fold = ((features + positions) * d + tokens * features) as f64
        + 3.0 * p as f64 * (tokens * d) as f64;
    fold < (tokens * d) as f64
}

/// The differentiable model; parameters are tensor-core leaves named as the `state_dict`.
#[derive(Clone, Debug)]
pub struct MmntpModel {
    /// Architecture.
    pub config: ModelConfig,
    /// Whether the first layers' self-attention projections are folded through the
    /// embeddings.
    pub input_fold: InputFold,
    /// `Linear(features, d)`.
    pub encoder_embedding: Linear,
    /// Post-norm encoder layers.
    pub encoder_layers: Vec<EncoderLayer>,
    /// `Linear(2, d)`.
    pub decoder_embedding: Linear,
    /// Post-norm decoder layers.
    pub decoder_layers: Vec<DecoderLayer>,
    /// `Linear(obs_len * d, man_hidden)`.
    pub dec_man_fc1: Linear,
    /// `Linear(man_hidden, 12 N)`.
    pub dec_man_fc2: Linear,
    /// LK, RLC, LLC heads, `Linear(d, 5)` each.
    pub heads: Vec<Linear>,
    pe: Tensor,
    causal_mask: Tensor,
}

impl MmntpModel {
    /// Builds the model from a store made for `config`.
    pub fn new(config: &ModelConfig, store: &ParamStore) -> Self {
        let layer = TransformerLayerConfig {
            d_model: config.d_model,
            heads: config.heads,
            ff: config.ff,
            eps: config.layer_norm_eps,
        };
        let root = Prefix::root();
        let tp = config.pred_len;
        let mut mask = vec![0.0f32; tp * tp];
        for i in 0..tp {
            for j in i + 1..tp {
                mask[i * tp + j] = f32::NEG_INFINITY;
            }
        }
        let max_len = config.obs_len.max(config.pred_len);
        Self {
            config: config.clone(),
            input_fold: InputFold::Auto,
            encoder_embedding: Linear::new(store, &root.pp(names::ENCODER_EMBEDDING)),
            encoder_layers: (0..config.layers)
                .map(|i| EncoderLayer::new(layer, store, &names::encoder_layer(i)))
                .collect(),
            decoder_embedding: Linear::new(store, &root.pp(names::DECODER_EMBEDDING)),
            decoder_layers: (0..config.layers)
                .map(|i| DecoderLayer::new(layer, store, &names::decoder_layer(i)))
                .collect(),
            dec_man_fc1: Linear::new(store, &root.pp(names::DEC_MAN_FC1)),
            dec_man_fc2: Linear::new(store, &root.pp(names::DEC_MAN_FC2)),
            heads: HEAD_NAMES
                .iter()
                .map(|h| Linear::new(store, &root.pp(h)))
                .collect(),
            pe: Tensor::new(
                positional_encoding(max_len, config.d_model),
                &[max_len, config.d_model],
            ),
            causal_mask: Tensor::new(mask, &[tp, tp]),
        }
    }

    /// Visits every parameter in `state_dict` order with its dotted name.
    pub fn visit(&self, f: &mut Visitor<'_>) {
        let root = Prefix::root();
        self.encoder_embedding
            .visit(&root.pp(names::ENCODER_EMBEDDING), f);
        for (i, l) in self.encoder_layers.iter().enumerate() {
            l.visit(&names::encoder_layer(i), f);
        }
        self.decoder_embedding
            .visit(&root.pp(names::DECODER_EMBEDDING), f);
        for (i, l) in self.decoder_layers.iter().enumerate() {
            l.visit(&names::decoder_layer(i), f);
        }
        self.dec_man_fc1.visit(&root.pp(names::DEC_MAN_FC1), f);
        self.dec_man_fc2.visit(&root.pp(names::DEC_MAN_FC2), f);
        for (h, name) in self.heads.iter().zip(HEAD_NAMES) {
            h.visit(&root.pp(name), f);
        }
    }

    /// `(name, tensor)` of every parameter in `state_dict` order.
    pub fn params(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::new();
        self.visit(&mut |name, t| out.push((name, t.clone())));
        out
    }

    /// Mutable handles on every parameter, in the order of [`Self::params`] (for optimisers).
    pub fn params_mut(&mut self) -> Vec<&mut Tensor> {
        let mut out: Vec<&mut Tensor> = Vec::new();
        fn push_linear<'a>(l: &'a mut Linear, out: &mut Vec<&'a mut Tensor>) {
            out.push(&mut l.weight);
            out.push(&mut l.bias);
        }
        push_linear(&mut self.encoder_embedding, &mut out);
        for l in &mut self.encoder_layers {
            let EncoderLayer {
                self_attn,
                linear1,
                linear2,
                norm1,
                norm2,
            } = l;
            out.push(&mut self_attn.in_proj_weight);
            out.push(&mut self_attn.in_proj_bias);
            push_linear(&mut self_attn.out_proj, &mut out);
            push_linear(linear1, &mut out);
            push_linear(linear2, &mut out);
            for n in [norm1, norm2] {
                out.push(&mut n.weight);
                out.push(&mut n.bias);
            }
        }
        push_linear(&mut self.decoder_embedding, &mut out);
        for l in &mut self.decoder_layers {
            let DecoderLayer {
                self_attn,
                multihead_attn,
                linear1,
                linear2,
                norm1,
                norm2,
                norm3,
            } = l;
            for a in [self_attn, multihead_attn] {
                out.push(&mut a.in_proj_weight);
                out.push(&mut a.in_proj_bias);
                push_linear(&mut a.out_proj, &mut out);
            }
            push_linear(linear1, &mut out);
            push_linear(linear2, &mut out);
            for n in [norm1, norm2, norm3] {
                out.push(&mut n.weight);
                out.push(&mut n.bias);
            }
        }
        push_linear(&mut self.dec_man_fc1, &mut out);
        push_linear(&mut self.dec_man_fc2, &mut out);
        for h in &mut self.heads {
            push_linear(h, &mut out);
        }
        out
    }

    /// The current values as a plain store (checkpoints, the inference path).
    pub fn to_store(&self) -> ParamStore {
        let params = self
            .params()
            .into_iter()
            .map(|(name, t)| Param {
                name,
                shape: t.shape().to_vec(),
                data: t.to_vec(),
            })
            .collect();
        ParamStore::from_params(params)
    }

    /// `dropout(embedding(u) + pe)` for raw inputs `u [B, T, k]`, and, when folding is on
    /// for them, the packed self-attention projection `first` of it computed through the
    /// embedding with the same dropout mask.
    fn embed(
        &self,
        embedding: &Linear,
        u: &Tensor,
        first: Option<&MultiheadAttention>,
        ctx: &ForwardCtx,
    ) -> (Tensor, Option<Tensor>) {
        let dropout = ctx.next_dropout();
        let z = embedding.forward(u).add(&self.pe.narrow(0, 0, u.dim(1)));
        let x = match dropout {
            Some((p, seed)) => z.dropout(p, seed),
            None => z,
        };
        let data = !(u.requires_grad() && mmntp_tensor::is_grad_enabled());
        let fold = data
            && match self.input_fold {
                InputFold::Never => false,
                InputFold::Always => true,
                InputFold::Auto => fold_pays(
                    u.dim(0) * u.dim(1),
                    u.dim(1),
                    u.dim(2),
                    self.config.d_model,
                    dropout.map_or(0.0, |(p, _)| p),
                ),
            };
        let qkv = first.filter(|_| fold).map(|attn| {
            u.embedded_projection(&EmbeddedProjection {
                embedding_weight: &embedding.weight,
                embedding_bias: &embedding.bias,
                positions: &self.pe,
                dropout,
                weight: &attn.in_proj_weight,
                bias: &attn.in_proj_bias,
            })
        });
        (x, qkv)
    }

    /// Encoder and manoeuvre generator: `inputs [B, obs_len, features]` to
    /// `(memory [B, obs_len, d], manoeuvre output [B, 12 N])`.
    pub fn encode(&self, inputs: &Tensor, ctx: &ForwardCtx) -> (Tensor, Tensor) {
        let first = self.encoder_layers.first().map(|l| &l.self_attn);
        let (mut x, mut qkv) = self.embed(&self.encoder_embedding, inputs, first, ctx);
        for layer in &self.encoder_layers {
            x = match qkv.take() {
                Some(qkv) => layer.forward_from(&x, &qkv, ctx),
                None => layer.forward(&x, ctx),
            };
        }
        let b = inputs.dim(0);
        let flat = x.reshape(&[b, self.config.obs_len * self.config.d_model]);
        let man = self
            .dec_man_fc2
            .forward(&self.dec_man_fc1.forward(&flat).relu());
        (x, man)
    }

    /// Decoder with all three heads: `decoder_inputs [B, T, 2]` to raw head outputs
    /// `[B, T, 3, 5]` (`r0..r4` per head; see [`gaussian_params`]).
    pub fn decode(&self, memory: &Tensor, decoder_inputs: &Tensor, ctx: &ForwardCtx) -> Tensor {
        let (b, t) = (decoder_inputs.dim(0), decoder_inputs.dim(1));
        let first = self.decoder_layers.first().map(|l| &l.self_attn);
        let (mut x, mut qkv) = self.embed(&self.decoder_embedding, decoder_inputs, first, ctx);
        let mask = if t == self.config.pred_len {
            self.causal_mask.clone()
        } else {
            self.causal_mask.narrow(0, 0, t).narrow(1, 0, t)
        };
        for layer in &self.decoder_layers {
            x = match qkv.take() {
                Some(qkv) => layer.forward_from(&x, &qkv, memory, &mask, ctx),
                None => layer.forward(&x, memory, &mask, ctx),
            };
        }
        // The three heads as one [15, d] projection.
        let w: Vec<&Tensor> = self.heads.iter().map(|h| &h.weight).collect();
        let bias: Vec<&Tensor> = self.heads.iter().map(|h| &h.bias).collect();
        let raw = x.linear(&Tensor::cat(&w, 0), &Tensor::cat(&bias, 0));
        raw.reshape(&[b, t, MANOEUVRE_CLASSES, HEAD_OUTPUTS])
    }
}

/// Raw head outputs `[..., 5]` to `[mu_lat, mu_long, sigma_lat, sigma_long, rho]`
/// (`r1, r0, exp r3, exp r2, tanh r4`: the reference's channel order).
pub fn gaussian_params(raw: &Tensor) -> Tensor {
    let ax = raw.rank() - 1;
    Tensor::cat(
        &[
            &raw.narrow(ax, 1, 1),
            &raw.narrow(ax, 0, 1),
            &raw.narrow(ax, 3, 1).exp(),
            &raw.narrow(ax, 2, 1).exp(),
            &raw.narrow(ax, 4, 1).tanh(),
        ],
        ax,
    )
}
