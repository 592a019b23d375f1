//! The live simulation: a run stepped frame by frame is the batch run, its recent recording
//! is the batch recording cut to those frames, and an externally driven vehicle moves only
//! as set while the traffic around it reacts (checked against the batch run of the same
//! seed, which is the traffic without the intervention).

use mmntp_data::synthetic::{overlapping_boxes, ExternalState, LiveSimulation, Profile};
use mmntp_data::{
    simulate, Carriageway, DataError, DrivingDirection, Neighbour, Recording, SimulationConfig,
    Track,
};

/// A minute of traffic after a short warm-up, recorded without measurement noise.
fn short(config: SimulationConfig) -> SimulationConfig {
    SimulationConfig {
        minutes: 1.0,
        warm_up_seconds: 20.0,
        ..config
    }
    .without_measurement_noise()
}

fn motorway(seed: u64) -> SimulationConfig {
    short(SimulationConfig {
        seed,
        ..SimulationConfig::default()
    })
}

fn batch(config: &SimulationConfig) -> Recording {
    let synthetic = simulate(config, config.profile.name()).unwrap();
    assert_eq!(synthetic.stats.emergency_stops, 0);
    synthetic.recording
}

fn step_to(live: &mut LiveSimulation, frame: i64) {
    while live.frame() < frame {
        live.step_frame();
    }
}

fn track(recording: &Recording, id: u32) -> &Track {
    recording.tracks.iter().find(|t| t.id == id).unwrap()
}

/// The recording cut to frames `first..=last`, written independently of the simulator's
/// history: every track's rows in those frames, the neighbours as the whole recording has
/// them, tracks without such rows left out.
fn cut(recording: &Recording, first: i64, last: i64) -> Recording {
    let mut out = recording.clone();
    out.tracks.clear();
    for t in &recording.tracks {
        let rows: Vec<usize> = (0..t.len())
            .filter(|&r| (first..=last).contains(&t.frame[r]))
            .collect();
        if rows.is_empty() {
            continue;
        }
        let mut c = Track::new(t.id, t.length, t.width, t.class, t.direction);
        for r in rows {
            c.frame.push(t.frame[r]);
            c.x.push(t.x[r]);
            c.y.push(t.y[r]);
            c.x_velocity.push(t.x_velocity[r]);
            c.y_velocity.push(t.y_velocity[r]);
            c.x_acceleration.push(t.x_acceleration[r]);
            c.y_acceleration.push(t.y_acceleration[r]);
            c.lane_id.push(t.lane_id[r]);
            c.neighbours.push(t.neighbours[r]);
        }
        out.tracks.push(c);
    }
    out
}

/// Bumper gap from `follower`'s front to `leader`'s rear in the frame of their rows.
fn bumper_gap(leader: &Track, lr: usize, follower: &Track, fr: usize) -> f64 {
    match leader.direction {
        DrivingDirection::Lower => leader.x[lr] - (follower.x[fr] + follower.length),
        DrivingDirection::Upper => follower.x[fr] - (leader.x[lr] + leader.length),
    }
}

/// Whether the track keeps to its lane (no lateral motion) over `frames`.
fn keeps_lane(t: &Track, frames: std::ops::RangeInclusive<i64>) -> bool {
    frames
        .into_iter()
        .all(|f| t.row_of(f).is_some_and(|r| t.y_velocity[r] == 0.0))
}

#[test]
fn a_live_run_without_an_external_vehicle_is_the_batch_run() {
    // The on-ramp profile adds a merging side lane, driver noise and maybe 10 Hz (two
    // integration sub-steps per frame).
    for config in [motorway(4), short(Profile::OnRamp.config(7, 1.0))] {
        let expected = simulate(&config, "01").unwrap();
        let mut live = LiveSimulation::new(&config).unwrap().with_history(None);
        assert_eq!(live.frame(), 0);
        let end = live.final_frame();
        assert_eq!(end, (60.0 * config.frame_rate) as i64);
        step_to(&mut live, end);
        let recent = live.recent_recording(usize::MAX);
        let (recording, stats) = live.into_recording("01");
        assert!(expected.recording.tracks.len() > 20);
        assert_eq!(recording, expected.recording, "{:?}", config.profile);
        assert_eq!(stats, expected.stats);
        assert_eq!(
            Recording {
                name: "01".into(),
                ..recent
            },
            expected.recording
        );
    }
}

