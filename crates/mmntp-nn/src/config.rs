//! Model configuration, presets and the shape arithmetic every other module derives from.

use serde::{Deserialize, Serialize};

use crate::NnError;

/// Number of manoeuvre classes (`LK = 0, RLC = 1, LLC = 2`), the shared vocabulary's.
pub use mmntp_vocab::MANOEUVRE_CLASSES;
/// Outputs of one manoeuvre-specific trajectory head (`r0..r4`).
pub const HEAD_OUTPUTS: usize = 5;

/// How the model is trained and what its `N` outputs mean.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    /// MMnTP: the manoeuvre generator proposes `N` manoeuvre vectors; each one selects
    /// the trajectory head per step; MMP loss (SPEC section 3).
    Mmntp,
    /// MTP ablation: no manoeuvre conditioning. The same architecture is reused: mode `n`
    /// decodes with head `n % 3` for all 25 steps (so `N <= 3` gives `N` distinct
    /// trajectories; larger `N` repeat heads and are rejected by [`ModelConfig::validate`]).
    /// The mode logits are still the first `N` manoeuvre outputs; the rest of the
    /// manoeuvre output is unused.
    Mtp,
}

/// What the trajectory heads' Gaussians describe, how the decoder is fed, and the NLL that
/// trains them.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrajNll {
    /// The paper's form (SPEC 2-4): step `t`'s Gaussian is over the displacement of step `t`;
    /// training is teacher-forced (decoder input = the true previous displacement) with the
    /// NLL of each displacement; inference feeds back its own means. Position Gaussians are
    /// the running sums of the step Gaussians, as if the steps were independent.
    #[default]
    Paper,
    /// **Deviation** (calibrated uncertainty): every decoder input is the last observed
    /// displacement, in training and in inference alike (no teacher forcing, so no exposure
    /// bias and no error accumulating unseen by the loss); step `t`'s mean is still a
    /// displacement (positions are their running sum) but its sigmas and correlation are
    /// those of the **position** at step `t`, and the NLL is taken on the positions.
    Position,
}

/// What the decoder's first input (and, with `cv_residual`, the base of every mean
/// displacement) is: the target's motion over one step at the last observed step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Anchor {
    /// The last observed displacement (the paper's decoder input). Video-tracked positions
    /// jitter, so on a noisy track this one-step difference is a noisy velocity.
    #[default]
    Displacement,
    /// **Deviation**: the recorded velocity at the last observed step times one step, where
    /// the recording's format has a velocity (highD, CommonRoad, exiD, the synthetic
    /// highway); the last observed displacement where it has none (NGSIM). Datasets smooth
    /// their velocities, so this is the motion the target keeps without the jitter.
    Velocity,
}

/// What the model's trajectories are added to (**deviation** when not `none`). Only the code
/// that builds the training targets and reads the outputs knows it; the network is the same.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Prior {
    /// The network's trajectories are the prediction (the paper).
    #[default]
    None,
    /// The network predicts the residual of the linear baseline (a ridge regression on the
    /// training split's raw inputs, fitted before training and stored in the checkpoint,
    /// [`crate::Checkpoint::prior`]): it is trained on the targets minus the baseline's
    /// per-step displacements plus the anchor, and every predicted position is the network's
    /// plus the baseline's minus the anchor's running sum. So a network that predicts the anchor
    /// (with `cv_residual`, a head that outputs 0) predicts the linear baseline; its Gaussians
    /// are the residual's, which is the position's spread around the sum.
    Linear,
}

/// How the longitudinal distances to the surrounding vehicles (features 3-5, 400 m when the
/// vehicle is absent) enter the model.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Distances {
    /// In metres, min-max normalised like every feature (the paper's inputs). With absent
    /// vehicles at 400 m, the gaps that matter (5-50 m) span a tenth of the range.
    #[default]
    Metres,
    /// **Deviation**: as the proximity `10 / (10 + d)` (d in metres), min-max normalised
    /// over the proximities of the checkpoint's distance range: a 5 m gap is 0.67, 25 m 0.29,
    /// an absent vehicle 0.02, so the model resolves the gaps a driver reacts to.
    Proximity,
}

