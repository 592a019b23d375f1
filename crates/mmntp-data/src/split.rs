//! Splitting by track, balancing and min-max statistics (SPEC section 1.2, items 9-11).

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::DataError;
use crate::features::FEATURES;
use crate::labels::LK;
use crate::windows::WindowSet;

/// Which split a track's windows go to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Split {
    Train,
    Val,
    Test,
}

impl Split {
    pub const ALL: [Split; 3] = [Split::Train, Split::Val, Split::Test];

    /// The file stem and NPZ prefix (`train`, `val`, `test`).
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }
}

/// How tracks are assigned to the splits.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SplitMethod {
    /// The tracks of every recording pooled, sorted, shuffled with the seed and cut at the
    /// fractions (what the reference code, TrajPred, does).
    #[default]
    Tracks,
    /// The CS-LSTM protocol (Deo and Trivedi 2018) that the paper follows through Tang et
    /// al. 2019: per recording, with `m` its largest vehicle id, ids up to
    /// `round(train * m)` go to train, ids up to `round((train + val) * m)` to val and the
    /// rest to test (fractions normalised to sum 1). Ids count up in order of appearance,
    /// so this is roughly a chronological split of each recording; no seed is involved.
    CsLstm,
    /// The paper's exiD protocol, by recording (the reference's
    /// `config/datasets/exid_{train,test}.yaml`, the four locations with a single-lane
    /// merge): recordings [`EXID_TEST`] are the test set; [`EXID_TRAIN_VAL`] are train and
    /// val, their tracks shuffled with the seed and cut 90/10 as the reference's
    /// `train: 0.9, val: 0.1`. Any other recording (exiD 00-38 and 73-77 have no such merge)
    /// is refused. A recording is known by its name, exiD's two-digit `recordingId`.
    Exid,
}

/// The test recordings of [`SplitMethod::Exid`], one per merge location.
pub const EXID_TEST: [u32; 4] = [39, 53, 61, 78];
/// The train and val recordings of [`SplitMethod::Exid`] (recording 39's location less 39,
/// and so on; the reference notes that recording 39 "has been deleted" from training).
pub const EXID_TRAIN_VAL: [std::ops::RangeInclusive<u32>; 4] = [40..=52, 54..=60, 62..=72, 79..=92];
/// The share of the train-and-val tracks that [`SplitMethod::Exid`] puts in train.
pub const EXID_TRAIN_SHARE: f64 = 0.9;

impl SplitMethod {
    pub const ALL: [SplitMethod; 3] = [SplitMethod::Tracks, SplitMethod::CsLstm, SplitMethod::Exid];

    /// The name on the command line and in `meta.json` (`tracks`, `cs-lstm`).
    pub fn name(self) -> &'static str {
        match self {
            SplitMethod::Tracks => "tracks",
            SplitMethod::CsLstm => "cs-lstm",
            SplitMethod::Exid => "exid",
        }
    }
}

/// How tracks are split and windows balanced. `Default` is the SPEC's 70/10/20 with
/// balancing of train and val, by shuffled tracks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SplitConfig {
    pub train: f64,
    pub val: f64,
    pub test: f64,
    /// Seeds the track shuffle and the choice of lane-keep windows.
    pub seed: u64,
    /// Balance train and val (SPEC item 10); the test split is never balanced.
    pub balance: bool,
    /// How tracks go to the splits (absent in datasets prepared before the choice existed,
    /// which all used [`SplitMethod::Tracks`]).
    #[serde(default)]
    pub method: SplitMethod,
}

impl Default for SplitConfig {
    fn default() -> Self {
        SplitConfig {
            train: 0.7,
            val: 0.1,
            test: 0.2,
            seed: 0,
            balance: true,
            method: SplitMethod::Tracks,
        }
    }
}

impl SplitConfig {
    pub fn validate(&self) -> Result<(), DataError> {
        let parts = [self.train, self.val, self.test];
        if parts.iter().any(|f| !(f.is_finite() && *f >= 0.0)) || parts.iter().sum::<f64>() <= 0.0 {
            return Err(DataError::InvalidConfig {
                reason: format!(
                    "split fractions must be non-negative with a positive sum, got {}/{}/{}",
                    self.train, self.val, self.test
                ),
            });
        }
        Ok(())
    }
}

/// What [`split_tracks`] needs to know of a recording.
#[derive(Debug, Clone, Copy)]
pub struct SplitRecording<'a> {
    /// The recording's name ([`crate::Recording::name`]), read by [`SplitMethod::Exid`].
    pub name: &'a str,
    /// Its largest vehicle id (every vehicle of it, also those too short for a window), read
    /// by [`SplitMethod::CsLstm`].
    pub largest_id: u32,
}

