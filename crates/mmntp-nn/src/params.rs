//! Named parameters: the one list of names and shapes (PyTorch `state_dict` order), their
//! PyTorch-default seeded initialisation, and a plain store of f32 values.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::{ModelConfig, HEAD_OUTPUTS};

/// Builds dotted parameter names (`transformer_encoder.layers.0.self_attn`).
#[derive(Clone, Debug, Default)]
pub struct Prefix(String);

impl Prefix {
    /// The empty prefix.
    pub fn root() -> Self {
        Self(String::new())
    }

    /// This prefix extended by one path segment.
    pub fn pp(&self, segment: impl std::fmt::Display) -> Self {
        if self.0.is_empty() {
            Self(segment.to_string())
        } else {
            Self(format!("{}.{segment}", self.0))
        }
    }

    /// The full name of the leaf `name` under this prefix.
    pub fn name(&self, leaf: &str) -> String {
        self.pp(leaf).0
    }
}

/// Every segment of the PyTorch `state_dict` names (SPEC section 7), spelled once:
/// [`param_specs`], the layer constructors and their `visit` build every name from these,
/// and inference reads the weights off the built layers, so a renamed module is one edit.
pub mod names {
    use super::Prefix;

    /// `Linear(features, d)`.
    pub const ENCODER_EMBEDDING: &str = "encoder_embedding";
    /// `Linear(2, d)`.
    pub const DECODER_EMBEDDING: &str = "decoder_embedding";
    /// The manoeuvre generator's hidden layer.
    pub const DEC_MAN_FC1: &str = "dec_man_fc1";
    /// The manoeuvre generator's output layer.
    pub const DEC_MAN_FC2: &str = "dec_man_fc2";
    /// The encoder stack.
    pub const TRANSFORMER_ENCODER: &str = "transformer_encoder";
    /// The decoder stack.
    pub const TRANSFORMER_DECODER: &str = "transformer_decoder";
    /// A stack's list of layers.
    pub const LAYERS: &str = "layers";
    /// A layer's self-attention.
    pub const SELF_ATTN: &str = "self_attn";
    /// A decoder layer's cross-attention.
    pub const MULTIHEAD_ATTN: &str = "multihead_attn";
    /// Feed-forward input layer.
    pub const LINEAR1: &str = "linear1";
    /// Feed-forward output layer.
    pub const LINEAR2: &str = "linear2";
    /// Post-norm after self-attention.
    pub const NORM1: &str = "norm1";
    /// Post-norm after cross-attention (decoder) or feed-forward (encoder).
    pub const NORM2: &str = "norm2";
    /// Decoder post-norm after feed-forward.
    pub const NORM3: &str = "norm3";
    /// Attention output projection.
    pub const OUT_PROJ: &str = "out_proj";
    /// Packed q/k/v projection weight `[3d, d]`.
    pub const IN_PROJ_WEIGHT: &str = "in_proj_weight";
    /// Packed q/k/v projection bias `[3d]`.
    pub const IN_PROJ_BIAS: &str = "in_proj_bias";
    /// `Linear` / `LayerNorm` weight.
    pub const WEIGHT: &str = "weight";
    /// `Linear` / `LayerNorm` bias.
    pub const BIAS: &str = "bias";

    /// `transformer_encoder.layers.{i}`.
    pub fn encoder_layer(i: usize) -> Prefix {
        Prefix::root().pp(TRANSFORMER_ENCODER).pp(LAYERS).pp(i)
    }

    /// `transformer_decoder.layers.{i}`.
    pub fn decoder_layer(i: usize) -> Prefix {
        Prefix::root().pp(TRANSFORMER_DECODER).pp(LAYERS).pp(i)
    }
}

/// PyTorch's default initialiser of one tensor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Init {
    /// `nn.Linear` weight: Kaiming-uniform with `a = sqrt 5`, i.e. `U(-1/sqrt(fan_in), 1/sqrt(fan_in))`.
    LinearWeight { fan_in: usize },
    /// `nn.Linear` bias: `U(-1/sqrt(fan_in), 1/sqrt(fan_in))`.
    LinearBias { fan_in: usize },
    /// `MultiheadAttention.in_proj_weight`: Xavier-uniform over the packed `[3d, d]` matrix.
    XavierUniform { fan_in: usize, fan_out: usize },
    /// Zeros (attention biases, LayerNorm bias).
    Zeros,
    /// Ones (LayerNorm weight).
    Ones,
}