/// The change-time loss `L_V` of the winning mode (MMP only), over the periods with a change
/// (a true `V = -1` is masked out), averaged over the batch.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TimeLoss {
    /// The paper's eq. 7: the unsquared Euclidean norm `||V - V^||_2` over the periods, on the
    /// normalised times `tau in [0, 1]`.
    #[default]
    Paper,
    /// The reference code's: the squared error in frames, `sum_i (len_i (tau_i - V_i))^2`
    /// (`len_i` the period's steps, 12 and 13): 144 to 169 times [`TimeLoss::NormalisedSquared`].
    Reference,
    /// **Deviation** (mmntp's earlier default): the squared error on the normalised times,
    /// `sum_i (tau_i - V_i)^2`.
    NormalisedSquared,
}

impl TimeLoss {
    /// What checkpoints written before the option existed were trained with.
    pub fn legacy() -> Self {
        Self::NormalisedSquared
    }
}

/// How the trajectory NLL is reduced over the predicted steps (it is always averaged over the
/// batch).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrajReduction {
    /// The paper's eq. 3, `-log prod_t f_t`: the sum over the `T` steps.
    #[default]
    Sum,
    /// The reference code's mean over the steps: `1 / T` of [`TrajReduction::Sum`], so the
    /// trajectory term weighs `T` (25) times less against the manoeuvre loss.
    Mean,
}

impl TrajReduction {
    /// What checkpoints written before the option existed were trained with.
    pub fn legacy() -> Self {
        Self::Mean
    }
}

/// How the MTP ablation picks its winning mode `n*`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MtpWinner {
    /// The paper's eq. 8: the L1 distance of the final predicted position to the true one,
    /// in metres (`|dx| + |dy|`).
    #[default]
    Metres,
    /// **Deviation** (mmntp's earlier rule): the same L1 distance on the normalised
    /// displacement sums, each channel divided by its range, so the lateral axis counts
    /// about ten times more than in metres.
    Normalised,
    /// The reference code's rule (TrajPred, `TPMs/DMTP/functions.py`): the L1 distance of the
    /// last step's predicted displacement to the true last displacement, in normalised units
    /// (the final step's velocity, not where the vehicle ends up).
    Reference,
}

impl MtpWinner {
    /// What checkpoints written before the option existed were trained with.
    pub fn legacy() -> Self {
        Self::Normalised
    }
}

/// How a predicted change time `tau` below 0 (the raw output below -1) is decoded.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ChangeTimeDecoding {
    /// The reference code's rule (`man_n_timing2man_vector` clamps the time to the period):
    /// `tau < 0` is `tau = 0`, a change at the period's start, so the whole period is
    /// `U_{i+1}`. The mapping is continuous at `tau = 0`.
    #[default]
    Reference,
    /// **Deviation** (mmntp's earlier rule): `tau < 0` means no change, so the whole period is
    /// `U_i`, like a true `V = -1`.
    NoChange,
}

impl ChangeTimeDecoding {
    /// What checkpoints written before the option existed decoded with.
    pub fn legacy() -> Self {
        Self::NoChange
    }
}

/// Upper bounds on a model's sizes: far above any useful model (the paper's is d 512,
/// N 6, 5.4 M parameters) and small enough that nothing a config or a checkpoint's
/// metadata asks for can exhaust memory or overflow a size computation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Limits {
    pub d_model: usize,
    pub heads: usize,
    pub ff: usize,
    pub layers: usize,
    pub modes: usize,
    pub features: usize,
    /// Observed or predicted steps.
    pub steps: usize,
    /// Total parameters (4 bytes each).
    pub parameters: usize,
}

