//! A test set balanced by manoeuvre class, for maxACC-K (paper Table II): accuracy on an
//! unbalanced set is dominated by lane keeping.
//!
//! The class of a sample is [`Manoeuvre::class_of`] its true labels: the first lane change in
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

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct BalancedSubset {
    /// Indices into the input, ascending.
    pub indices: Vec<usize>,
    /// Samples kept of each present class.
    pub per_class: usize,
    /// Samples of each class (LK, RLC, LLC) in the input.
    pub available: [usize; 3],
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
    Ok(balance_classes(&classes, seed))
}
