//! Recording: each frame, the vehicles whose box centre is inside the section become highD
//! rows (image axes, box corner), kept per track, all of them for a batch run or the last
//! few seconds for a live one.

use super::{Simulation, Vehicle, DIRECTIONS};
use crate::features::direction_sign;
use crate::neighbours::fill_neighbours;
use crate::recording::{DrivingDirection, Recording, SourceFormat, Track};
use crate::synthetic::labels::lane_id;

/// One vehicle's row in one frame, image axes.
#[derive(Debug, Clone, Copy)]
pub(super) struct Row {
    x: f64,
    y: f64,
    x_velocity: f64,
    y_velocity: f64,
    x_acceleration: f64,
    y_acceleration: f64,
    lane_id: i32,
}

/// The tracks recorded so far, with a bounded history when asked.
#[derive(Debug, Clone)]
pub(super) struct Recorder {
    /// Every track so far, in id order: track `id` at index `id - 1` (ids are given in the
    /// order vehicles first enter the section, as the batch recording numbers them).
    tracks: Vec<Track>,
    /// Frames kept per track (`None`: all). Rows are dropped in blocks of this many, so a
    /// track holds between `keep` and `2 * keep` of its latest frames.
    keep: Option<usize>,
    /// Indices of the tracks that still hold rows, increasing.
    held: Vec<usize>,
}

impl Recorder {
    pub(super) fn new(keep: Option<usize>) -> Self {
        Recorder {
            tracks: Vec::new(),
            keep: keep.map(|k| k.max(1)),
            held: Vec::new(),
        }
    }

    pub(super) fn keep(&self) -> Option<usize> {
        self.keep
    }

    pub(super) fn set_keep(&mut self, keep: Option<usize>) {
        self.keep = keep.map(|k| k.max(1));
    }

    fn push(&mut self, id: u32, frame: i64, row: Row) {
        let index = id as usize - 1;
        let track = &mut self.tracks[index];
        if track.is_empty() {
            // In order, also for a track whose rows were all dropped and that records again
            // (an external vehicle put back into the section).
            let at = self.held.partition_point(|&i| i < index);
            self.held.insert(at, index);
        }
        track.frame.push(frame);
        track.x.push(row.x);
        track.y.push(row.y);
        track.x_velocity.push(row.x_velocity);
        track.y_velocity.push(row.y_velocity);
        track.x_acceleration.push(row.x_acceleration);
        track.y_acceleration.push(row.y_acceleration);
        track.lane_id.push(row.lane_id);
        // Filled when a recording is taken, from the frames it holds.
        track.neighbours.push([0; 8]);
    }

    /// Replaces track `id`'s row of `frame` if it is the track's last one.
    pub(super) fn overwrite_last(&mut self, id: u32, frame: i64, row: Row) {
        let track = &mut self.tracks[id as usize - 1];
        if track.frame.last() != Some(&frame) {
            return;
        }
        let r = track.len() - 1;
        track.x[r] = row.x;
        track.y[r] = row.y;
        track.x_velocity[r] = row.x_velocity;
        track.y_velocity[r] = row.y_velocity;
        track.x_acceleration[r] = row.x_acceleration;
        track.y_acceleration[r] = row.y_acceleration;
        track.lane_id[r] = row.lane_id;
    }

    /// Drops the rows older than the kept history, every `keep` frames.
    fn trim(&mut self, frame: i64) {
        let Some(keep) = self.keep else { return };
        let keep = keep as i64;
        if frame % keep != 0 {
            return;
        }
        let cutoff = frame - keep;
        let tracks = &mut self.tracks;
        self.held.retain(|&i| {
            let track = &tracks[i];
            let old = (cutoff - track.frame[0] + 1).clamp(0, track.len() as i64) as usize;
            if old == track.len() {
                // An empty track in place of the old one frees its rows and keeps the index.
                let (id, length, width) = (track.id, track.length, track.width);
                tracks[i] = Track::new(id, length, width, track.class, track.direction);
                return false;
            }
            let track = &mut tracks[i];
            track.frame.drain(..old);
            track.x.drain(..old);
            track.y.drain(..old);
            track.x_velocity.drain(..old);
            track.y_velocity.drain(..old);
            track.x_acceleration.drain(..old);
            track.y_acceleration.drain(..old);
            track.lane_id.drain(..old);
            track.neighbours.drain(..old);
            true
        });
    }

    /// Copies of the held tracks' rows of frames `first..=last`, tracks without such rows
    /// left out, in id order.
    pub(super) fn window(&self, first: i64, last: i64) -> Vec<Track> {
        let mut out = Vec::new();
        for &i in &self.held {
            let track = &self.tracks[i];
            let f0 = track.frame[0];
            let lo = (first - f0).clamp(0, track.len() as i64) as usize;
            let hi = (last - f0 + 1).clamp(0, track.len() as i64) as usize;
            if lo >= hi {
                continue;
            }
            let mut cut = Track::new(
                track.id,
                track.length,
                track.width,
                track.class,
                track.direction,
            );
            cut.frame = track.frame[lo..hi].to_vec();
            cut.x = track.x[lo..hi].to_vec();
            cut.y = track.y[lo..hi].to_vec();
            cut.x_velocity = track.x_velocity[lo..hi].to_vec();
            cut.y_velocity = track.y_velocity[lo..hi].to_vec();
            cut.x_acceleration = track.x_acceleration[lo..hi].to_vec();
            cut.y_acceleration = track.y_acceleration[lo..hi].to_vec();
            cut.lane_id = track.lane_id[lo..hi].to_vec();
            cut.neighbours = track.neighbours[lo..hi].to_vec();
            out.push(cut);
        }
        out
    }