/// The limits [`ModelConfig::validate`] enforces.
pub const LIMITS: Limits = Limits {
    d_model: 4096,
    heads: 64,
    ff: 16384,
    layers: 48,
    modes: 64,
    features: 256,
    steps: 1000,
    parameters: 1 << 30,
};

/// Hyper-parameters of one MMnTP model. `Default` is the `paper` preset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// Model width `d`.
    pub d_model: usize,
    /// Attention heads `h` (must divide `d`).
    pub heads: usize,
    /// Feed-forward width `f` of every transformer layer.
    pub ff: usize,
    /// Encoder layers = decoder layers `L`.
    pub layers: usize,
    /// Number of modes `N`.
    pub modes: usize,
    /// Input features per observed step (18).
    pub features: usize,
    /// Observed steps (15 = 3 s at 5 Hz).
    pub obs_len: usize,
    /// Predicted steps (25 = 5 s).
    pub pred_len: usize,
    /// Change periods `C` of the manoeuvre vector (2).
    pub change_periods: usize,
    /// Hidden width of the manoeuvre generator (256).
    pub man_hidden: usize,
    /// Dropout probability used in training (0.1).
    pub dropout: f32,
    /// LayerNorm epsilon (1e-5).
    pub layer_norm_eps: f32,
    /// MMnTP or the MTP ablation.
    pub variant: Variant,
    /// The trajectory output's form and loss (`paper` unless stated; checkpoints written
    /// before the option existed are `paper`).
    #[serde(default)]
    pub traj_nll: TrajNll,
    /// **Deviation** when set: each step's mean displacement is the decoder's input at that
    /// step plus the head's output (a residual on constant velocity in `position` form, on the
    /// previous displacement in `paper` form). Off in the paper.
    #[serde(default)]
    pub cv_residual: bool,
    /// The decoder's first input ([`Anchor`]); `displacement` in the paper and in checkpoints
    /// written before the option existed. Only the code that builds the model's inputs reads it.
    #[serde(default)]
    pub anchor: Anchor,
    /// How the longitudinal distances enter the model ([`Distances`]); `metres` in the
    /// paper and in checkpoints written before the option existed.
    #[serde(default)]
    pub distances: Distances,
    /// The change-time loss ([`TimeLoss`]); `paper` in the presets, `normalised_squared` in
    /// checkpoints written before the option existed.
    #[serde(default = "TimeLoss::legacy")]
    pub time_loss: TimeLoss,
    /// The trajectory NLL's reduction over the steps ([`TrajReduction`]); `sum` in the presets,
    /// `mean` in checkpoints written before the option existed.
    #[serde(default = "TrajReduction::legacy")]
    pub traj_reduction: TrajReduction,
    /// The MTP ablation's winning mode ([`MtpWinner`]); `metres` in the presets, `normalised`
    /// in checkpoints written before the option existed.
    #[serde(default = "MtpWinner::legacy")]
    pub mtp_winner: MtpWinner,
    /// Decoding of a predicted change time below 0 ([`ChangeTimeDecoding`]); `reference` in the
    /// presets, `no_change` in checkpoints written before the option existed.
    #[serde(default = "ChangeTimeDecoding::legacy")]
    pub change_time_decoding: ChangeTimeDecoding,
    /// What the trajectories are added to ([`Prior`]); `none` in the paper and in checkpoints
    /// written before the option existed.
    #[serde(default)]
    pub prior: Prior,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self::paper()
    }
}