/// Name, shape and initialiser of one parameter tensor.
#[derive(Clone, Debug, PartialEq)]
pub struct ParamSpec {
    /// Dotted PyTorch `state_dict` name.
    pub name: String,
    /// Row-major shape (`Linear.weight` is `[out, in]`).
    pub shape: Vec<usize>,
    /// How PyTorch initialises it.
    pub init: Init,
}

impl ParamSpec {
    /// Number of scalars.
    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }
}

fn linear(out: &mut Vec<ParamSpec>, p: &Prefix, fan_in: usize, fan_out: usize) {
    out.push(ParamSpec {
        name: p.name(names::WEIGHT),
        shape: vec![fan_out, fan_in],
        init: Init::LinearWeight { fan_in },
    });
    out.push(ParamSpec {
        name: p.name(names::BIAS),
        shape: vec![fan_out],
        init: Init::LinearBias { fan_in },
    });
}

fn layer_norm(out: &mut Vec<ParamSpec>, p: &Prefix, d: usize) {
    out.push(ParamSpec {
        name: p.name(names::WEIGHT),
        shape: vec![d],
        init: Init::Ones,
    });
    out.push(ParamSpec {
        name: p.name(names::BIAS),
        shape: vec![d],
        init: Init::Zeros,
    });
}

fn attention(out: &mut Vec<ParamSpec>, p: &Prefix, d: usize) {
    out.push(ParamSpec {
        name: p.name(names::IN_PROJ_WEIGHT),
        shape: vec![3 * d, d],
        init: Init::XavierUniform {
            fan_in: d,
            fan_out: 3 * d,
        },
    });
    out.push(ParamSpec {
        name: p.name(names::IN_PROJ_BIAS),
        shape: vec![3 * d],
        init: Init::Zeros,
    });
    let o = p.pp(names::OUT_PROJ);
    out.push(ParamSpec {
        name: o.name(names::WEIGHT),
        shape: vec![d, d],
        init: Init::LinearWeight { fan_in: d },
    });
    out.push(ParamSpec {
        name: o.name(names::BIAS),
        shape: vec![d],
        init: Init::Zeros,
    });
}

/// Every parameter of the model, in PyTorch `state_dict` order (SPEC section 7).
pub fn param_specs(c: &ModelConfig) -> Vec<ParamSpec> {
    let d = c.d_model;
    let root = Prefix::root();
    let mut out = Vec::new();
    linear(&mut out, &root.pp(names::ENCODER_EMBEDDING), c.features, d);
    for i in 0..c.layers {
        let l = names::encoder_layer(i);
        attention(&mut out, &l.pp(names::SELF_ATTN), d);
        linear(&mut out, &l.pp(names::LINEAR1), d, c.ff);
        linear(&mut out, &l.pp(names::LINEAR2), c.ff, d);
        layer_norm(&mut out, &l.pp(names::NORM1), d);
        layer_norm(&mut out, &l.pp(names::NORM2), d);
    }
    linear(&mut out, &root.pp(names::DECODER_EMBEDDING), 2, d);
    for i in 0..c.layers {
        let l = names::decoder_layer(i);
        attention(&mut out, &l.pp(names::SELF_ATTN), d);
        attention(&mut out, &l.pp(names::MULTIHEAD_ATTN), d);
        linear(&mut out, &l.pp(names::LINEAR1), d, c.ff);
        linear(&mut out, &l.pp(names::LINEAR2), c.ff, d);
        layer_norm(&mut out, &l.pp(names::NORM1), d);
        layer_norm(&mut out, &l.pp(names::NORM2), d);
        layer_norm(&mut out, &l.pp(names::NORM3), d);
    }
    linear(
        &mut out,
        &root.pp(names::DEC_MAN_FC1),
        c.obs_len * d,
        c.man_hidden,
    );
    linear(
        &mut out,
        &root.pp(names::DEC_MAN_FC2),
        c.man_hidden,
        c.manoeuvre_outputs(),
    );
    for head in HEAD_NAMES {
        linear(&mut out, &root.pp(head), d, HEAD_OUTPUTS);
    }
    out
}

/// Module names of the three manoeuvre-specific heads, in label order (LK, RLC, LLC).
pub const HEAD_NAMES: [&str; 3] = ["lk_trajectory_fc", "rlc_trajectory_fc", "llc_trajectory_fc"];

/// One named parameter tensor with its values.
#[derive(Clone, Debug, PartialEq)]
pub struct Param {
    /// Dotted name.
    pub name: String,
    /// Row-major shape.
    pub shape: Vec<usize>,
    /// Row-major values.
    pub data: Vec<f32>,
}

/// All parameters of a model as plain f32 tensors, in `state_dict` order.
#[derive(Clone, Debug, PartialEq)]
pub struct ParamStore {
    params: Vec<Param>,
}

