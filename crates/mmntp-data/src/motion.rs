//! Physically impossible motion: the one check every reader's recordings go through, and the
//! one repair `--repair` applies to them, whatever the format.
//!
//! A vehicle faster than [`MAX_SPEED_M_S`] between two frames, or whose velocity columns say
//! so, is a glitch in the recording (a position off by hundreds of metres for one frame, a
//! `1e30`, a unit error); left in, it would set the normalisation ranges of every window.
//! [`check_motion`] refuses it naming the recording, track and frame. [`repair_motion`]
//! mends what is isolated: runs of at most [`MAX_GLITCH_FRAMES`] consecutive frames that
//! disagree with the motion before and after them are replaced by linear interpolation
//! between the good frames on either side (positions, velocities and accelerations; lane and
//! neighbours carried from the earlier good frame), and such runs at a track's first or last
//! frames are dropped (the track is shortened). A longer run, or a track that is never
//! plausible, stays an error.

use crate::{DataError, Recording, Track};

/// Fastest plausible road vehicle, m/s (360 km/h).
pub const MAX_SPEED_M_S: f64 = 100.0;

/// The longest run of consecutive glitch frames [`repair_motion`] mends.
pub const MAX_GLITCH_FRAMES: usize = 5;

/// What [`repair_motion`] changed in one recording.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MotionRepairs {
    /// Tracks that had any glitch.
    pub tracks_repaired: usize,
    /// Glitch frames replaced by interpolation.
    pub frames_interpolated: usize,
    /// Glitch frames at a track's start or end, dropped.
    pub frames_dropped: usize,
}

impl MotionRepairs {
    /// Nothing was repaired.
    pub fn is_empty(&self) -> bool {
        self.tracks_repaired == 0
    }
}

fn impossible(recording: &Recording, track: &Track, i: usize, reason: String) -> DataError {
    DataError::ImpossibleMotion {
        recording: recording.name.clone(),
        track: track.id,
        frame: track.frame[i],
        reason,
    }
}

/// The first frame of `track` whose motion is impossible, as an error; `Ok` when there is none.
pub fn check_track(recording: &Recording, track: &Track) -> Result<(), DataError> {
    let rate = recording.frame_rate;
    for i in 1..track.len() {
        let (dx, dy) = (track.x[i] - track.x[i - 1], track.y[i] - track.y[i - 1]);
        let speed = dx.hypot(dy) * rate;
        if speed.is_nan() || speed > MAX_SPEED_M_S {
            return Err(impossible(
                recording,
                track,
                i,
                format!(
                    "jumps {:.1} m from frame {} to {} ({speed:.0} m/s, more than the \
                     {MAX_SPEED_M_S} m/s any vehicle drives): a glitch in the recording",
                    dx.hypot(dy),
                    track.frame[i - 1],
                    track.frame[i]
                ),
            ));
        }
    }
    if let Some(i) = (0..track.len()).find(|&i| !velocity_ok(track, i)) {
        return Err(impossible(
            recording,
            track,
            i,
            format!(
                "velocity {:.0} m/s is more than the {MAX_SPEED_M_S} m/s any vehicle drives",
                track.x_velocity[i].hypot(track.y_velocity[i]),
            ),
        ));
    }
    Ok(())
}

/// Refuses a recording with a track that moves faster than [`MAX_SPEED_M_S`] between two
/// frames, or whose velocity columns say it does, naming the track and frame.
pub fn check_motion(recording: &Recording) -> Result<(), DataError> {
    recording
        .tracks
        .iter()
        .try_for_each(|track| check_track(recording, track))
}

fn velocity_ok(track: &Track, i: usize) -> bool {
    track.x_velocity[i].hypot(track.y_velocity[i]) <= MAX_SPEED_M_S
}

/// Whether going from row `a` to row `b > a` is plausible.
fn reachable(track: &Track, a: usize, b: usize, rate: f64) -> bool {
    let d = (track.x[b] - track.x[a]).hypot(track.y[b] - track.y[a]);
    d * rate / (b - a) as f64 <= MAX_SPEED_M_S
}