#[test]
fn recent_recording_is_the_batch_recording_cut_to_its_frames() {
    let config = motorway(2);
    let expected = batch(&config);
    let history = 60;
    let mut live = LiveSimulation::new(&config)
        .unwrap()
        .with_history(Some(history));
    let checked = [1, 30, 59, 60, 61, 119, 120, 121, 777, live.final_frame()];
    for frame in 1..=live.final_frame() {
        live.step_frame();
        assert_eq!(live.frame(), frame);
        if !checked.contains(&frame) {
            continue;
        }
        for k in [1, 25, 60, 500] {
            let recent = live.recent_recording(k);
            // More than the history kept gives the history.
            let first = (frame - k.min(history) as i64 + 1).max(1);
            let mut want = cut(&expected, first, frame);
            want.name = recent.name.clone();
            assert!(!want.tracks.is_empty());
            assert_eq!(recent, want, "frame {frame}, last {k} frames");
            // Every neighbour is a vehicle of the cut, in the same frame.
            for t in &recent.tracks {
                for (r, ids) in t.neighbours.iter().enumerate() {
                    for &id in ids.iter().filter(|&&id| id != 0) {
                        let n = recent.tracks.iter().find(|n| n.id == id).unwrap();
                        assert!(n.row_of(t.frame[r]).is_some());
                    }
                }
            }
        }
    }
}

#[test]
fn a_vehicle_replaying_its_own_future_leaves_the_traffic_as_it_was() {
    // With driver noise (whose random stream must not depend on who is driven), 25 Hz.
    let config = short(Profile::Motorway.config(3, 1.0));
    assert_eq!(config.frame_rate, 25.0);
    assert!(config.driver_noise.0 > 0.0);
    let expected = batch(&config);
    let span = 250; // 10 s
                    // A vehicle that keeps its lane for the whole span and has a follower at its start.
    let (ego, start) = expected
        .tracks
        .iter()
        .find_map(|t| {
            (t.frame[0] + 25..)
                .step_by(25)
                .take_while(|&f| t.row_of(f + span + 1).is_some())
                .find(|&f| {
                    let r = t.row_of(f).unwrap();
                    keeps_lane(t, f..=f + span + 1)
                        && t.neighbours[r][Neighbour::Following as usize] != 0
                })
                .map(|f| (t, f))
        })
        .expect("a vehicle that keeps its lane for 10 s");
    let mut live = LiveSimulation::new(&config)
        .unwrap()
        .with_history(Some(span as usize + 1));
    step_to(&mut live, start);
    live.take_over(ego.id).unwrap();
    assert_eq!(live.external(), Some(ego.id));
    for frame in start..start + span {
        let r = ego.row_of(frame).unwrap();
        let state = ExternalState {
            // The integrator applies the acceleration of the step it takes.
            a: live.state_of_row(ego, r + 1).a,
            ..live.state_of_row(ego, r)
        };
        live.set_external(state).unwrap();
        live.step_frame();
    }
    let recent = live.recent_recording(span as usize + 1);
    let want = cut(&expected, start, start + span);
    assert_eq!(
        recent.tracks.iter().map(|t| t.id).collect::<Vec<_>>(),
        want.tracks.iter().map(|t| t.id).collect::<Vec<_>>()
    );
    assert!(want.tracks.len() > 10);
    // Only the round trip of the ego's positions through image coordinates differs (a few
    // ulps), which IDM carries on smoothly.
    let tolerance = 1e-6;
    for (a, b) in recent.tracks.iter().zip(&want.tracks) {
        assert_eq!(a.frame, b.frame, "track {}", a.id);
        assert_eq!(a.lane_id, b.lane_id, "track {}", a.id);
        assert_eq!(a.neighbours, b.neighbours, "track {}", a.id);
        // The ego's rows show the accelerations set, each the next batch row's.
        let mut b_acceleration = b.x_acceleration.clone();
        if a.id == ego.id {
            b_acceleration.remove(0);
            b_acceleration.push(*b.x_acceleration.last().unwrap());
        }
        for (u, v) in [
            (&a.x, &b.x),
            (&a.y, &b.y),
            (&a.x_velocity, &b.x_velocity),
            (&a.x_acceleration, &b_acceleration),
        ] {
            let worst = u
                .iter()
                .zip(v)
                .map(|(p, q)| (p - q).abs())
                .fold(0.0, f64::max);
            assert!(worst < tolerance, "track {}: off by {worst}", a.id);
        }
    }
    assert_eq!(live.stats().emergency_stops, 0);
}

