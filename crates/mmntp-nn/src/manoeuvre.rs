//! Decoding of the manoeuvre generator's output (SPEC section 2 layout, 1.2 item 8 vectors).

use crate::config::{ChangeTimeDecoding, ModelConfig, MANOEUVRE_CLASSES};

/// Offsets of the three blocks of one sample's manoeuvre output
/// `[N mode logits | N x (C+1) positions x 3 classes | N x C change times]`.
#[derive(Clone, Copy, Debug)]
pub struct ManoeuvreLayout {
    /// Modes `N`.
    pub modes: usize,
    /// Type positions `C + 1`.
    pub positions: usize,
    /// Change periods `C`.
    pub periods: usize,
}

impl ManoeuvreLayout {
    /// The layout of `config`.
    pub fn new(config: &ModelConfig) -> Self {
        Self {
            modes: config.modes,
            positions: config.type_positions(),
            periods: config.change_periods,
        }
    }

    /// Index of mode `n`'s logit.
    pub fn mode_logit(&self, n: usize) -> usize {
        n
    }

    /// Index of the first of the 3 class logits of mode `n`, type position `c`.
    pub fn type_logits(&self, n: usize, c: usize) -> usize {
        self.modes + (n * self.positions + c) * MANOEUVRE_CLASSES
    }

    /// Index of the raw change time of mode `n`, period `i`.
    pub fn change_time(&self, n: usize, i: usize) -> usize {
        self.modes * (1 + self.positions * MANOEUVRE_CLASSES) + n * self.periods + i
    }

    /// Total width (`12 N` for `C = 2`).
    pub fn len(&self) -> usize {
        self.modes * (1 + self.positions * MANOEUVRE_CLASSES + self.periods)
    }

