//! Autograd layers on `mmntp-tensor`, laid out exactly as their PyTorch namesakes
//! (`nn.Linear`, `nn.LayerNorm`, `nn.MultiheadAttention`, post-norm
//! `nn.TransformerEncoderLayer` / `nn.TransformerDecoderLayer` with ReLU).
//!
//! Each layer is built from its config and a [`ParamStore`] under a [`Prefix`] and reports its
//! parameters through `visit`, which yields the same dotted names as the `state_dict`.

use std::cell::Cell;

use mmntp_tensor::{AttentionSpec, Tensor};

use crate::params::{names, ParamStore, Prefix};

/// Visitor over named parameters.
pub type Visitor<'a> = dyn FnMut(String, &Tensor) + 'a;

/// Training-mode switch and the dropout seed stream of one forward pass.
#[derive(Debug)]
pub struct ForwardCtx {
    /// Training mode (dropout active).
    pub train: bool,
    /// Drop probability.
    pub p: f32,
    seed: u64,
    counter: Cell<u64>,
}

impl ForwardCtx {
    /// Eval mode: no dropout.
    pub fn eval() -> Self {
        Self {
            train: false,
            p: 0.0,
            seed: 0,
            counter: Cell::new(0),
        }
    }

    /// Training mode with dropout `p`; every dropout site draws its own seed from `seed`.
    pub fn train(p: f32, seed: u64) -> Self {
        Self {
            train: true,
            p,
            seed,
            counter: Cell::new(0),
        }
    }

    /// `x` with dropout applied in training mode.
    pub fn dropout(&self, x: &Tensor) -> Tensor {
        match self.next_dropout() {
            Some((p, seed)) => x.dropout(p, seed),
            None => x.clone(),
        }
    }

    /// `(p, seed)` of the next dropout site in training mode (the seed [`Self::dropout`]
    /// would use there), `None` in eval mode; for ops that apply dropout internally.
    pub fn next_dropout(&self) -> Option<(f32, u64)> {
        if !self.train || self.p == 0.0 {
            return None;
        }
        let k = self.counter.get();
        self.counter.set(k + 1);
        Some((self.p, splitmix(self.seed ^ splitmix(k))))
    }
}

/// SplitMix64 finaliser: decorrelates consecutive seeds.
pub(crate) fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn param(store: &ParamStore, name: &str) -> Tensor {
    let p = store
        .get(name)
        .unwrap_or_else(|| panic!("no parameter `{name}` in the store"));
    Tensor::param(p.data.clone(), &p.shape)
}

/// `nn.Linear`: `y = x W^T + b`, `W` is `[out, in]`.
#[derive(Clone, Debug)]
pub struct Linear {
    /// `[out, in]`.
    pub weight: Tensor,
    /// `[out]`.
    pub bias: Tensor,
}

impl Linear {
    /// Loads `prefix.weight` and `prefix.bias`.
    pub fn new(store: &ParamStore, prefix: &Prefix) -> Self {
        Self {
            weight: param(store, &prefix.name(names::WEIGHT)),
            bias: param(store, &prefix.name(names::BIAS)),
        }
    }

    /// `x [.., in] -> [.., out]`.
    pub fn forward(&self, x: &Tensor) -> Tensor {
        x.linear(&self.weight, &self.bias)
    }

    /// Reports `weight` and `bias`.
    pub fn visit(&self, prefix: &Prefix, f: &mut Visitor<'_>) {
        f(prefix.name(names::WEIGHT), &self.weight);
        f(prefix.name(names::BIAS), &self.bias);
    }
}

/// `nn.LayerNorm` over the last axis.
#[derive(Clone, Debug)]
pub struct LayerNorm {
    /// Gain `[d]`.
    pub weight: Tensor,
    /// Shift `[d]`.
    pub bias: Tensor,
    /// Variance epsilon.
    pub eps: f32,
}

impl LayerNorm {
    /// Loads `prefix.weight` and `prefix.bias`.
    pub fn new(store: &ParamStore, prefix: &Prefix, eps: f32) -> Self {
        Self {
            weight: param(store, &prefix.name(names::WEIGHT)),
            bias: param(store, &prefix.name(names::BIAS)),
            eps,
        }
    }

