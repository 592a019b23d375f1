//! The three manoeuvre classes of highway driving and their labels `LK = 0, RLC = 1, LLC = 2`.

use std::fmt;

use serde::{Deserialize, Serialize};

/// Lane keep.
pub const LK: u8 = Manoeuvre::LaneKeep as u8;
/// Right lane change.
pub const RLC: u8 = Manoeuvre::RightLaneChange as u8;
/// Left lane change.
pub const LLC: u8 = Manoeuvre::LeftLaneChange as u8;
/// Number of manoeuvre classes (the width of every class distribution).
pub const MANOEUVRE_CLASSES: usize = Manoeuvre::ALL.len();

/// The three manoeuvre classes of highway driving, with the project's labels
/// `LK = 0, RLC = 1, LLC = 2`.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize, Default,
)]
pub enum Manoeuvre {
    #[default]
    #[serde(rename = "LK")]
    LaneKeep = 0,
    #[serde(rename = "RLC")]
    RightLaneChange = 1,
    #[serde(rename = "LLC")]
    LeftLaneChange = 2,
}

/// A label outside `0..=2`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UnknownManoeuvre {
    pub label: i64,
}

impl fmt::Display for UnknownManoeuvre {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "invalid manoeuvre label {}: expected 0 (LK), 1 (RLC) or 2 (LLC)",
            self.label
        )
    }
}

impl std::error::Error for UnknownManoeuvre {}

impl Manoeuvre {
    /// In label order, so `Manoeuvre::ALL[m.label() as usize] == m`.
    pub const ALL: [Manoeuvre; 3] = [
        Manoeuvre::LaneKeep,
        Manoeuvre::RightLaneChange,
        Manoeuvre::LeftLaneChange,
    ];

    pub fn from_label(label: i64) -> Result<Self, UnknownManoeuvre> {
        match label {
            0 => Ok(Manoeuvre::LaneKeep),
            1 => Ok(Manoeuvre::RightLaneChange),
            2 => Ok(Manoeuvre::LeftLaneChange),
            _ => Err(UnknownManoeuvre { label }),
        }
    }

    pub fn label(self) -> u8 {
        self as u8
    }

    pub fn short_name(self) -> &'static str {
        match self {
            Manoeuvre::LaneKeep => "LK",
            Manoeuvre::RightLaneChange => "RLC",
            Manoeuvre::LeftLaneChange => "LLC",
        }
    }

    /// The short name of a `u8` label, `"?"` for one outside `0..=2`.
    pub fn short_name_of(label: u8) -> &'static str {
        Manoeuvre::from_label(label.into()).map_or("?", Manoeuvre::short_name)
    }

    /// The class of a whole sample from its per-step labels: the first lane change in the
    /// future (the first step not labelled LK decides RLC or LLC), otherwise LK.
    pub fn class_of(labels: &[Manoeuvre]) -> Manoeuvre {
        labels
            .iter()
            .copied()
            .find(|&m| m != Manoeuvre::LaneKeep)
            .unwrap_or(Manoeuvre::LaneKeep)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_names_and_serde_names_agree() {
        assert_eq!((LK, RLC, LLC, MANOEUVRE_CLASSES), (0, 1, 2, 3));
        for (i, m) in Manoeuvre::ALL.into_iter().enumerate() {
            assert_eq!(m.label() as usize, i);
            assert_eq!(Manoeuvre::from_label(i as i64), Ok(m));
        }
        assert_eq!(
            Manoeuvre::ALL.map(Manoeuvre::short_name),
            ["LK", "RLC", "LLC"]
        );
        assert_eq!(Manoeuvre::short_name_of(2), "LLC");
        assert_eq!(Manoeuvre::short_name_of(3), "?");
        assert_eq!(
            Manoeuvre::from_label(-1),
            Err(UnknownManoeuvre { label: -1 })
        );
        assert_eq!(
            UnknownManoeuvre { label: 3 }.to_string(),
            "invalid manoeuvre label 3: expected 0 (LK), 1 (RLC) or 2 (LLC)"
        );
        assert_eq!(Manoeuvre::default(), Manoeuvre::LaneKeep);
    }

    #[test]
    fn a_sample_is_its_first_lane_change() {
        use Manoeuvre::*;
        assert_eq!(Manoeuvre::class_of(&[]), LaneKeep);
        assert_eq!(Manoeuvre::class_of(&[LaneKeep, LaneKeep]), LaneKeep);
        assert_eq!(
            Manoeuvre::class_of(&[LaneKeep, LeftLaneChange, RightLaneChange]),
            LeftLaneChange
        );
    }
}