/// Mends isolated glitches in every track (see the module text) and returns what it changed;
/// a glitch it cannot mend is the error [`check_motion`] gives, with the reason it stays.
pub fn repair_motion(recording: &mut Recording) -> Result<MotionRepairs, DataError> {
    let mut repairs = MotionRepairs::default();
    let rate = recording.frame_rate;
    let mut tracks = std::mem::take(&mut recording.tracks);
    let mut result = Ok(());
    for track in &mut tracks {
        if check_track(recording, track).is_ok() {
            continue;
        }
        match repair_track(track, rate) {
            Some((interpolated, dropped)) => {
                repairs.tracks_repaired += 1;
                repairs.frames_interpolated += interpolated;
                repairs.frames_dropped += dropped;
            }
            None => {
                let error = check_track(recording, track).unwrap_err();
                result = Err(match error {
                    DataError::ImpossibleMotion {
                        recording,
                        track,
                        frame,
                        reason,
                    } => DataError::ImpossibleMotion {
                        recording,
                        track,
                        frame,
                        reason: format!(
                            "{reason}; not repairable: the repair mends runs of at most \
                             {MAX_GLITCH_FRAMES} glitch frames between plausible ones"
                        ),
                    },
                    other => other,
                });
                break;
            }
        }
    }
    recording.tracks = tracks;
    result.map(|()| repairs)
}

/// Repairs one track in place: `(frames interpolated, frames dropped)`, or `None` (the track
/// unchanged) when a glitch is too long or the track never plausible.
fn repair_track(track: &mut Track, rate: f64) -> Option<(usize, usize)> {
    let n = track.len();
    // Rows whose own values are plausible; a first good row is one that starts two plausible
    // steps (or as many as the track has).
    let good = |t: &Track, i: usize| t.x[i].is_finite() && t.y[i].is_finite() && velocity_ok(t, i);
    let starts = |t: &Track, i: usize| {
        (i..n.min(i + 3)).all(|k| good(t, k))
            && (i + 1..n.min(i + 3)).all(|k| reachable(t, k - 1, k, rate))
    };
    let first = (0..n).find(|&i| starts(track, i))?;
    if first > MAX_GLITCH_FRAMES {
        return None;
    }
    let mut repaired = track.clone();
    let mut last_good = first;
    let mut interpolated = 0;
    for i in first + 1..n {
        if good(&repaired, i) && reachable(&repaired, last_good, i, rate) {
            if i - last_good > 1 {
                interpolate(&mut repaired, last_good, i);
                interpolated += i - last_good - 1;
            }
            last_good = i;
        } else if i - last_good > MAX_GLITCH_FRAMES {
            return None;
        }
    }
    let dropped = first + (n - 1 - last_good);
    repaired.truncate_to(first, last_good + 1);
    *track = repaired;
    Some((interpolated, dropped))
}

/// Replaces rows `a + 1 .. b` by linear interpolation between rows `a` and `b`.
fn interpolate(t: &mut Track, a: usize, b: usize) {
    let span = (b - a) as f64;
    for k in a + 1..b {
        let w = (k - a) as f64 / span;
        for column in [
            &mut t.x,
            &mut t.y,
            &mut t.x_velocity,
            &mut t.y_velocity,
            &mut t.x_acceleration,
            &mut t.y_acceleration,
        ] {
            column[k] = column[a] + w * (column[b] - column[a]);
        }
        t.lane_id[k] = t.lane_id[a];
        t.neighbours[k] = t.neighbours[a];
    }
}