    /// Normalises the last axis.
    pub fn forward(&self, x: &Tensor) -> Tensor {
        x.layer_norm(&self.weight, &self.bias, self.eps)
    }

    /// Reports `weight` and `bias`.
    pub fn visit(&self, prefix: &Prefix, f: &mut Visitor<'_>) {
        f(prefix.name(names::WEIGHT), &self.weight);
        f(prefix.name(names::BIAS), &self.bias);
    }
}

/// Shape of a multi-head attention block.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AttentionConfig {
    /// Model width.
    pub d_model: usize,
    /// Heads (divides `d_model`).
    pub heads: usize,
}

impl Default for AttentionConfig {
    fn default() -> Self {
        Self {
            d_model: 512,
            heads: 8,
        }
    }
}

/// `nn.MultiheadAttention` (batch first) with the packed `in_proj_weight [3d, d]`.
#[derive(Clone, Debug)]
pub struct MultiheadAttention {
    /// q, k, v projections stacked: `[3d, d]`.
    pub in_proj_weight: Tensor,
    /// `[3d]`.
    pub in_proj_bias: Tensor,
    /// Output projection.
    pub out_proj: Linear,
    /// Shape.
    pub config: AttentionConfig,
}

impl MultiheadAttention {
    /// Loads the block under `prefix`.
    pub fn new(config: AttentionConfig, store: &ParamStore, prefix: &Prefix) -> Self {
        Self {
            in_proj_weight: param(store, &prefix.name(names::IN_PROJ_WEIGHT)),
            in_proj_bias: param(store, &prefix.name(names::IN_PROJ_BIAS)),
            out_proj: Linear::new(store, &prefix.pp(names::OUT_PROJ)),
            config,
        }
    }

    /// Self-attention when `memory` is `None`, else cross-attention over `memory [B, S, d]`.
    /// `mask` is additive `[T, S]` (`-inf` hides a key). Dropout acts on the attention weights.
    ///
    /// One fused attention op reads q, k and v in place from the packed projection (self) or
    /// from the query and the packed key/value projections (cross, which multiplies by row
    /// blocks of `in_proj_weight` and `in_proj_bias` without copying them).
    pub fn forward(
        &self,
        x: &Tensor,
        memory: Option<&Tensor>,
        mask: Option<&Tensor>,
        ctx: &ForwardCtx,
    ) -> Tensor {
        let d = self.config.d_model;
        let spec = AttentionSpec {
            d,
            heads: self.config.heads,
            mask,
            dropout: ctx.next_dropout(),
        };
        match memory {
            None => {
                let qkv = x.linear(&self.in_proj_weight, &self.in_proj_bias);
                self.attend(&qkv, &spec)
            }
            Some(mem) => {
                let (w, b) = (&self.in_proj_weight, &self.in_proj_bias);
                let q = x.linear_rows(w, b, 0, d);
                let kv = mem.linear_rows(w, b, d, 2 * d);
                let attended = Tensor::attention((&q, 0), (&kv, 0), (&kv, d), &spec);
                self.out_proj.forward(&attended)
            }
        }
    }

    /// Self-attention given the packed projection `qkv [B, T, 3d]` of its input, computed
    /// elsewhere (the model folds the first layer's through the embedding); otherwise as
    /// [`Self::forward`] with `memory = None`.
    pub fn forward_with_qkv(
        &self,
        qkv: &Tensor,
        mask: Option<&Tensor>,
        ctx: &ForwardCtx,
    ) -> Tensor {
        let spec = AttentionSpec {
            d: self.config.d_model,
            heads: self.config.heads,
            mask,
            dropout: ctx.next_dropout(),
        };
        self.attend(qkv, &spec)
    }

    fn attend(&self, qkv: &Tensor, spec: &AttentionSpec<'_>) -> Tensor {
        let d = self.config.d_model;
        let attended = Tensor::attention((qkv, 0), (qkv, d), (qkv, 2 * d), spec);
        self.out_proj.forward(&attended)
    }