    /// Every track that holds rows, in id order.
    pub(super) fn into_tracks(self) -> Vec<Track> {
        let mut tracks = self.tracks;
        tracks.retain(|t| !t.is_empty());
        tracks
    }
}

impl Simulation {
    /// Image y of the centre of lane `lane` (counted from the right) of direction `d`.
    fn lane_centre_y(&self, d: usize, lane: usize) -> f64 {
        let n = self.lanes();
        let (markings, from_top) = match DIRECTIONS[d] {
            // Moving -x, the driver's right is the top of the image.
            DrivingDirection::Upper => (&self.upper_markings, lane),
            DrivingDirection::Lower => (&self.lower_markings, n - 1 - lane),
        };
        0.5 * (markings[from_top] + markings[from_top + 1])
    }

    /// Box centre y, y velocity and y acceleration (image axes) at time `t`.
    pub(super) fn lateral(&self, v: &Vehicle, t: f64) -> (f64, f64, f64) {
        if let Some(driven) = &v.driven {
            // The common frame's lateral axis is `direction_sign * y`, its own inverse.
            let sign = direction_sign(DIRECTIONS[v.direction]);
            return (
                sign * driven.lateral,
                sign * driven.lateral_velocity,
                sign * driven.lateral_acceleration,
            );
        }
        // Leftwards is -y on the lower carriageway (moving +x), +y on the upper.
        let left = match DIRECTIONS[v.direction] {
            DrivingDirection::Upper => 1.0,
            DrivingDirection::Lower => -1.0,
        };
        let offset = left * v.driver.lane_offset;
        match v.change {
            None => (self.lane_centre_y(v.direction, v.lane) + offset, 0.0, 0.0),
            Some(c) => {
                let from = self.lane_centre_y(v.direction, c.from);
                let delta = self.lane_centre_y(v.direction, c.to) - from;
                let tau = ((t - c.start) / c.duration).clamp(0.0, 1.0);
                // Minimum-jerk profile: zero lateral speed and acceleration at both ends.
                let q = tau * tau * tau * (10.0 - 15.0 * tau + 6.0 * tau * tau);
                let dq = 30.0 * tau * tau * (1.0 - tau) * (1.0 - tau) / c.duration;
                let ddq = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau) / (c.duration * c.duration);
                (from + delta * q + offset, delta * dq, delta * ddq)
            }
        }
    }

    /// Vehicle `v`'s highD row at time `t`.
    pub(super) fn row(&self, v: &Vehicle, t: f64) -> Row {
        let length = self.config.section_length;
        let (centre_y, y_velocity, y_acceleration) = self.lateral(v, t);
        let (x, sign) = match DIRECTIONS[v.direction] {
            DrivingDirection::Upper => (length - v.s, -1.0),
            DrivingDirection::Lower => (v.s - v.length, 1.0),
        };
        Row {
            x,
            y: centre_y - v.width / 2.0,
            x_velocity: sign * v.v,
            y_velocity,
            x_acceleration: sign * v.a,
            y_acceleration,
            lane_id: lane_id(&self.all_markings, centre_y),
        }
    }

    /// Records frame `frame` (time `t`): every vehicle whose box centre is in the section;
    /// a vehicle gets its track id the first time.
    pub(super) fn record(&mut self, frame: i64, t: f64) {
        let length = self.config.section_length;
        for i in 0..self.vehicles.len() {
            let v = &self.vehicles[i];
            let centre = v.s - v.length / 2.0;
            if !(0.0..=length).contains(&centre) {
                continue;
            }
            let row = self.row(v, t);
            let id = match v.track {
                Some(id) => id,
                None => {
                    let id = self.recorder.tracks.len() as u32 + 1;
                    let track = Track::new(id, v.length, v.width, v.class, DIRECTIONS[v.direction]);
                    self.recorder.tracks.push(track);
                    self.vehicles[i].track = Some(id);
                    id
                }
            };
            self.recorder.push(id, frame, row);
        }
        self.recorder.trim(frame);
    }

    /// A recording of `tracks` on this road, with the neighbours filled from them (highD's
    /// neighbours of a frame depend on that frame's boxes only, so a window of frames gets
    /// the neighbours the whole recording has in those frames).
    pub(super) fn recording(&self, name: &str, mut tracks: Vec<Track>) -> Recording {
        // From the noise-free boxes, as highD's come from its smoothed tracks, with the one
        // neighbour finder the other readers use.
        fill_neighbours(&mut tracks);
        Recording {
            name: name.to_string(),
            source: SourceFormat::Synthetic,
            frame_rate: self.config.frame_rate,
            upper_lane_markings: self.upper_markings.clone(),
            lower_lane_markings: self.lower_markings.clone(),
            lower_road_edges: None,
            tracks,
        }
    }
}
