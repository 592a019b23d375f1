//! Every vehicle around a window's target at each predicted step, from the recordings: the
//! collision check's obstacles when the recordings are at hand (`mmntp evaluate --format`).
//!
//! A window's [`WindowSet::sv_boxes`] hold only the eight SVs chosen at the last observed
//! step; the paper (and the reference's TrajPredVis) checks collisions against every vehicle
//! in each future frame: a vehicle two lanes away, one that enters later, the vehicle ahead
//! of the preceding one. [`SceneIndex::boxes`] gives those, in the window's common frame.

use std::collections::HashMap;

use crate::error::DataError;
use crate::features::{decimation_factor, to_common};
use crate::recording::Recording;
use crate::windows::{WindowConfig, WindowSet};

/// Vehicles farther than this from the target's true position at a step, along the road,
/// are left out of that step's list (m). A predicted position 100 m off the truth misses
/// every metric by far more than a collision could add; the bound keeps the lists short.
pub const SCENE_RANGE_M: f64 = 100.0;

/// One obstacle: centre `[lat, long]` relative to the target's last observed centre in the
/// target's common frame (m), then length and width (m), as [`WindowSet::sv_box`] gives them.
pub type SceneBox = [f32; 4];

/// Per recording, the rows of every track at each kept (decimated) frame.
#[derive(Debug)]
pub struct SceneIndex<'a> {
    recordings: &'a [Recording],
    decimation: Vec<i64>,
    /// Per recording: frame -> (track position, row).
    at_frame: Vec<HashMap<i64, Vec<(u32, u32)>>>,
}

impl<'a> SceneIndex<'a> {
    /// Indexes `recordings`, in the order whose positions [`WindowSet::recording`] holds (as
    /// [`crate::dataset::windows_of`] numbers them).
    pub fn new(recordings: &'a [Recording], config: &WindowConfig) -> Result<Self, DataError> {
        let mut decimation = Vec::with_capacity(recordings.len());
        let mut at_frame = Vec::with_capacity(recordings.len());
        for recording in recordings {
            let d = decimation_factor(recording, config.step_rate)?;
            let mut frames: HashMap<i64, Vec<(u32, u32)>> = HashMap::new();
            for (t, track) in recording.tracks.iter().enumerate() {
                for (row, &frame) in track.frame.iter().enumerate() {
                    if frame % d == 0 {
                        frames
                            .entry(frame)
                            .or_default()
                            .push((t as u32, row as u32));
                    }
                }
            }
            decimation.push(d);
            at_frame.push(frames);
        }
        Ok(SceneIndex {
            recordings,
            decimation,
            at_frame,
        })
    }

    /// Window `w`'s obstacles at each of its predicted steps: every other vehicle of its
    /// recording present at that step's frame, on either carriageway, within
    /// [`SCENE_RANGE_M`] along the road of the target's true position then. `None` when the
    /// window's recording is not among the indexed ones.
    pub fn boxes(&self, windows: &WindowSet, w: usize) -> Option<Vec<Vec<SceneBox>>> {
        let r = windows.recording[w] as usize;
        let recording = self.recordings.get(r)?;
        let frames = &self.at_frame[r];
        let d = self.decimation[r];
        let direction = windows.driving_direction(w);
        let (origin_lat, origin_long) =
            to_common(direction, windows.origin_x[w], windows.origin_y[w]);
        let tv = windows.track_id[w];
        let mut truth_long = 0.0f64;
        let steps = windows.target(w).chunks_exact(2).enumerate();
        Some(
            steps
                .map(|(t, step)| {
                    truth_long += f64::from(step[1]);
                    let frame = windows.last_observed_frame[w] + (t as i64 + 1) * d;
                    frames
                        .get(&frame)
                        .into_iter()
                        .flatten()
                        .filter_map(|&(k, row)| {
                            let track = &recording.tracks[k as usize];
                            if track.id == tv {
                                return None;
                            }
                            let (x, y) = track.centre(row as usize);
                            let (lat, long) = to_common(direction, x, y);
                            let (lat, long) = (lat - origin_lat, long - origin_long);
                            ((long - truth_long).abs() <= SCENE_RANGE_M).then_some([
                                lat as f32,
                                long as f32,
                                track.length as f32,
                                track.width as f32,
                            ])
                        })
                        .collect()
                })
                .collect(),
        )
    }
}