impl Track {
    /// Keeps rows `start..end` only.
    fn truncate_to(&mut self, start: usize, end: usize) {
        fn keep<T>(v: &mut Vec<T>, start: usize, end: usize) {
            v.truncate(end);
            v.drain(..start);
        }
        keep(&mut self.frame, start, end);
        keep(&mut self.x, start, end);
        keep(&mut self.y, start, end);
        keep(&mut self.x_velocity, start, end);
        keep(&mut self.y_velocity, start, end);
        keep(&mut self.x_acceleration, start, end);
        keep(&mut self.y_acceleration, start, end);
        keep(&mut self.lane_id, start, end);
        keep(&mut self.neighbours, start, end);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{DrivingDirection, SourceFormat, VehicleClass};

    /// A track at 30 m/s along x, 25 Hz, `n` frames from frame 100.
    fn cruising(n: usize) -> Recording {
        let mut t = Track::new(7, 4.0, 2.0, VehicleClass::Car, DrivingDirection::Lower);
        for i in 0..n {
            t.frame.push(100 + i as i64);
            t.x.push(1.2 * i as f64);
            t.y.push(10.0);
            t.x_velocity.push(30.0);
            t.y_velocity.push(0.0);
            t.x_acceleration.push(0.0);
            t.y_acceleration.push(0.0);
            t.lane_id.push(5);
            t.neighbours.push([0; 8]);
        }
        Recording {
            name: "r".into(),
            source: SourceFormat::HighD,
            frame_rate: 25.0,
            upper_lane_markings: vec![],
            lower_lane_markings: vec![8.0, 12.0],
            lower_road_edges: None,
            tracks: vec![t],
        }
    }

    #[test]
    fn a_one_frame_jump_is_named_and_interpolated_back_onto_the_line() {
        let clean = cruising(20);
        let mut r = clean.clone();
        r.tracks[0].x[8] += 914.0;
        let e = check_motion(&r).unwrap_err().to_string();
        assert!(
            e.contains("track 7, frame 108") && e.contains("915.2 m"),
            "{e}"
        );
        let repairs = repair_motion(&mut r).unwrap();
        assert_eq!(
            repairs,
            MotionRepairs {
                tracks_repaired: 1,
                frames_interpolated: 1,
                frames_dropped: 0
            }
        );
        // The interpolation between 1.2 * 7 and 1.2 * 9 is the clean track's 1.2 * 8.
        assert!((r.tracks[0].x[8] - 9.6).abs() < 1e-9);
        assert_eq!(r.tracks[0].frame, clean.tracks[0].frame);
        check_motion(&r).unwrap();
    }

    #[test]
    fn glitches_at_the_ends_are_dropped_and_velocity_glitches_mended() {
        let mut r = cruising(20);
        r.tracks[0].y[0] = 1e30;
        r.tracks[0].x[19] = -1e30;
        r.tracks[0].x_velocity[10] = 5000.0;
        let repairs = repair_motion(&mut r).unwrap();
        assert_eq!(repairs.frames_dropped, 2);
        assert_eq!(repairs.frames_interpolated, 1);
        assert_eq!(r.tracks[0].frame, (101..119).collect::<Vec<i64>>());
        assert!((r.tracks[0].x_velocity[9] - 30.0).abs() < 1e-9);
        check_motion(&r).unwrap();
    }

    #[test]
    fn a_long_or_permanent_jump_stays_an_error() {
        let mut r = cruising(40);
        for x in &mut r.tracks[0].x[10..] {
            *x += 914.0;
        }
        let before = r.clone();
        let e = repair_motion(&mut r).unwrap_err().to_string();
        assert!(
            e.contains("frame 110") && e.contains("not repairable"),
            "{e}"
        );
        assert_eq!(r, before);
        let mut r = cruising(40);
        for x in &mut r.tracks[0].x[10..10 + MAX_GLITCH_FRAMES + 1] {
            *x = 1e30;
        }
        assert!(repair_motion(&mut r).is_err());
        let mut r = cruising(40);
        for x in &mut r.tracks[0].x[10..10 + MAX_GLITCH_FRAMES] {
            *x = 1e30;
        }
        assert_eq!(repair_motion(&mut r).unwrap().frames_interpolated, 5);
    }

    #[test]
    fn a_plausible_recording_is_left_alone() {
        let clean = cruising(30);
        let mut r = clean.clone();
        assert!(repair_motion(&mut r).unwrap().is_empty());
        assert_eq!(r, clean);
    }
}