impl ModelConfig {
    /// The paper's highD model: `d 512, 8 heads, ff 128, 1 layer, N 6` (5,424,215 parameters).
    pub fn paper() -> Self {
        Self {
            d_model: 512,
            heads: 8,
            ff: 128,
            layers: 1,
            modes: 6,
            features: 18,
            obs_len: 15,
            pred_len: 25,
            change_periods: 2,
            man_hidden: 256,
            dropout: 0.1,
            layer_norm_eps: 1e-5,
            variant: Variant::Mmntp,
            traj_nll: TrajNll::Paper,
            cv_residual: false,
            anchor: Anchor::Displacement,
            distances: Distances::Metres,
            time_loss: TimeLoss::Paper,
            traj_reduction: TrajReduction::Sum,
            mtp_winner: MtpWinner::Metres,
            change_time_decoding: ChangeTimeDecoding::Reference,
            prior: Prior::None,
        }
    }

    /// The paper's exiD model (section IV-D): the highD model with 2 encoder and 2 decoder
    /// layers.
    pub fn paper_exid() -> Self {
        Self {
            layers: 2,
            ..Self::paper()
        }
    }

    /// A CPU-sized model for quick runs and CI: `d 64, 4 heads, ff 128, 1 layer, N 6`
    /// (350,615 parameters).
    pub fn small() -> Self {
        Self {
            d_model: 64,
            heads: 4,
            ff: 128,
            ..Self::paper()
        }
    }

    /// A preset by name (`paper`, `paper-exid` or `small`).
    pub fn preset(name: &str) -> Result<Self, NnError> {
        match name {
            "paper" => Ok(Self::paper()),
            "paper-exid" => Ok(Self::paper_exid()),
            "small" => Ok(Self::small()),
            other => Err(NnError::Config(format!(
                "unknown preset `{other}` (expected `paper`, `paper-exid` or `small`)"
            ))),
        }
    }

    /// Checks the invariants the model relies on.
    pub fn validate(&self) -> Result<(), NnError> {
        let fail = |why: String| Err(NnError::Config(why));
        // Sizes are checked against sane limits first, so that a hostile config (or
        // checkpoint metadata) is refused before anything is allocated for it.
        for (name, value, limit) in [
            ("d_model", self.d_model, LIMITS.d_model),
            ("heads", self.heads, LIMITS.heads),
            ("ff", self.ff, LIMITS.ff),
            ("layers", self.layers, LIMITS.layers),
            ("modes", self.modes, LIMITS.modes),
            ("features", self.features, LIMITS.features),
            ("obs_len", self.obs_len, LIMITS.steps),
            ("pred_len", self.pred_len, LIMITS.steps),
            ("change_periods", self.change_periods, LIMITS.steps),
            ("man_hidden", self.man_hidden, LIMITS.ff),
        ] {
            if value > limit {
                return fail(format!("{name} {value} is larger than the limit {limit}"));
            }
        }
        if !(self.layer_norm_eps.is_finite()
            && self.layer_norm_eps > 0.0
            && self.layer_norm_eps < 1.0)
        {
            return fail(format!(
                "layer_norm_eps {} must be in (0, 1)",
                self.layer_norm_eps
            ));
        }
        if self.d_model == 0 || self.heads == 0 || self.d_model % self.heads != 0 {
            return fail(format!(
                "d_model {} must be a positive multiple of heads {}",
                self.d_model, self.heads
            ));
        }
        if self.d_model % 2 != 0 {
            return fail(format!(
                "d_model {} must be even for the sin/cos positional encoding",
                self.d_model
            ));
        }
        if self.ff == 0
            || self.layers == 0
            || self.modes == 0
            || self.features == 0
            || self.obs_len == 0
            || self.man_hidden == 0
        {
            return fail(
                "ff, layers, modes, features, obs_len and man_hidden must be positive".into(),
            );
        }
        if self.change_periods == 0 || self.pred_len < self.change_periods {
            return fail(format!(
                "pred_len {} must be at least change_periods {} (>= 1)",
                self.pred_len, self.change_periods
            ));
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return fail(format!("dropout {} must be in [0, 1)", self.dropout));
        }
        if self.variant == Variant::Mtp && self.modes > MANOEUVRE_CLASSES {
            return fail(format!(
                "the MTP variant maps mode n to head n, so modes {} must be <= 3",
                self.modes
            ));
        }
        Ok(())
    }

