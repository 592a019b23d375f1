//! Planning episodes found in simulated recordings, each checked against the recording
//! itself with highD's own conventions (lane ids, neighbour columns, box corners), and
//! usable to start a live simulation from.

use mmntp_data::synthetic::{
    find_lane_change_episodes, Episode, EpisodeConfig, EpisodeKind, LiveSimulation, Profile,
};
use mmntp_data::{simulate, DrivingDirection, Neighbour, Recording, SimulationConfig, Track};

/// Three simulated minutes on a section long enough to hold an episode (13 s of driving).
fn long_section(config: SimulationConfig) -> SimulationConfig {
    SimulationConfig {
        minutes: 3.0,
        warm_up_seconds: 40.0,
        section_length: 1000.0,
        ..config
    }
    .without_measurement_noise()
}

fn track(recording: &Recording, id: u32) -> &Track {
    recording.tracks.iter().find(|t| t.id == id).unwrap()
}

/// Checks an episode against the recording: a left change (highD lane ids: the left lane
/// has the lower id on the lower carriageway, the higher one on the upper), the target in
/// the left-following column, the gap between the boxes, the history and the duration.
fn check(recording: &Recording, e: &Episode, config: &EpisodeConfig) {
    let fr = recording.frame_rate;
    let ego = track(recording, e.ego);
    let start = ego.row_of(e.start_frame).unwrap();
    let cross = ego.row_of(e.cross_frame).unwrap();
    assert_eq!(
        e.cross_frame - e.start_frame,
        (config.lead_seconds * fr) as i64
    );
    let (before, after) = (ego.lane_id[start], ego.lane_id[cross]);
    match ego.direction {
        DrivingDirection::Lower => assert_eq!(after, before - 1, "{e:?}"),
        DrivingDirection::Upper => assert_eq!(after, before + 1, "{e:?}"),
    }
    assert_eq!(
        ego.lane_id[cross - 1],
        before,
        "{e:?}: crossed at cross_frame"
    );
    assert_eq!(e.target_lane, e.from_lane + 1);
    assert_eq!(
        ego.neighbours[start][Neighbour::LeftFollowing as usize],
        e.target
    );
    let target = track(recording, e.target);
    let t = target.row_of(e.start_frame).unwrap();
    let gap = match ego.direction {
        DrivingDirection::Lower => ego.x[start] - (target.x[t] + target.length),
        DrivingDirection::Upper => target.x[t] - (ego.x[start] + ego.length),
    };
    assert!((gap - e.target_gap).abs() < 1e-9, "{e:?}: gap {gap}");
    assert!((0.0..=config.max_target_gap).contains(&gap), "{e:?}");
    let history = (config.history_seconds * fr) as i64;
    assert!(ego.frame[0] <= e.start_frame - history);
    assert!(target.frame[0] <= e.start_frame - history);
    assert!(*ego.frame.last().unwrap() >= e.start_frame + (config.duration_seconds * fr) as i64);
}

fn check_all(recording: &Recording, episodes: &[Episode], config: &EpisodeConfig) {
    for e in episodes {
        check(recording, e, config);
    }
    let order: Vec<(i64, u32)> = episodes.iter().map(|e| (e.start_frame, e.ego)).collect();
    let mut sorted = order.clone();
    sorted.sort();
    assert_eq!(order, sorted, "in order of start frame, then ego");
    let mut egos: Vec<u32> = episodes.iter().map(|e| e.ego).collect();
    egos.sort();
    egos.dedup();
    assert_eq!(egos.len(), episodes.len(), "one episode per vehicle");
}

#[test]
fn motorway_left_changes_with_a_close_left_follower_are_episodes() {
    let sim = long_section(SimulationConfig {
        seed: 3,
        ..SimulationConfig::default()
    });
    let recording = simulate(&sim, "01").unwrap().recording;
    let config = EpisodeConfig::for_simulation(&sim);
    assert_eq!(config, EpisodeConfig::default());
    let episodes = find_lane_change_episodes(&recording, &config);
    assert!(!episodes.is_empty());
    check_all(&recording, &episodes, &config);
    assert!(episodes.iter().all(|e| e.kind == EpisodeKind::LaneChange));
    assert!(episodes
        .iter()
        .any(|e| e.direction == DrivingDirection::Upper));
    assert!(episodes
        .iter()
        .any(|e| e.direction == DrivingDirection::Lower));
    // A tighter gap keeps exactly the episodes within it.
    let tight = EpisodeConfig {
        max_target_gap: 20.0,
        ..config.clone()
    };
    let kept: Vec<Episode> = episodes
        .iter()
        .copied()
        .filter(|e| e.target_gap <= 20.0)
        .collect();
    assert_eq!(find_lane_change_episodes(&recording, &tight), kept);

    // An episode starts a live run: at its start frame the ego and the target are on the
    // road, and the ego can be taken over.
    let e = episodes[episodes.len() / 2];
    let mut live = LiveSimulation::new(&sim).unwrap();
    while live.frame() < e.start_frame {
        live.step_frame();
    }
    live.take_over(e.ego).unwrap();
    let vehicles = live.vehicles();
    let ego = vehicles.iter().find(|v| v.track == Some(e.ego)).unwrap();
    let target = vehicles.iter().find(|v| v.track == Some(e.target)).unwrap();
    assert_eq!((ego.lane, target.lane), (e.from_lane, e.target_lane));
    assert!(ego.external && !target.external);
}

#[test]
fn on_ramp_merges_are_ramp_merge_episodes() {
    let sim = long_section(Profile::OnRamp.config(11, 3.0));
    let recording = simulate(&sim, "01").unwrap().recording;
    let config = EpisodeConfig::for_simulation(&sim);
    assert_eq!(config.merging_lane, Some(0));
    let episodes = find_lane_change_episodes(&recording, &config);
    check_all(&recording, &episodes, &config);
    let merges: Vec<&Episode> = episodes
        .iter()
        .filter(|e| e.kind == EpisodeKind::RampMerge)
        .collect();
    assert!(!merges.is_empty(), "{episodes:?}");
    for e in merges {
        // From the outermost lane: the top one of the upper carriageway (lane id 2), the
        // bottom one of the lower carriageway.
        let ego = track(&recording, e.ego);
        let id = ego.lane_id[ego.row_of(e.start_frame).unwrap()];
        let outermost = match ego.direction {
            DrivingDirection::Upper => 2,
            DrivingDirection::Lower => {
                recording.upper_lane_markings.len() as i32
                    + recording.lower_lane_markings.len() as i32
            }
        };
        assert_eq!((e.from_lane, id), (0, outermost), "{e:?}");
    }
    // Without the merging lane the same episodes are plain lane changes.
    let plain = EpisodeConfig {
        merging_lane: None,
        ..config
    };
    let relabelled: Vec<Episode> = episodes
        .iter()
        .map(|e| Episode {
            kind: EpisodeKind::LaneChange,
            ..*e
        })
        .collect();
    assert_eq!(find_lane_change_episodes(&recording, &plain), relabelled);
}
