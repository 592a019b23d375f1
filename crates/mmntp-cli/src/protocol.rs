//! The protocol choices the command line and the Python package share: the split `prepare`
//! uses (and its default per format), and the command line's names of such choices for
//! callers without clap.

use clap::ValueEnum;
use mmntp_data::source::Format;
use mmntp_data::SplitMethod;

/// How `prepare --split` (and `mmntp.prepare(split=)`) assigns tracks to train, val and test.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SplitArg {
    /// Per recording by vehicle id: ids up to 70 % of the largest go to train, up to 80 % to
    /// val, the rest to test (the CS-LSTM protocol the paper follows).
    CsLstm,
    /// All tracks pooled, shuffled with --seed and cut 70/10/20 (the reference code's split).
    Tracks,
    /// The paper's exiD protocol by recording: 39, 53, 61 and 78 test; 40-52, 54-60, 62-72
    /// and 79-92 train and val (tracks shuffled with --seed, 90/10); other recordings refused.
    Exid,
}

impl SplitArg {
    pub fn method(self) -> SplitMethod {
        match self {
            SplitArg::CsLstm => SplitMethod::CsLstm,
            SplitArg::Tracks => SplitMethod::Tracks,
            SplitArg::Exid => SplitMethod::Exid,
        }
    }
}

/// The split when none is named: the paper's (CS-LSTM) for highD and NGSIM, whose
/// recordings are long and whose vehicle ids count up in time; shuffled tracks for CommonRoad
/// (each scenario is a few seconds cut from a recording, with its own ids, so an id range
/// within it is no time range) and exiD: the paper's exiD split by recording
/// ([`SplitMethod::Exid`], `--split exid`) refuses every recording outside its lists, so it
/// is asked for by name (see docs/PROTOCOL.md).
pub fn default_split(format: Format) -> SplitMethod {
    match format {
        Format::Highd | Format::Ngsim => SplitMethod::CsLstm,
        Format::CommonRoad | Format::Exid => SplitMethod::Tracks,
    }
}

/// The split `split` names, or the default for `format` when it is `None`.
pub fn split_method(split: Option<SplitArg>, format: Format) -> SplitMethod {
    split.map_or_else(|| default_split(format), SplitArg::method)
}

/// One of the command line's values of `T` by its name there (`cs-lstm`, `steps`, `top-3`,
/// ...), for callers without clap (the Python package); the error lists the names.
pub fn parse_value<T: ValueEnum>(name: &str, what: &str) -> Result<T, String> {
    T::from_str(name, false).map_err(|_| {
        let names: Vec<String> = T::value_variants()
            .iter()
            .filter_map(|v| v.to_possible_value().map(|p| p.get_name().to_string()))
            .collect();
        format!("unknown {what} {name:?}: use {}", names.join(" or "))
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scoring::{BalanceArg, PlausibilityArg};

    #[test]
    fn names_are_the_command_lines_and_meta_jsons() {
        for arg in [SplitArg::CsLstm, SplitArg::Tracks] {
            let name = arg.method().name();
            assert_eq!(parse_value::<SplitArg>(name, "split"), Ok(arg));
        }
        assert_eq!(
            parse_value::<PlausibilityArg>("top-3", "modes"),
            Ok(PlausibilityArg::Top3)
        );
        assert_eq!(
            parse_value::<BalanceArg>("classes", "balance"),
            Ok(BalanceArg::Classes)
        );
        let e = parse_value::<BalanceArg>("equal", "balance").unwrap_err();
        assert_eq!(e, "unknown balance \"equal\": use steps or classes");
    }

    #[test]
    fn the_default_split_is_the_papers_for_highd_and_ngsim_only() {
        assert_eq!(split_method(None, Format::Highd), SplitMethod::CsLstm);
        assert_eq!(split_method(None, Format::Ngsim), SplitMethod::CsLstm);
        assert_eq!(split_method(None, Format::CommonRoad), SplitMethod::Tracks);
        assert_eq!(split_method(None, Format::Exid), SplitMethod::Tracks);
        assert_eq!(
            split_method(Some(SplitArg::Tracks), Format::Highd),
            SplitMethod::Tracks
        );
    }
}