/// A vehicle and its neighbour in slot `slot` at a frame where both keep their lanes for
/// the next `span` frames, the neighbour's bumper gap is in `gaps` and the slots `empty`
/// are.
fn pair(
    recording: &Recording,
    slot: Neighbour,
    gaps: (f64, f64),
    span: i64,
    empty: &[Neighbour],
) -> (u32, u32, i64) {
    for t in &recording.tracks {
        for f in (t.frame[0] + 25..).step_by(5) {
            let Some(r) = t.row_of(f + span) else { break };
            let r = r - span as usize;
            let id = t.neighbours[r][slot as usize];
            let occupied = empty.iter().any(|&e| t.neighbours[r][e as usize] != 0);
            if id == 0 || occupied || t.x_velocity[r].abs() < 15.0 {
                continue;
            }
            let n = track(recording, id);
            let Some(nr) = n.row_of(f) else { continue };
            let gap = bumper_gap(t, r, n, nr);
            if gaps.0 < gap
                && gap < gaps.1
                && n.x_velocity[nr].abs() < t.x_velocity[r].abs() + 2.0
                && keeps_lane(t, f..=f + span)
                && keeps_lane(n, f..=f + span)
            {
                return (t.id, id, f);
            }
        }
    }
    panic!("no vehicle with a {slot:?} neighbour {gaps:?} m behind");
}

/// How much lower than in the batch run the track's acceleration gets over `frames`
/// (positive = it brakes harder than it would have).
fn extra_braking(live: &Recording, batch: &Recording, id: u32, frames: (i64, i64)) -> f64 {
    let (a, b) = (track(live, id), track(batch, id));
    (frames.0..=frames.1)
        .filter_map(|f| Some(b.x_acceleration[b.row_of(f)?] - a.x_acceleration[a.row_of(f)?]))
        .map(|d| match a.direction {
            DrivingDirection::Lower => d,
            DrivingDirection::Upper => -d,
        })
        .fold(f64::NEG_INFINITY, f64::max)
}

/// Dense traffic, so that followers are close.
fn dense(seed: u64) -> SimulationConfig {
    SimulationConfig {
        flow_per_direction: 3600.0,
        ..motorway(seed)
    }
}

#[test]
fn a_follower_brakes_for_an_external_vehicle_that_brakes_hard() {
    let config = dense(1);
    let expected = batch(&config);
    let (ego, follower, start) = pair(&expected, Neighbour::Following, (8.0, 30.0), 50, &[]);
    let mut live = LiveSimulation::new(&config).unwrap();
    step_to(&mut live, start);
    live.take_over(ego).unwrap();
    let before = live.external_state().unwrap();
    live.set_external(ExternalState {
        a: -4.0,
        lateral_velocity: 0.0,
        lateral_acceleration: 0.0,
        ..before
    })
    .unwrap();
    for _ in 0..50 {
        live.step_frame();
    }
    // The ego moved only as set: 2 s at -4 m/s^2, in its lane.
    let after = live.external_state().unwrap();
    assert!((after.v - (before.v - 8.0)).abs() < 1e-9, "{after:?}");
    let distance = before.v * 2.0 - 0.5 * 4.0 * 4.0;
    assert!((after.s - before.s - distance).abs() < 1e-9);
    assert_eq!(after.lateral, before.lateral);
    let recent = live.recent_recording(51);
    let braking = extra_braking(&recent, &expected, follower, (start + 1, start + 50));
    assert!(
        braking > 1.0,
        "the follower braked only {braking} m/s^2 harder"
    );
    assert!(overlapping_boxes(&recent).is_empty(), "a collision");
    assert_eq!(live.stats().emergency_stops, 0);
}

#[test]
fn an_external_vehicle_between_two_lanes_leads_in_both() {
    let config = dense(1);
    let expected = batch(&config);
    let (ego, left_follower, start) = pair(
        &expected,
        Neighbour::LeftFollowing,
        (12.0, 30.0),
        25,
        &[Neighbour::LeftAlongside],
    );
    let mut live = LiveSimulation::new(&config).unwrap();
    step_to(&mut live, start);
    live.take_over(ego).unwrap();
    let state = live.external_state().unwrap();
    // The marking on the ego's left, in the common frame.
    let direction = track(&expected, ego).direction;
    let carriageway = Carriageway::new(&expected, direction).unwrap();
    let lane = carriageway.lane_at(state.lateral);
    let marking = carriageway.left_marking(lane);
    live.set_external(ExternalState {
        lateral: marking,
        a: 0.0,
        ..state
    })
    .unwrap();
    let me = live.vehicles().into_iter().find(|v| v.external).unwrap();
    assert_eq!(
        (me.track, me.lane, me.lateral),
        (Some(ego), lane + 1, marking)
    );
    for _ in 0..25 {
        live.step_frame();
    }
    let recent = live.recent_recording(26);
    // The left lane's follower now has the ego ahead of it.
    let braking = extra_braking(&recent, &expected, left_follower, (start + 1, start + 25));
    assert!(
        braking > 0.5,
        "the left follower braked only {braking} m/s^2 harder"
    );
    // It does not drive into the ego (whatever the ego, at constant speed, meets ahead).
    let hits = overlapping_boxes(&recent);
    assert!(
        !hits
            .iter()
            .any(|o| [o.first, o.second] == [ego.min(left_follower), ego.max(left_follower)]),
        "{hits:?}"
    );
    let ego_track = track(&recent, ego);
    let last = ego_track.len() - 1;
    let sign = mmntp_data::features::direction_sign(direction);
    assert!((ego_track.y[last] + ego_track.width / 2.0 - sign * marking).abs() < 1e-9);
}