    /// Reports the four tensors under `prefix`.
    pub fn visit(&self, prefix: &Prefix, f: &mut Visitor<'_>) {
        f(prefix.name(names::IN_PROJ_WEIGHT), &self.in_proj_weight);
        f(prefix.name(names::IN_PROJ_BIAS), &self.in_proj_bias);
        self.out_proj.visit(&prefix.pp(names::OUT_PROJ), f);
    }
}

/// Shape of a transformer layer; `Default` is PyTorch's (`d 512, 8 heads, ff 2048`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TransformerLayerConfig {
    /// Model width.
    pub d_model: usize,
    /// Heads.
    pub heads: usize,
    /// Feed-forward width.
    pub ff: usize,
    /// LayerNorm epsilon.
    pub eps: f32,
}

impl Default for TransformerLayerConfig {
    fn default() -> Self {
        Self {
            d_model: 512,
            heads: 8,
            ff: 2048,
            eps: 1e-5,
        }
    }
}

impl TransformerLayerConfig {
    fn attention(&self) -> AttentionConfig {
        AttentionConfig {
            d_model: self.d_model,
            heads: self.heads,
        }
    }
}

/// Feed-forward `linear2(dropout(relu(linear1(x))))`.
fn feed_forward(l1: &Linear, l2: &Linear, x: &Tensor, ctx: &ForwardCtx) -> Tensor {
    l2.forward(&ctx.dropout(&l1.forward(x).relu()))
}

/// Post-norm `nn.TransformerEncoderLayer` (ReLU, `norm_first = False`).
#[derive(Clone, Debug)]
pub struct EncoderLayer {
    /// Self-attention.
    pub self_attn: MultiheadAttention,
    /// First feed-forward projection.
    pub linear1: Linear,
    /// Second feed-forward projection.
    pub linear2: Linear,
    /// After the attention block.
    pub norm1: LayerNorm,
    /// After the feed-forward block.
    pub norm2: LayerNorm,
}

impl EncoderLayer {
    /// Loads the layer under `prefix`.
    pub fn new(config: TransformerLayerConfig, store: &ParamStore, prefix: &Prefix) -> Self {
        Self {
            self_attn: MultiheadAttention::new(
                config.attention(),
                store,
                &prefix.pp(names::SELF_ATTN),
            ),
            linear1: Linear::new(store, &prefix.pp(names::LINEAR1)),
            linear2: Linear::new(store, &prefix.pp(names::LINEAR2)),
            norm1: LayerNorm::new(store, &prefix.pp(names::NORM1), config.eps),
            norm2: LayerNorm::new(store, &prefix.pp(names::NORM2), config.eps),
        }
    }

    /// `x = norm1(x + drop(sa(x))); x = norm2(x + drop(ff(x)))`.
    pub fn forward(&self, x: &Tensor, ctx: &ForwardCtx) -> Tensor {
        let sa = self.self_attn.forward(x, None, None, ctx);
        self.finish(x, &sa, ctx)
    }

    /// [`Self::forward`] with the self-attention's packed projection `qkv [B, T, 3d]` of `x`
    /// given instead of computed here (see [`MultiheadAttention::forward_with_qkv`]).
    pub fn forward_from(&self, x: &Tensor, qkv: &Tensor, ctx: &ForwardCtx) -> Tensor {
        let sa = self.self_attn.forward_with_qkv(qkv, None, ctx);
        self.finish(x, &sa, ctx)
    }

    /// Everything after the self-attention `sa` of `x`.
    fn finish(&self, x: &Tensor, sa: &Tensor, ctx: &ForwardCtx) -> Tensor {
        let x = self.norm1.forward(&x.add(&ctx.dropout(sa)));
        self.norm2.forward(&x.add(&ctx.dropout(&feed_forward(
            &self.linear1,
            &self.linear2,
            &x,
            ctx,
        ))))
    }

    /// Reports every parameter in `state_dict` order.
    pub fn visit(&self, prefix: &Prefix, f: &mut Visitor<'_>) {
        self.self_attn.visit(&prefix.pp(names::SELF_ATTN), f);
        self.linear1.visit(&prefix.pp(names::LINEAR1), f);
        self.linear2.visit(&prefix.pp(names::LINEAR2), f);
        self.norm1.visit(&prefix.pp(names::NORM1), f);
        self.norm2.visit(&prefix.pp(names::NORM2), f);
    }
}