/// Assigns each of `tracks` (the `(recording, track id)` keys, in any order) to a split by
/// `config.method`; `recording(r)` describes recording `r`. Returns one split per key, in
/// the order given; [`SplitMethod::Exid`] refuses a recording outside its lists.
pub fn split_tracks<'a>(
    tracks: &[(u32, u32)],
    recording: impl Fn(u32) -> SplitRecording<'a>,
    config: &SplitConfig,
) -> Result<Vec<Split>, DataError> {
    let largest_id = |r: u32| recording(r).largest_id;
    Ok(match config.method {
        SplitMethod::Tracks => split_shuffled(tracks, config),
        SplitMethod::Exid => split_exid(tracks, |r| recording(r).name, config.seed)?,
        SplitMethod::CsLstm => {
            let total = config.train + config.val + config.test;
            let (train, val) = (config.train / total, config.val / total);
            tracks
                .iter()
                .map(|&(r, id)| {
                    let max = f64::from(largest_id(r));
                    // MATLAB's `round` (half away from zero), as CS-LSTM's preprocessing.
                    let (ul1, ul2) = ((train * max).round(), ((train + val) * max).round());
                    let id = f64::from(id);
                    if id <= ul1 {
                        Split::Train
                    } else if id <= ul2 {
                        Split::Val
                    } else {
                        Split::Test
                    }
                })
                .collect()
        }
    })
}

/// [`SplitMethod::Exid`]: the test recordings' tracks to test, the train-and-val recordings'
/// tracks through [`split_shuffled`] at 90/10.
fn split_exid<'a>(
    tracks: &[(u32, u32)],
    name: impl Fn(u32) -> &'a str,
    seed: u64,
) -> Result<Vec<Split>, DataError> {
    let mut test = vec![false; tracks.len()];
    for (i, &(r, _)) in tracks.iter().enumerate() {
        let name = name(r);
        let id: Option<u32> = name.parse().ok();
        match id {
            Some(id) if EXID_TEST.contains(&id) => test[i] = true,
            Some(id) if EXID_TRAIN_VAL.iter().any(|range| range.contains(&id)) => {}
            _ => {
                return Err(DataError::InvalidConfig {
                    reason: format!(
                        "--split exid: recording {name:?} is not one of the paper's exiD \
                         recordings (test {EXID_TEST:?}; train and val 40-52, 54-60, 62-72, \
                         79-92); use --split tracks for other recordings"
                    ),
                })
            }
        }
    }
    let rest: Vec<(u32, u32)> = tracks
        .iter()
        .zip(&test)
        .filter(|(_, &t)| !t)
        .map(|(&k, _)| k)
        .collect();
    let cut = SplitConfig {
        train: EXID_TRAIN_SHARE,
        val: 1.0 - EXID_TRAIN_SHARE,
        test: 0.0,
        seed,
        ..SplitConfig::default()
    };
    let mut shuffled = split_shuffled(&rest, &cut).into_iter();
    Ok(test
        .iter()
        .map(|&t| {
            if t {
                Split::Test
            } else {
                shuffled.next().expect("one split per train-and-val track")
            }
        })
        .collect())
}

/// [`SplitMethod::Tracks`]: the keys are sorted, shuffled with `seed`, and cut at the
/// (normalised) fractions, the train and val counts rounded to the nearest track and test
/// taking the rest.
fn split_shuffled(tracks: &[(u32, u32)], config: &SplitConfig) -> Vec<Split> {
    let mut order: Vec<usize> = (0..tracks.len()).collect();
    order.sort_by_key(|&i| tracks[i]);
    order.dedup_by_key(|i| tracks[*i]);
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    order.shuffle(&mut rng);
    let total = config.train + config.val + config.test;
    let n = order.len() as f64;
    let n_train = ((config.train / total) * n).round() as usize;
    let n_val = (((config.val / total) * n).round() as usize).min(order.len() - n_train);
    let mut by_key = std::collections::HashMap::with_capacity(order.len());
    for (rank, &i) in order.iter().enumerate() {
        let split = if rank < n_train {
            Split::Train
        } else if rank < n_train + n_val {
            Split::Val
        } else {
            Split::Test
        };
        by_key.insert(tracks[i], split);
    }
    tracks.iter().map(|key| by_key[key]).collect()
}

/// Indices of the windows that balancing keeps, ascending: every window with a lane-change
/// step among its predicted steps, then randomly chosen (with `seed`) pure lane-keep windows
/// until the kept windows' LK future steps reach their LC future steps. Since a lane-keep
/// window adds `T_pred` LK steps at once, LK ends at most `T_pred - 1` steps above LC.
pub fn balance(windows: &WindowSet, seed: u64) -> Vec<usize> {
    balance_by(windows.len(), |w| windows.future_labels(w), seed)
}