impl ParamStore {
    /// PyTorch-default initialisation, reproducible from `seed`.
    pub fn init(config: &ModelConfig, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let params = param_specs(config)
            .into_iter()
            .map(|spec| {
                let n = spec.numel();
                let uniform = |rng: &mut ChaCha8Rng, bound: f32| -> Vec<f32> {
                    (0..n).map(|_| rng.gen_range(-bound..=bound)).collect()
                };
                let data = match spec.init {
                    Init::LinearWeight { fan_in } | Init::LinearBias { fan_in } => {
                        uniform(&mut rng, 1.0 / (fan_in as f32).sqrt())
                    }
                    Init::XavierUniform { fan_in, fan_out } => {
                        uniform(&mut rng, (6.0 / (fan_in + fan_out) as f32).sqrt())
                    }
                    Init::Zeros => vec![0.0; n],
                    Init::Ones => vec![1.0; n],
                };
                Param {
                    name: spec.name,
                    shape: spec.shape,
                    data,
                }
            })
            .collect();
        Self { params }
    }

    /// Builds a store from tensors already in `state_dict` order (used by the loader).
    pub(crate) fn from_params(params: Vec<Param>) -> Self {
        Self { params }
    }

    /// The tensor called `name`.
    pub fn get(&self, name: &str) -> Option<&Param> {
        self.params.iter().find(|p| p.name == name)
    }

    /// Values of the tensor called `name`.
    ///
    /// # Panics
    /// If there is no such tensor: stores are only built from [`param_specs`], so a missing
    /// name is a bug in this crate, not bad input.
    pub fn values(&self, name: &str) -> &[f32] {
        &self
            .get(name)
            .unwrap_or_else(|| panic!("no parameter `{name}`"))
            .data
    }

    /// All tensors in `state_dict` order.
    pub fn iter(&self) -> impl Iterator<Item = &Param> {
        self.params.iter()
    }

    /// Mutable access in `state_dict` order.
    pub fn iter_mut(&mut self) -> impl Iterator<Item = &mut Param> {
        self.params.iter_mut()
    }

    /// Number of tensors.
    pub fn len(&self) -> usize {
        self.params.len()
    }

    /// Whether the store is empty.
    pub fn is_empty(&self) -> bool {
        self.params.is_empty()
    }

    /// Number of scalars.
    pub fn numel(&self) -> usize {
        self.params.iter().map(|p| p.data.len()).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_follow_the_pytorch_state_dict() {
        let specs = param_specs(&ModelConfig {
            layers: 2,
            ..ModelConfig::small()
        });
        let names: Vec<_> = specs.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names[0], "encoder_embedding.weight");
        assert_eq!(
            names[2],
            "transformer_encoder.layers.0.self_attn.in_proj_weight"
        );
        assert!(names.contains(&"transformer_encoder.layers.1.norm2.bias"));
        assert!(names.contains(&"transformer_decoder.layers.1.multihead_attn.out_proj.weight"));
        assert!(names.contains(&"transformer_decoder.layers.0.norm3.weight"));
        assert_eq!(*names.last().unwrap(), "llc_trajectory_fc.bias");
        let fc1 = specs
            .iter()
            .find(|s| s.name == "dec_man_fc1.weight")
            .unwrap();
        assert_eq!(fc1.shape, vec![256, 15 * 64]);
    }

    #[test]
    fn init_is_seeded_and_within_pytorch_bounds() {
        let c = ModelConfig::small();
        let a = ParamStore::init(&c, 7);
        assert_eq!(a, ParamStore::init(&c, 7));
        assert_ne!(a, ParamStore::init(&c, 8));
        // Linear(18, 64): bound 1/sqrt(18) = 0.2357.
        let w = a.values("encoder_embedding.weight");
        assert!(w.iter().all(|v| v.abs() <= 0.2358));
        assert!(w.iter().any(|v| v.abs() > 0.2));
        // Xavier over [192, 64]: bound sqrt(6/256) = 0.1531.
        let q = a.values("transformer_encoder.layers.0.self_attn.in_proj_weight");
        assert!(q.iter().all(|v| v.abs() <= 0.1531) && q.iter().any(|v| v.abs() > 0.14));
        assert!(a
            .values("transformer_encoder.layers.0.self_attn.in_proj_bias")
            .iter()
            .all(|&v| v == 0.0));
        assert!(a
            .values("transformer_decoder.layers.0.norm3.weight")
            .iter()
            .all(|&v| v == 1.0));
        assert_eq!(a.numel(), c.parameter_count());
    }
}