/// Post-norm `nn.TransformerDecoderLayer` (ReLU): causal self-attention, cross-attention,
/// feed-forward.
#[derive(Clone, Debug)]
pub struct DecoderLayer {
    /// Causal self-attention.
    pub self_attn: MultiheadAttention,
    /// Cross-attention over the encoder outputs.
    pub multihead_attn: MultiheadAttention,
    /// First feed-forward projection.
    pub linear1: Linear,
    /// Second feed-forward projection.
    pub linear2: Linear,
    /// After self-attention.
    pub norm1: LayerNorm,
    /// After cross-attention.
    pub norm2: LayerNorm,
    /// After the feed-forward block.
    pub norm3: LayerNorm,
}

impl DecoderLayer {
    /// Loads the layer under `prefix`.
    pub fn new(config: TransformerLayerConfig, store: &ParamStore, prefix: &Prefix) -> Self {
        Self {
            self_attn: MultiheadAttention::new(
                config.attention(),
                store,
                &prefix.pp(names::SELF_ATTN),
            ),
            multihead_attn: MultiheadAttention::new(
                config.attention(),
                store,
                &prefix.pp(names::MULTIHEAD_ATTN),
            ),
            linear1: Linear::new(store, &prefix.pp(names::LINEAR1)),
            linear2: Linear::new(store, &prefix.pp(names::LINEAR2)),
            norm1: LayerNorm::new(store, &prefix.pp(names::NORM1), config.eps),
            norm2: LayerNorm::new(store, &prefix.pp(names::NORM2), config.eps),
            norm3: LayerNorm::new(store, &prefix.pp(names::NORM3), config.eps),
        }
    }

    /// `x [B, T, d]`, `memory [B, S, d]`, `causal_mask [T, T]`.
    pub fn forward(
        &self,
        x: &Tensor,
        memory: &Tensor,
        causal_mask: &Tensor,
        ctx: &ForwardCtx,
    ) -> Tensor {
        let sa = self.self_attn.forward(x, None, Some(causal_mask), ctx);
        self.finish(x, &sa, memory, ctx)
    }

    /// [`Self::forward`] with the self-attention's packed projection `qkv [B, T, 3d]` of `x`
    /// given instead of computed here (see [`MultiheadAttention::forward_with_qkv`]).
    pub fn forward_from(
        &self,
        x: &Tensor,
        qkv: &Tensor,
        memory: &Tensor,
        causal_mask: &Tensor,
        ctx: &ForwardCtx,
    ) -> Tensor {
        let sa = self.self_attn.forward_with_qkv(qkv, Some(causal_mask), ctx);
        self.finish(x, &sa, memory, ctx)
    }

    /// Everything after the self-attention `sa` of `x`.
    fn finish(&self, x: &Tensor, sa: &Tensor, memory: &Tensor, ctx: &ForwardCtx) -> Tensor {
        let x = self.norm1.forward(&x.add(&ctx.dropout(sa)));
        let ca = self.multihead_attn.forward(&x, Some(memory), None, ctx);
        let x = self.norm2.forward(&x.add(&ctx.dropout(&ca)));
        self.norm3.forward(&x.add(&ctx.dropout(&feed_forward(
            &self.linear1,
            &self.linear2,
            &x,
            ctx,
        ))))
    }

    /// Reports every parameter in `state_dict` order.
    pub fn visit(&self, prefix: &Prefix, f: &mut Visitor<'_>) {
        self.self_attn.visit(&prefix.pp(names::SELF_ATTN), f);
        self.multihead_attn
            .visit(&prefix.pp(names::MULTIHEAD_ATTN), f);
        self.linear1.visit(&prefix.pp(names::LINEAR1), f);
        self.linear2.visit(&prefix.pp(names::LINEAR2), f);
        self.norm1.visit(&prefix.pp(names::NORM1), f);
        self.norm2.visit(&prefix.pp(names::NORM2), f);
        self.norm3.visit(&prefix.pp(names::NORM3), f);
    }
}