/// [`balance`] over `count` windows whose future labels `future(i)` gives.
pub fn balance_by<'a>(count: usize, future: impl Fn(usize) -> &'a [u8], seed: u64) -> Vec<usize> {
    balance_counts(
        count,
        |w| {
            let labels = future(w);
            (labels.iter().filter(|&&m| m == LK).count(), labels.len())
        },
        seed,
    )
}

/// The one balancing rule (SPEC 1.2 item 10), over `count` windows whose numbers of
/// lane-keep and of all predicted steps `steps(w)` gives: [`balance_by`] for windows in
/// memory, and streaming preparation's plan for its byte per window.
pub(crate) fn balance_counts(
    count: usize,
    steps: impl Fn(usize) -> (usize, usize),
    seed: u64,
) -> Vec<usize> {
    let mut kept = Vec::new();
    let mut lane_keep = Vec::new();
    let (mut lk_steps, mut lc_steps) = (0usize, 0usize);
    for w in 0..count {
        let (lk, len) = steps(w);
        if lk < len {
            kept.push(w);
            lk_steps += lk;
            lc_steps += len - lk;
        } else {
            lane_keep.push(w);
        }
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    lane_keep.shuffle(&mut rng);
    for w in lane_keep {
        if lk_steps >= lc_steps {
            break;
        }
        lk_steps += steps(w).1;
        kept.push(w);
    }
    kept.sort_unstable();
    kept
}

/// Min-max statistics of the 18 input features and the 2 target channels (`[lat, long]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Statistics {
    pub input_min: [f32; FEATURES],
    pub input_max: [f32; FEATURES],
    pub target_min: [f32; 2],
    pub target_max: [f32; 2],
}

/// `(x - min) / (max - min)`, or `0` for a channel that is constant in the training split
/// (`max == min`), whatever `x` is. The one constant-channel rule of the project (the
/// checkpoint's `Normalisation` de-normalises such a target channel to `min`, the inverse):
/// a channel that never varied in training carries no information, and the model's weights
/// for it were never trained, so the model must see the value it always saw (0) on any other
/// data too. `x - min` would feed it, say, `3.66 - 4.0` for a synthetic model's constant
/// 4 m lane width on NGSIM, a value it never saw, through untrained weights.
fn scale(x: f32, min: f32, max: f32) -> f32 {
    let range = max - min;
    if range > 0.0 {
        (x - min) / range
    } else {
        0.0
    }
}

/// The inverse of [`scale`]: a constant channel comes back as its one training value `min`.
fn unscale(x: f32, min: f32, max: f32) -> f32 {
    let range = max - min;
    if range > 0.0 {
        x * range + min
    } else {
        min
    }
}

impl Statistics {
    /// Over every observed step and every predicted step of `windows` (the whole training
    /// split; SPEC Deviation: the reference used only its last file). `None` when empty.
    pub fn from_windows(windows: &WindowSet) -> Option<Statistics> {
        if windows.is_empty() {
            return None;
        }
        let mut stats = Statistics {
            input_min: [f32::INFINITY; FEATURES],
            input_max: [f32::NEG_INFINITY; FEATURES],
            target_min: [f32::INFINITY; 2],
            target_max: [f32::NEG_INFINITY; 2],
        };
        for row in windows.inputs.chunks_exact(FEATURES) {
            for (f, &v) in row.iter().enumerate() {
                stats.input_min[f] = stats.input_min[f].min(v);
                stats.input_max[f] = stats.input_max[f].max(v);
            }
        }
        for row in windows.targets.chunks_exact(2) {
            for (c, &v) in row.iter().enumerate() {
                stats.target_min[c] = stats.target_min[c].min(v);
                stats.target_max[c] = stats.target_max[c].max(v);
            }
        }
        Some(stats)
    }

    /// Fills `inputs_normalised` from `inputs`.
    pub fn normalise_inputs(&self, windows: &mut WindowSet) {
        windows.inputs_normalised = self.normalised(&windows.inputs);
    }

    /// Normalised copies of raw inputs (`18` features per step): the one input normalisation
    /// (every model input goes through it, with the statistics stored in the checkpoint).
    pub fn normalised(&self, inputs: &[f32]) -> Vec<f32> {
        use rayon::prelude::*;
        const CHUNK: usize = FEATURES * 1024;
        let rows = |dst: &mut [f32], src: &[f32]| {
            for (d, s) in dst
                .chunks_exact_mut(FEATURES)
                .zip(src.chunks_exact(FEATURES))
            {
                for f in 0..FEATURES {
                    d[f] = scale(s[f], self.input_min[f], self.input_max[f]);
                }
            }
        };
        let mut normalised = vec![0.0f32; inputs.len()];
        // One window at a time (prediction, training samples) stays on this thread.
        if inputs.len() <= CHUNK {
            rows(&mut normalised, inputs);
        } else {
            normalised
                .par_chunks_mut(CHUNK)
                .zip(inputs.par_chunks(CHUNK))
                .for_each(|(dst, src)| rows(dst, src));
        }
        normalised
    }