    /// Whether the layout is empty (never, for a valid config).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// `tau = TAU_SCALE * r + TAU_OFFSET`: the one map from the network's raw change-time output
/// `r` to a normalised change time, which the loss ([`crate::loss::mmp_loss`], on tensors) and
/// the decoding ([`change_time_from_raw`]) both use.
pub const TAU_SCALE: f32 = 0.5;
/// See [`TAU_SCALE`].
pub const TAU_OFFSET: f32 = 0.5;

/// Normalised change time `tau = r / 2 + 0.5` from the raw output `r`.
pub fn change_time_from_raw(r: f32) -> f32 {
    TAU_SCALE * r + TAU_OFFSET
}

/// The predicted change time `tau` of raw output `r` under `rule`: with
/// [`ChangeTimeDecoding::Reference`] a `tau` below 0 becomes 0 (a change at the period's
/// start); with [`ChangeTimeDecoding::NoChange`] it stays negative, which
/// [`ManoeuvreVector::steps_before_change`] reads as no change in the period.
pub fn decoded_change_time(r: f32, rule: ChangeTimeDecoding) -> f32 {
    let tau = change_time_from_raw(r);
    match rule {
        ChangeTimeDecoding::Reference => tau.max(0.0),
        ChangeTimeDecoding::NoChange => tau,
    }
}

/// The decoded manoeuvre vector is the shared vocabulary's: the same type the data crate
/// builds from labels, going back to per-step manoeuvres by the same rule
/// ([`ManoeuvreVector::to_labels`], [`ManoeuvreVector::steps_before_change`]).
pub use mmntp_vocab::ManoeuvreVector;

/// One mode as decoded from the manoeuvre output.
#[derive(Clone, Debug, PartialEq)]
pub struct DecodedMode {
    /// Index `n` of the mode in the model's output.
    pub mode: usize,
    /// Softmax probability over the mode logits.
    pub probability: f32,
    /// `argmax` types and `tau` change times.
    pub vector: ManoeuvreVector,
}

/// Decodes the `N` modes of one sample's raw manoeuvre output, in output order; the change
/// times by the config's [`ChangeTimeDecoding`].
pub fn decode_modes(config: &ModelConfig, raw: &[f32]) -> Vec<DecodedMode> {
    let lay = ManoeuvreLayout::new(config);
    debug_assert_eq!(raw.len(), lay.len());
    let logits = &raw[..lay.modes];
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let exps: Vec<f32> = logits.iter().map(|l| (l - max).exp()).collect();
    let total: f32 = exps.iter().sum();
    (0..lay.modes)
        .map(|n| {
            let types = (0..lay.positions)
                .map(|c| {
                    let o = lay.type_logits(n, c);
                    argmax(&raw[o..o + MANOEUVRE_CLASSES]) as u8
                })
                .collect();
            let change_times = (0..lay.periods)
                .map(|i| {
                    decoded_change_time(raw[lay.change_time(n, i)], config.change_time_decoding)
                })
                .collect();
            DecodedMode {
                mode: n,
                probability: exps[n] / total,
                vector: ManoeuvreVector {
                    types,
                    change_times,
                },
            }
        })
        .collect()
}

/// Index of the largest value, the first one on ties (as `torch.argmax`).
pub fn argmax(values: &[f32]) -> usize {
    let mut best = 0;
    for (i, &v) in values.iter().enumerate() {
        if v > values[best] {
            best = i;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_negative_change_time_follows_the_decoding_rule() {
        // Mode 0 of N = 1, types U = (LK, RLC, RLC), raw change time of period 0 -1.4:
        // tau = -1.4 / 2 + 0.5 = -0.2.
        let config = |rule| ModelConfig {
            modes: 1,
            change_time_decoding: rule,
            ..ModelConfig::small()
        };
        let lay = ManoeuvreLayout::new(&config(ChangeTimeDecoding::Reference));
        let mut raw = vec![0.0f32; lay.len()];
        for (c, class) in [(0, 0), (1, 1), (2, 1)] {
            raw[lay.type_logits(0, c) + class] = 3.0;
        }
        raw[lay.change_time(0, 0)] = -1.4;
        raw[lay.change_time(0, 1)] = 3.0; // tau 2: no change before the period's end
        let decode = |rule| {
            let c = config(rule);
            let mode = decode_modes(&c, &raw).remove(0);
            (
                mode.vector.change_times[0],
                mode.vector.to_labels(c.pred_len),
            )
        };
        // The reference clamps t = round(tau * 12) to [0, 12]: t = 0, so all 12 steps of
        // period 0 are U_1 = RLC (and period 1 stays RLC).
        let (tau, steps) = decode(ChangeTimeDecoding::Reference);
        assert_eq!(tau, 0.0);
        assert_eq!(steps, vec![1u8; 25]);
        // The no-change rule keeps U_0 = LK for period 0.
        let (tau, steps) = decode(ChangeTimeDecoding::NoChange);
        assert!((tau + 0.2).abs() < 1e-6, "{tau}");
        assert_eq!(&steps[..12], &[0u8; 12]);
        assert_eq!(&steps[12..], &[1u8; 13]);
        // Old checkpoints (no key) keep the rule they were made with; new ones the reference's.
        assert_eq!(
            ModelConfig::paper().change_time_decoding,
            ChangeTimeDecoding::Reference
        );
        let mut old: serde_json::Value =
            serde_json::from_str(&ModelConfig::paper().to_json()).unwrap();
        old.as_object_mut().unwrap().remove("change_time_decoding");
        let old: ModelConfig = serde_json::from_value(old).unwrap();
        assert_eq!(old.change_time_decoding, ChangeTimeDecoding::NoChange);
    }

    #[test]
    fn decoding_reads_the_reference_layout() {
        let c = ModelConfig {
            modes: 2,
            ..ModelConfig::small()
        };
        let lay = ManoeuvreLayout::new(&c);
        assert_eq!(lay.len(), 24);
        let mut raw = vec![0.0f32; 24];
        raw[1] = 2f32.ln(); // mode 1 twice as likely as mode 0
                            // Mode 1, position 2, class LLC (index 2 + (1*3+2)*3 + 2 = 19).
        raw[lay.type_logits(1, 2) + 2] = 5.0;
        assert_eq!(lay.type_logits(1, 2) + 2, 19);
        raw[lay.change_time(1, 0)] = 0.5; // tau = 0.75
        assert_eq!(lay.change_time(1, 0), 22);
        let modes = decode_modes(&c, &raw);
        assert!((modes[1].probability - 2.0 / 3.0).abs() < 1e-6);
        assert_eq!(modes[1].vector.types, vec![0, 0, 2]);
        assert_eq!(modes[1].vector.change_times, vec![0.75, 0.5]);
    }
}
