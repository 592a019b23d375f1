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
        name: p.name("weight"),
        shape: vec![fan_out, fan_in],
        init: Init::LinearWeight { fan_in },
    });
    out.push(ParamSpec {
        name: p.name("bias"),
        shape: vec![fan_out],
        init: Init::LinearBias { fan_in },
    });
}

fn layer_norm(out: &mut Vec<ParamSpec>, p: &Prefix, d: usize) {
    out.push(ParamSpec {
        name: p.name("weight"),
        shape: vec![d],
        init: Init::Ones,
    });
    out.push(ParamSpec {
        name: p.name("bias"),
        shape: vec![d],
        init: Init::Zeros,
    });
}

fn attention(out: &mut Vec<ParamSpec>, p: &Prefix, d: usize) {
    out.push(ParamSpec {
        name: p.name("in_proj_weight"),
        shape: vec![3 * d, d],
        init: Init::XavierUniform {
            fan_in: d,
            fan_out: 3 * d,
        },
    });
    out.push(ParamSpec {
        name: p.name("in_proj_bias"),
        shape: vec![3 * d],
        init: Init::Zeros,
    });
    let o = p.pp("out_proj");
    out.push(ParamSpec {
        name: o.name("weight"),
        shape: vec![d, d],
        init: Init::LinearWeight { fan_in: d },
    });
    out.push(ParamSpec {
        name: o.name("bias"),
        shape: vec![d],
        init: Init::Zeros,
    });
}

/// Every parameter of the model, in PyTorch `state_dict` order (SPEC section 7).
pub fn param_specs(c: &ModelConfig) -> Vec<ParamSpec> {
    let d = c.d_model;
    let root = Prefix::root();
    let mut out = Vec::new();
    linear(&mut out, &root.pp("encoder_embedding"), c.features, d);
    for i in 0..c.layers {
        let l = root.pp("transformer_encoder").pp("layers").pp(i);
        attention(&mut out, &l.pp("self_attn"), d);
        linear(&mut out, &l.pp("linear1"), d, c.ff);
        linear(&mut out, &l.pp("linear2"), c.ff, d);
        layer_norm(&mut out, &l.pp("norm1"), d);
        layer_norm(&mut out, &l.pp("norm2"), d);
    }
    linear(&mut out, &root.pp("decoder_embedding"), 2, d);
    for i in 0..c.layers {
        let l = root.pp("transformer_decoder").pp("layers").pp(i);
        attention(&mut out, &l.pp("self_attn"), d);
        attention(&mut out, &l.pp("multihead_attn"), d);
        linear(&mut out, &l.pp("linear1"), d, c.ff);
        linear(&mut out, &l.pp("linear2"), c.ff, d);
        layer_norm(&mut out, &l.pp("norm1"), d);
        layer_norm(&mut out, &l.pp("norm2"), d);
        layer_norm(&mut out, &l.pp("norm3"), d);
    }
    linear(
        &mut out,
        &root.pp("dec_man_fc1"),
        c.obs_len * d,
        c.man_hidden,
    );
    linear(
        &mut out,
        &root.pp("dec_man_fc2"),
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
