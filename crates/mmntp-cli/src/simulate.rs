//! `mmntp simulate`: synthetic highway recordings in highD format.

use std::path::PathBuf;

use clap::{Args, ValueEnum};
use mmntp_data::synthetic::{lane_changes_per_direction, Profile, PROFILES};
use mmntp_data::write_synthetic;

use crate::output::emit;

/// `--profile`: one traffic regime, or `mixed` (recording i gets the i-th profile of
/// us-freeway, on-ramp, off-ramp, lane-drop, motorway, cyclically).
#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ProfileArg {
    Motorway,
    UsFreeway,
    OnRamp,
    OffRamp,
    LaneDrop,
    Mixed,
}

impl ProfileArg {
    /// The profile of recording `index` (0-based).
    pub fn profile(self, index: usize) -> Profile {
        match self {
            ProfileArg::Motorway => Profile::Motorway,
            ProfileArg::UsFreeway => Profile::UsFreeway,
            ProfileArg::OnRamp => Profile::OnRamp,
            ProfileArg::OffRamp => Profile::OffRamp,
            ProfileArg::LaneDrop => Profile::LaneDrop,
            ProfileArg::Mixed => PROFILES[index % PROFILES.len()],
        }
    }
}

/// Writes N synthetic recordings (`01_tracks.csv`, `01_tracksMeta.csv`,
/// `01_recordingMeta.csv`, `02_...`) that every highD reader accepts. Each recording's
/// lanes, lane width, demand, ramps, frame rate and measurement noise are drawn from its
/// profile with its seed; `XX_recordingMeta.csv` names the profile in a `profile` column.
#[derive(Args, Debug)]
pub struct SimulateArgs {
    /// Directory for the highD files (created if needed).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Number of recordings, ids 01, 02, ...
    #[arg(long, default_value_t = 2, value_name = "N")]
    pub recordings: usize,
    /// Recorded minutes per recording (after the profile's warm-up).
    #[arg(long, default_value_t = 10.0, value_name = "M")]
    pub minutes: f64,
    /// Traffic profile.
    #[arg(long, value_enum, default_value_t = ProfileArg::Mixed)]
    pub profile: ProfileArg,
    /// Main lanes per carriageway (1-6), instead of the profile's draw.
    #[arg(long, value_name = "L")]
    pub lanes: Option<usize>,
    /// Master seed; recording i gets its own seed derived from it.
    #[arg(long, default_value_t = 1, value_name = "S")]
    pub seed: u64,
    /// Arrivals per hour on each carriageway, instead of the profile's draw.
    #[arg(long, value_name = "VEH_PER_H")]
    pub flow: Option<f64>,
    /// Standard deviation of the position noise on the written x and y, metres, instead of
    /// the profile's draw (0 = exact positions and box sizes).
    #[arg(long, value_name = "STD")]
    pub noise: Option<f64>,
    /// Standard deviation of the driver noise on each driver's IDM acceleration, m/s^2, instead
    /// of the profile's draw (0 = the deterministic IDM; the correlation time stays drawn).
    #[arg(long, value_name = "STD")]
    pub driver_noise: Option<f64>,
    /// Output frame rate in Hz (25 = highD, 10 = NGSIM), instead of the profile's draw.
    #[arg(long, value_name = "HZ")]
    pub frame_rate: Option<f64>,
    /// Write into a directory that already holds highD recordings, replacing those with the
    /// same ids.
    #[arg(long)]
    pub force: bool,
}

/// The seed of recording `index` (0-based): SplitMix64 of the master seed and the index, so
/// neighbouring master seeds do not share recordings (seed S recording 2 is not seed S+1
/// recording 1).
pub fn recording_seed(master: u64, index: usize) -> u64 {
    let mut z = master
        .wrapping_add((index as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15))
        .wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

pub fn run(args: &SimulateArgs) -> Result<(), String> {
    if args.recordings == 0 || args.recordings > 99 {
        return Err(format!(
            "--recordings must be between 1 and 99 (highD ids are two digits), got {}",
            args.recordings
        ));
    }
    if !args.force {
        let existing = std::fs::read_dir(&args.out)
            .into_iter()
            .flatten()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .find(|n| {
                ["_tracks.csv", "_tracksMeta.csv", "_recordingMeta.csv"]
                    .iter()
                    .any(|s| n.ends_with(s))
            });
        if let Some(name) = existing {
            return Err(format!(
                "{} already holds recordings ({name}); use --force to replace them or choose \
                 another --out",
                args.out.display()
            ));
        }
    }
    for index in 0..args.recordings {
        let name = format!("{:02}", index + 1);
        let profile = args.profile.profile(index);
        let mut config = profile.config(recording_seed(args.seed, index), args.minutes);
        if let Some(lanes) = args.lanes {
            config.lanes_per_direction = lanes;
        }
        if let Some(flow) = args.flow {
            config.flow_per_direction = flow;
        }
        if let Some(noise) = args.noise {
            config.noise_std = noise;
            if noise == 0.0 {
                config.box_noise_std = 0.0;
            }
        }
        if let Some(std) = args.driver_noise {
            config.driver_noise.0 = std;
        }
        if let Some(rate) = args.frame_rate {
            config.frame_rate = rate;
        }
        let (synthetic, paths) =
            write_synthetic(&args.out, &name, &config).map_err(|e| e.to_string())?;
        let recording = &synthetic.recording;
        let frames = match (
            recording
                .tracks
                .iter()
                .filter_map(|t| t.frame.first())
                .min(),
            recording.tracks.iter().filter_map(|t| t.frame.last()).max(),
        ) {
            (Some(first), Some(last)) => last - first + 1,
            _ => 0,
        };
        let [upper, lower] = lane_changes_per_direction(recording);
        emit(&format!(
            "{}: {}, {} lanes of {:.2} m, {} vehicles, {} frames ({:.1} min at {} Hz), lane \
             changes: {} upper (direction 1), {} lower (direction 2), {} arrivals dropped\n",
            paths.tracks.display(),
            profile.name(),
            config.total_lanes(),
            config.lane_width,
            recording.tracks.len(),
            frames,
            frames as f64 / recording.frame_rate / 60.0,
            recording.frame_rate,
            upper,
            lower,
            synthetic.stats.arrivals_dropped.iter().sum::<usize>(),
        ))?;
    }
    Ok(())
}
