//! A test set balanced by manoeuvre, for maxACC-K (paper Table II): accuracy on an
//! unbalanced set is dominated by lane keeping. Two rules ([`BalanceRule`]):
//!
//! **Steps** (the default, the reference code's `balance_dataset`, the rule that also balances
//! the training split): every sample with a lane-change step among its true labels is kept,
//! then pure lane-keep samples, in a seeded random order (ChaCha8 seeded with `seed`), until
//! the kept samples' LK steps reach their LC steps. A lane-keep sample adds all its steps at
//! once, so LK ends at most one sample's steps minus one above LC.
//!
//! **Classes**: the class of a sample is [`Manoeuvre::class_of`] its true labels: the first lane change in
//! its future, otherwise LK. Balancing keeps the same number `n` of samples of every class
//! present, `n` being the size of the smallest present class; the samples kept of each larger
//! class are a seeded random choice (ChaCha8 seeded with `seed`, classes drawn in label
//! order LK, RLC, LLC), so the same seed and input always give the same subset. A class with
//! no sample at all is left out rather than making the set empty; [`BalancedSubset::available`]
//! shows when that happened.

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::{Location, MetricsError, Result};
use crate::types::{GroundTruth, Manoeuvre};

/// How a test set is balanced by manoeuvre (see the module docs).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BalanceRule {
    /// Every lane-change sample, then lane-keep samples until LK steps = LC steps (the
    /// reference's `balance_dataset`).
    #[default]
    Steps,
    /// The same number of samples of each class (first lane change of the future, else LK).
    Classes,
}

impl BalanceRule {
    pub fn name(self) -> &'static str {
        match self {
            BalanceRule::Steps => "steps",
            BalanceRule::Classes => "classes",
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct BalancedSubset {
    /// Indices into the input, ascending.
    pub indices: Vec<usize>,
    /// [`BalanceRule::Classes`]: samples kept of each present class. [`BalanceRule::Steps`]:
    /// 0 (the classes are not evened).
    pub per_class: usize,
    /// Samples of each class (LK, RLC, LLC) in the input.
    pub available: [usize; 3],
    /// The rule that chose [`BalancedSubset::indices`].
    #[serde(default = "classes_rule")]
    pub rule: BalanceRule,
    /// True steps per label (LK, RLC, LLC) over the kept samples (all zero from
    /// [`balance_classes`], which sees classes only).
    #[serde(default)]
    pub steps: [usize; 3],
}

fn classes_rule() -> BalanceRule {
    BalanceRule::Classes
}

impl BalancedSubset {
    /// The chosen elements of `items` (e.g. predictions or ground truths), in index order.
    pub fn select<T: Clone>(&self, items: &[T]) -> Vec<T> {
        self.indices.iter().map(|&i| items[i].clone()).collect()
    }
}

/// Balances samples given by their classes; see the module docs.
pub fn balance_classes(classes: &[Manoeuvre], seed: u64) -> BalancedSubset {
    let mut by_class: [Vec<usize>; 3] = Default::default();
    for (i, c) in classes.iter().enumerate() {
        by_class[c.label() as usize].push(i);
    }
    let available = [by_class[0].len(), by_class[1].len(), by_class[2].len()];
    let per_class = available
        .iter()
        .copied()
        .filter(|&n| n > 0)
        .min()
        .unwrap_or(0);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut indices = Vec::with_capacity(per_class * 3);
    for members in &mut by_class {
        if members.is_empty() {
            continue;
        }
        members.shuffle(&mut rng);
        indices.extend_from_slice(&members[..per_class]);
    }
    indices.sort_unstable();
    BalancedSubset {
        indices,
        per_class,
        available,
        rule: BalanceRule::Classes,
        steps: [0; 3],
    }
}

/// [`BalanceRule::Steps`] over samples given by their true per-step labels: every sample with
/// a lane-change step, then shuffled pure lane-keep samples until LK steps >= LC steps.
pub fn balance_steps<L: AsRef<[Manoeuvre]>>(labels: &[L], seed: u64) -> BalancedSubset {
    let mut available = [0usize; 3];
    let mut steps = [0usize; 3];
    let mut kept = Vec::new();
    let mut lane_keep = Vec::new();
    for (i, l) in labels.iter().enumerate() {
        let l = l.as_ref();
        available[Manoeuvre::class_of(l).label() as usize] += 1;
        if l.iter().any(|&m| m != Manoeuvre::LaneKeep) {
            for &m in l {
                steps[m.label() as usize] += 1;
            }
            kept.push(i);
        } else {
            lane_keep.push(i);
        }
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    lane_keep.shuffle(&mut rng);
    for i in lane_keep {
        if steps[0] >= steps[1] + steps[2] {
            break;
        }
        steps[0] += labels[i].as_ref().len();
        kept.push(i);
    }
    kept.sort_unstable();
    BalancedSubset {
        indices: kept,
        per_class: 0,
        available,
        rule: BalanceRule::Steps,
        steps,
    }
}

/// Balances ground truths by `rule` on their true manoeuvre labels, which every truth must
/// carry.
pub fn balance_test_set(
    truths: &[GroundTruth],
    rule: BalanceRule,
    seed: u64,
) -> Result<BalancedSubset> {
    match rule {
        BalanceRule::Classes => balance_by_manoeuvre(truths, seed),
        BalanceRule::Steps => {
            let labels = truths
                .iter()
                .enumerate()
                .map(|(s, t)| {
                    t.manoeuvres.as_deref().ok_or(MetricsError::Missing {
                        at: Location::sample(s),
                        field: "true manoeuvres (needed to balance by manoeuvre)",
                    })
                })
                .collect::<Result<Vec<_>>>()?;
            Ok(balance_steps(&labels, seed))
        }
    }
}

impl BalancedSubset {
    /// One line saying what the subset is, for the tables.
    pub fn describe(&self) -> String {
        match self.rule {
            BalanceRule::Classes => format!(
                "manoeuvre-balanced by class: {} samples of each class present",
                self.per_class
            ),
            BalanceRule::Steps => format!(
                "manoeuvre-balanced by steps: every lane-change sample and lane-keep samples \
                 until LK steps reach LC steps ({} LK, {} RLC, {} LLC steps)",
                self.steps[0], self.steps[1], self.steps[2]
            ),
        }
    }
}

/// Balances ground truths by the class of their true manoeuvre labels, which every truth must
/// carry.
pub fn balance_by_manoeuvre(truths: &[GroundTruth], seed: u64) -> Result<BalancedSubset> {
    let classes = truths
        .iter()
        .enumerate()
        .map(|(s, t)| {
            t.manoeuvre_class().ok_or(MetricsError::Missing {
                at: Location::sample(s),
                field: "true manoeuvres (needed to balance by manoeuvre)",
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let mut subset = balance_classes(&classes, seed);
    for &i in &subset.indices {
        for m in truths[i].manoeuvres.iter().flatten() {
            subset.steps[m.label() as usize] += 1;
        }
    }
    Ok(subset)
}