    /// Parameters, checked against [`Limits::parameters`] (after [`Self::validate`]'s
    /// per-size limits, so the count cannot overflow).
    pub fn check_parameter_count(&self) -> Result<usize, NnError> {
        let n = self.parameter_count();
        if n > LIMITS.parameters {
            return Err(NnError::Config(format!(
                "{n} parameters, more than the limit {}",
                LIMITS.parameters
            )));
        }
        Ok(n)
    }

    /// Per-head width `d / h`.
    pub fn head_dim(&self) -> usize {
        self.d_model / self.heads
    }

    /// Positions of the type vector `U` (`C + 1`).
    pub fn type_positions(&self) -> usize {
        self.change_periods + 1
    }

    /// Width of one mode's share of the manoeuvre output, not counting its logit:
    /// `(C + 1) * 3` type logits and `C` change times.
    pub fn manoeuvre_outputs(&self) -> usize {
        self.modes * (1 + self.type_positions() * MANOEUVRE_CLASSES + self.change_periods)
    }

    /// Length `floor(T_pred / C)` of every change period but the last, which absorbs the rest.
    pub fn change_period_len(&self) -> usize {
        // The first period is never shorter than the rest: with C = 1 it is the whole horizon.
        self.change_period(0).1
    }

    /// `(start, len)` of change period `i` ([`mmntp_vocab::change_period`]).
    pub fn change_period(&self, i: usize) -> (usize, usize) {
        mmntp_vocab::change_period(self.pred_len, self.change_periods, i)
    }

    /// Step index of type position `c` of `U`: the start of each period, then the last step.
    pub fn type_position_step(&self, c: usize) -> usize {
        mmntp_vocab::type_position_step(self.pred_len, self.change_periods, c)
    }

    /// Total number of trainable scalars (sum over [`crate::params::param_specs`]).
    pub fn parameter_count(&self) -> usize {
        crate::params::param_specs(self)
            .iter()
            .map(|s| s.numel())
            .sum()
    }

    /// Serialised form stored in checkpoints.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("ModelConfig always serialises")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_preset_has_the_papers_parameter_count() {
        // Worked by hand (d = 512, f = 128, N = 6):
        // encoder_embedding 18*512+512 = 9,728; encoder layer: in_proj 3*512*512+1536 = 787,968,
        // out_proj 262,656, linear1 65,664, linear2 66,048, 2 norms 2,048 -> 1,184,384;
        // decoder_embedding 1,536; decoder layer 2*(787,968+262,656) + 131,712 + 3,072 = 2,236,032;
        // dec_man_fc1 7680*256+256 = 1,966,336; dec_man_fc2 256*72+72 = 18,504; heads 3*2,565 = 7,695.
        assert_eq!(ModelConfig::paper().parameter_count(), 5_424_215);
    }

    #[test]
    fn small_preset_count_is_documented() {
        assert_eq!(ModelConfig::small().parameter_count(), 350_615);
    }

    #[test]
    fn change_periods_match_the_spec() {
        let c = ModelConfig::paper();
        assert_eq!(c.change_period(0), (0, 12));
        assert_eq!(c.change_period(1), (12, 13));
        assert_eq!(
            (0..3).map(|i| c.type_position_step(i)).collect::<Vec<_>>(),
            vec![0, 12, 24]
        );
        assert_eq!(c.manoeuvre_outputs(), 72);
    }

    #[test]
    fn invalid_configs_are_rejected() {
        assert!(ModelConfig {
            heads: 3,
            ..ModelConfig::small()
        }
        .validate()
        .is_err());
        assert!(ModelConfig {
            variant: Variant::Mtp,
            modes: 6,
            ..ModelConfig::small()
        }
        .validate()
        .is_err());
        assert!(ModelConfig::preset("huge").is_err());
        assert!(ModelConfig::paper().validate().is_ok());
    }
}