    /// Normalised `[d_lat, d_long]` pairs, for training on targets in normalised units.
    pub fn normalise_targets(&self, displacements: &[f32]) -> Vec<f32> {
        displacements
            .iter()
            .enumerate()
            .map(|(i, &v)| scale(v, self.target_min[i % 2], self.target_max[i % 2]))
            .collect()
    }

    /// Back to metres: the inverse of [`Statistics::normalise_targets`].
    pub fn denormalise_targets(&self, normalised: &[f32]) -> Vec<f32> {
        normalised
            .iter()
            .enumerate()
            .map(|(i, &v)| unscale(v, self.target_min[i % 2], self.target_max[i % 2]))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cs_lstm_split_by_hand() {
        // Recording 0: largest id 10, so train ids <= 7, val id 8, test ids 9 and 10.
        // Recording 1: largest id 25 (a vehicle too short for a window, not among the keys):
        // round(17.5) = 18 and round(20.0) = 20.
        let keys = [
            (0, 1),
            (0, 7),
            (0, 8),
            (0, 9),
            (0, 10),
            (1, 18),
            (1, 19),
            (1, 20),
            (1, 21),
        ];
        let config = SplitConfig {
            method: SplitMethod::CsLstm,
            ..SplitConfig::default()
        };
        let largest = |r: u32| SplitRecording {
            name: "01",
            largest_id: [10, 25][r as usize],
        };
        use Split::{Test, Train, Val};
        assert_eq!(
            split_tracks(&keys, largest, &config).unwrap(),
            [Train, Train, Val, Test, Test, Train, Val, Val, Test]
        );
        // The seed plays no part.
        let seeded = SplitConfig { seed: 9, ..config };
        assert_eq!(
            split_tracks(&keys, largest, &seeded).unwrap(),
            split_tracks(&keys, largest, &config).unwrap()
        );
    }

    #[test]
    fn track_split_is_by_shuffled_count_not_by_id() {
        // 10 tracks with ids 1..=10 in one recording: the track split keeps 7 train tracks,
        // 1 val and 2 test, but not ids 1..=7 in train for every seed.
        let keys: Vec<(u32, u32)> = (1..=10).map(|id| (0, id)).collect();
        let by_id = (0..20u64).all(|seed| {
            let config = SplitConfig {
                seed,
                ..SplitConfig::default()
            };
            let one = |_| SplitRecording {
                name: "01",
                largest_id: 10,
            };
            let s = split_tracks(&keys, one, &config).unwrap();
            assert_eq!(s.iter().filter(|&&x| x == Split::Train).count(), 7);
            assert_eq!(s.iter().filter(|&&x| x == Split::Val).count(), 1);
            s[..7].iter().all(|&x| x == Split::Train)
        });
        assert!(!by_id);
    }

    #[test]
    fn the_exid_split_is_by_recording() {
        // Recordings 39 (test), 40 and 92 (train and val), 20 tracks each.
        let names = ["39", "40", "92"];
        let keys: Vec<(u32, u32)> = (0..3u32)
            .flat_map(|r| (1..=20).map(move |id| (r, id)))
            .collect();
        let recording = |r: u32| SplitRecording {
            name: names[r as usize],
            largest_id: 20,
        };
        let config = SplitConfig {
            method: SplitMethod::Exid,
            seed: 3,
            ..SplitConfig::default()
        };
        let s = split_tracks(&keys, recording, &config).unwrap();
        assert_eq!(s.len(), keys.len());
        // Every track of 39 and only those are test.
        for (&(r, _), split) in keys.iter().zip(&s) {
            assert_eq!(
                *split == Split::Test,
                r == 0,
                "recording {}",
                names[r as usize]
            );
        }
        // 40 tracks of train and val: 36 train, 4 val, drawn from both recordings.
        let val: Vec<u32> = keys
            .iter()
            .zip(&s)
            .filter(|(_, &x)| x == Split::Val)
            .map(|(&(r, _), _)| r)
            .collect();
        assert_eq!(val.len(), 4);
        assert_eq!(s.iter().filter(|&&x| x == Split::Train).count(), 36);
        // A recording outside the protocol (no single-lane merge) is refused by name.
        let other = |_| SplitRecording {
            name: "75",
            largest_id: 20,
        };
        let err = split_tracks(&keys, other, &config).unwrap_err().to_string();
        assert!(err.contains("\"75\""), "{err}");
        // The other methods ignore the names.
        let tracks = SplitConfig {
            method: SplitMethod::Tracks,
            ..config
        };
        assert!(split_tracks(&keys, other, &tracks).is_ok());
    }
}