#[test]
fn take_over_and_set_external_reject_what_they_cannot_do() {
    let config = motorway(5);
    let expected = batch(&config);
    let mut live = LiveSimulation::new(&config).unwrap();
    let frame = 600;
    step_to(&mut live, frame);
    let state = ExternalState {
        s: 100.0,
        v: 30.0,
        a: 0.0,
        lateral: 10.0,
        lateral_velocity: 0.0,
        lateral_acceleration: 0.0,
    };
    match live.set_external(state) {
        Err(DataError::ExternalVehicle { frame: f, .. }) => assert_eq!(f, frame),
        other => panic!("{other:?}"),
    }
    // Never recorded, recorded but long gone (it left the section 10 s ago), not yet there.
    let gone = expected
        .tracks
        .iter()
        .find(|t| *t.frame.last().unwrap() < frame - 250)
        .unwrap()
        .id;
    let later = expected
        .tracks
        .iter()
        .find(|t| t.frame[0] > frame)
        .unwrap()
        .id;
    for id in [0, gone, later, 1_000_000] {
        match live.take_over(id) {
            Err(e @ DataError::VehicleNotOnRoad { .. }) => {
                assert!(e.to_string().contains(&format!("track {id} ")), "{e}");
            }
            other => panic!("track {id}: {other:?}"),
        }
    }
    assert_eq!(live.external(), None);
    let here = live.vehicles().into_iter().find_map(|v| v.track).unwrap();
    live.take_over(here).unwrap();
    live.take_over(here).unwrap();
    let other = live
        .vehicles()
        .into_iter()
        .find_map(|v| v.track.filter(|&t| t != here))
        .unwrap();
    assert!(matches!(
        live.take_over(other),
        Err(DataError::ExternalVehicle { .. })
    ));
    let current = live.external_state().unwrap();
    for bad in [
        ExternalState {
            s: f64::NAN,
            ..current
        },
        ExternalState {
            v: f64::INFINITY,
            ..current
        },
        ExternalState {
            a: f64::NAN,
            ..current
        },
        ExternalState {
            lateral: f64::NAN,
            ..current
        },
        ExternalState {
            lateral_velocity: f64::NEG_INFINITY,
            ..current
        },
        ExternalState {
            lateral_acceleration: f64::NAN,
            ..current
        },
        ExternalState { v: -0.5, ..current },
    ] {
        let err = live.set_external(bad).unwrap_err();
        assert!(matches!(err, DataError::ExternalVehicle { .. }), "{err}");
        assert_eq!(
            live.external_state(),
            Some(current),
            "unchanged after {bad:?}"
        );
    }
}

#[test]
fn the_same_driving_gives_the_same_run_and_a_clone_goes_on_alike() {
    let config = motorway(8);
    let drive = |live: &mut LiveSimulation| {
        let id = live.vehicles().into_iter().find_map(|v| v.track).unwrap();
        live.take_over(id).unwrap();
        for k in 0..50 {
            let state = live.external_state().unwrap();
            live.set_external(ExternalState {
                a: if k < 25 { -2.0 } else { 1.0 },
                lateral_velocity: 0.3,
                ..state
            })
            .unwrap();
            live.step_frame();
        }
        live.recent_recording(100)
    };
    let mut a = LiveSimulation::new(&config).unwrap();
    step_to(&mut a, 300);
    let mut b = a.clone();
    let mut c = LiveSimulation::new(&config).unwrap();
    step_to(&mut c, 300);
    let (ra, rb, rc) = (drive(&mut a), drive(&mut b), drive(&mut c));
    assert_eq!(ra, rb);
    assert_eq!(ra, rc);
    assert_eq!(a.vehicles(), c.vehicles());
    // The drive changed the traffic: it is not the batch run's.
    let undisturbed = cut(&batch(&config), 251, 350);
    assert_ne!(ra.tracks, undisturbed.tracks);
}
