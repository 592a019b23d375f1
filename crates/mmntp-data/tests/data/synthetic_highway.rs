//! The synthetic highway: determinism, highD round trip, plausibility, safety and highD
//! neighbour semantics (checked against an independent brute-force recomputation).

use mmntp_data::highd::read_highd;
use mmntp_data::synthetic::{lane_changes_per_direction, overlapping_boxes, write_synthetic};
use mmntp_data::{
    simulate, DataError, DrivingDirection, Neighbour, Recording, SimulationConfig, Track,
    VehicleClass,
};

fn config(minutes: f64, seed: u64) -> SimulationConfig {
    SimulationConfig {
        minutes,
        seed,
        ..SimulationConfig::default()
    }
}

fn run(config: &SimulationConfig) -> Recording {
    let synthetic = simulate(config, "01").unwrap();
    assert_eq!(
        synthetic.stats.emergency_stops, 0,
        "IDM never needed the safety net"
    );
    synthetic.recording
}

/// Along-travel coordinate of a box centre: larger is further ahead.
fn along(t: &Track, r: usize) -> f64 {
    let c = t.centre(r).0;
    match t.direction {
        DrivingDirection::Lower => c,
        DrivingDirection::Upper => -c,
    }
}

#[test]
fn same_seed_same_recording_other_seed_other_recording() {
    let a = run(&config(1.0, 5));
    let b = run(&config(1.0, 5));
    let c = run(&config(1.0, 6));
    assert_eq!(a, b);
    assert_ne!(a.tracks, c.tracks);
    assert!(!a.tracks.is_empty() && !c.tracks.is_empty());
}

#[test]
fn written_files_read_back_as_the_recording() {
    let dir = tempfile::tempdir().unwrap();
    let (synthetic, _) = write_synthetic(dir.path(), "03", &config(1.5, 2)).unwrap();
    let original = &synthetic.recording;
    let read = read_highd(dir.path(), "03").unwrap();
    assert_eq!(read.name, "03");
    assert_eq!(read.frame_rate, 25.0);
    assert_eq!(read.upper_lane_markings, original.upper_lane_markings);
    assert_eq!(read.lower_lane_markings, original.lower_lane_markings);
    assert_eq!(read.tracks.len(), original.tracks.len());
    // Two decimals: every real value is within half a hundredth.
    let close = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(u, v)| (u - v).abs() <= 0.005 + 1e-9);
    for (a, b) in original.tracks.iter().zip(&read.tracks) {
        assert_eq!((a.id, a.class, a.direction), (b.id, b.class, b.direction));
        assert_eq!(a.frame, b.frame);
        assert_eq!(a.lane_id, b.lane_id);
        assert_eq!(a.neighbours, b.neighbours);
        assert!(
            (a.length - b.length).abs() <= 0.005 + 1e-9
                && (a.width - b.width).abs() <= 0.005 + 1e-9
        );
        for (u, v) in [
            (&a.x, &b.x),
            (&a.y, &b.y),
            (&a.x_velocity, &b.x_velocity),
            (&a.y_velocity, &b.y_velocity),
            (&a.x_acceleration, &b.x_acceleration),
            (&a.y_acceleration, &b.y_acceleration),
        ] {
            assert!(close(u, v), "track {}", a.id);
        }
    }
}

#[test]
fn layout_is_highd_like_and_both_directions_drive_their_way() {
    let cfg = config(2.0, 3);
    let rec = run(&cfg);
    assert_eq!(rec.upper_lane_markings, vec![8.5, 12.5, 16.5, 20.5]);
    assert_eq!(rec.lower_lane_markings, vec![24.0, 28.0, 32.0, 36.0]);
    let two = SimulationConfig {
        lanes_per_direction: 2,
        ..cfg.clone()
    };
    assert_eq!(
        two.lane_markings(),
        (vec![8.5, 12.5, 16.5], vec![20.0, 24.0, 28.0])
    );

    let mut lanes = std::collections::BTreeSet::new();
    for t in &rec.tracks {
        lanes.extend(t.lane_id.iter().copied());
        // Frames are contiguous, within the recording, and ids are never 0.
        assert!(t.id > 0);
        assert!(t.frame.windows(2).all(|w| w[1] == w[0] + 1));
        assert!(t.frame[0] >= 1 && *t.frame.last().unwrap() <= 2 * 60 * 25);
        let sign = match t.direction {
            DrivingDirection::Upper => -1.0,
            DrivingDirection::Lower => 1.0,
        };
        assert!(
            t.x_velocity.iter().all(|&v| sign * v > 0.0),
            "track {} drives backwards",
            t.id
        );
        let markings = rec.markings(t.direction);
        for r in 0..t.len() {
            let cy = t.centre(r).1;
            assert!(
                markings[0] < cy && cy < markings[markings.len() - 1],
                "off its carriageway"
            );
            // highD lane id: markings above the centre, plus one.
            let all = rec
                .upper_lane_markings
                .iter()
                .chain(&rec.lower_lane_markings);
            assert_eq!(t.lane_id[r], 1 + all.filter(|&&m| m < cy).count() as i32);
        }
    }
    // Upper lanes 2, 3, 4; lower lanes 6, 7, 8 (4 upper markings + 2).
    assert_eq!(
        lanes.into_iter().collect::<Vec<_>>(),
        vec![2, 3, 4, 6, 7, 8]
    );
    for direction in [DrivingDirection::Upper, DrivingDirection::Lower] {
        let n = rec
            .tracks
            .iter()
            .filter(|t| t.direction == direction)
            .count();
        // 1500 veh/h for 2 minutes: 50 arrivals expected (Poisson, sd ~7) plus those on the
        // section at frame 1.
        assert!(
            (30..90).contains(&n),
            "{direction:?}: {n} vehicles in 2 minutes at 1500 veh/h"
        );
    }
}

#[test]
fn vehicles_enter_upstream_and_leave_downstream() {
    let cfg = config(2.0, 4);
    let rec = run(&cfg);
    let last_frame = 2 * 60 * 25;
    let length = cfg.section_length;
    for t in &rec.tracks {
        let (first_x, last_x) = (t.centre(0).0, t.centre(t.len() - 1).0);
        // One frame moves a centre at most 46 m/s * 0.04 s = 1.84 m into the section.
        let (entry, exit) = match t.direction {
            DrivingDirection::Lower => (first_x, length - last_x),
            DrivingDirection::Upper => (length - first_x, last_x),
        };
        if t.frame[0] > 1 {
            assert!(
                (0.0..1.9).contains(&entry),
                "track {} appears {entry} m into the section",
                t.id
            );
        }
        if *t.frame.last().unwrap() < last_frame {
            assert!(
                (0.0..1.9).contains(&exit),
                "track {} vanishes {exit} m before the end",
                t.id
            );
        }
    }
}

#[test]
fn speeds_lane_changes_and_lateral_motion_are_plausible() {
    let cfg = config(3.0, 7);
    let rec = run(&cfg);
    let [upper, lower] = lane_changes_per_direction(&rec);
    // About 0.3 recorded lane changes per vehicle: ~ 75 vehicles per direction in 3 min.
    assert!(
        upper >= 20 && lower >= 20,
        "lane changes: upper {upper}, lower {lower}"
    );
    for class in [VehicleClass::Car, VehicleClass::Truck] {
        let speeds: Vec<f64> = rec
            .tracks
            .iter()
            .filter(|t| t.class == class)
            .flat_map(|t| t.x_velocity.iter().map(|v| v.abs()))
            .collect();
        let mean = speeds.iter().sum::<f64>() / speeds.len() as f64;
        let (lo, hi) = match class {
            VehicleClass::Car => (26.0, 40.0),
            _ => (20.0, 27.0),
        };
        assert!((lo..hi).contains(&mean), "{class:?} mean speed {mean}");
        assert!(speeds.iter().all(|&v| v < 47.0));
    }
    let mut durations = Vec::new();
    for t in &rec.tracks {
        // Along travel, IDM accelerates at most `a` (2 m/s² for cars) and, in this traffic,
        // brakes less than the MOBIL safe deceleration plus a margin.
        let sign = if t.direction == DrivingDirection::Upper {
            -1.0
        } else {
            1.0
        };
        assert!(
            t.x_acceleration
                .iter()
                .all(|a| (-cfg.safe_deceleration - 1.0..=2.0).contains(&(sign * a))),
            "track {}",
            t.id
        );
        // 4 m in at least 3 s along a quintic: peak lateral speed 1.875 * 4 / 3 = 2.5 m/s.
        assert!(
            t.y_velocity.iter().all(|v| v.abs() <= 2.5 + 1e-9),
            "track {}",
            t.id
        );
        // Lateral-motion runs that start and end inside the track are whole manoeuvres.
        let moving: Vec<bool> = t.y_velocity.iter().map(|v| v.abs() > 1e-9).collect();
        let mut r = 0;
        while r < moving.len() {
            if !moving[r] {
                r += 1;
                continue;
            }
            let start = r;
            while r < moving.len() && moving[r] {
                r += 1;
            }
            if start > 0 && r < moving.len() {
                durations.push((r - start) as f64 / 25.0);
            }
        }
    }
    assert!(!durations.is_empty());
    for d in &durations {
        // The profile's ends have zero speed, so a run is the duration less about a frame.
        assert!((2.9..=7.05).contains(d), "lane change lasting {d} s");
    }
}

#[test]
fn trucks_keep_to_the_right() {
    let rec = run(&config(3.0, 8));
    let (mut right, mut total) = (0usize, 0usize);
    for t in rec.tracks.iter().filter(|t| t.class == VehicleClass::Truck) {
        for &lane in &t.lane_id {
            // 3 lanes: rightmost is 2 (upper, moving -x) and 8 (lower); leftmost 4 and 6.
            let (rightmost, leftmost) = match t.direction {
                DrivingDirection::Upper => (2, 4),
                DrivingDirection::Lower => (8, 6),
            };
            assert_ne!(lane, leftmost, "truck {} in the leftmost lane", t.id);
            right += usize::from(lane == rightmost);
            total += 1;
        }
    }
    assert!(total > 0);
    assert!(
        right as f64 > 0.8 * total as f64,
        "trucks in the right lane {right} of {total} rows"
    );
}

#[test]
fn no_two_boxes_ever_overlap_even_in_dense_traffic() {
    for cfg in [
        config(3.0, 9),
        SimulationConfig {
            lanes_per_direction: 2,
            flow_per_direction: 2800.0,
            truck_share: 0.25,
            ..config(3.0, 10)
        },
        SimulationConfig {
            lanes_per_direction: 3,
            flow_per_direction: 4500.0,
            lane_change_duration: (3.0, 3.5),
            ..config(2.0, 11)
        },
    ] {
        let synthetic = simulate(&cfg, "01").unwrap();
        assert_eq!(synthetic.stats.emergency_stops, 0);
        let overlaps = overlapping_boxes(&synthetic.recording);
        assert!(
            overlaps.is_empty(),
            "{} overlaps, first {:?}",
            overlaps.len(),
            overlaps.first()
        );
    }
}

#[test]
fn overlap_check_finds_a_planted_collision() {
    let mut rec = run(&config(0.5, 12));
    let (a, b) = {
        let mut frames = rec
            .tracks
            .iter()
            .enumerate()
            .flat_map(|(i, t)| t.frame.iter().map(move |&f| (f, i)));
        let (f, i) = frames.next().unwrap();
        let j = rec
            .tracks
            .iter()
            .position(|t| t.row_of(f).is_some() && t.id != rec.tracks[i].id)
            .unwrap();
        (
            (i, rec.tracks[i].row_of(f).unwrap()),
            (j, rec.tracks[j].row_of(f).unwrap()),
        )
    };
    let (x, y) = (rec.tracks[a.0].x[a.1] + 0.5, rec.tracks[a.0].y[a.1] + 0.3);
    rec.tracks[b.0].x[b.1] = x;
    rec.tracks[b.0].y[b.1] = y;
    assert_eq!(overlapping_boxes(&rec).len(), 1);
}

/// highD neighbours of row `r` of track `me`, brute force over all tracks.
fn expected_neighbours(rec: &Recording, me: usize, r: usize) -> [u32; 8] {
    let t = &rec.tracks[me];
    let frame = t.frame[r];
    let lane = t.lane_id[r];
    let (left, right) = match t.direction {
        DrivingDirection::Lower => (lane - 1, lane + 1),
        DrivingDirection::Upper => (lane + 1, lane - 1),
    };
    let mut best: [Option<(f64, u32)>; 8] = [None; 8];
    let mut offer = |slot: Neighbour, distance: f64, id: u32| {
        let b = &mut best[slot as usize];
        if b.is_none_or(|(d, _)| distance < d) {
            *b = Some((distance, id));
        }
    };
    for (k, o) in rec.tracks.iter().enumerate() {
        let Some(q) = o.row_of(frame) else { continue };
        if k == me || o.direction != t.direction {
            continue;
        }
        let offset = along(o, q) - along(t, r);
        // Boxes that only touch count as alongside: "alongside requires longitudinal
        // overlap" (DATA-FORMATS 2.3) read with closed intervals, as `fill_neighbours` does.
        let overlap = offset.abs() <= (o.length + t.length) / 2.0;
        let l = o.lane_id[q];
        if l == lane {
            if offset > 0.0 {
                offer(Neighbour::Preceding, offset, o.id);
            } else {
                offer(Neighbour::Following, -offset, o.id);
            }
        }
        for (side, slots) in [
            (
                left,
                [
                    Neighbour::LeftPreceding,
                    Neighbour::LeftAlongside,
                    Neighbour::LeftFollowing,
                ],
            ),
            (
                right,
                [
                    Neighbour::RightPreceding,
                    Neighbour::RightAlongside,
                    Neighbour::RightFollowing,
                ],
            ),
        ] {
            if l != side {
                continue;
            }
            if overlap {
                offer(slots[1], offset.abs(), o.id);
            } else if offset > 0.0 {
                offer(slots[0], offset, o.id);
            } else {
                offer(slots[2], -offset, o.id);
            }
        }
    }
    best.map(|b| b.map_or(0, |(_, id)| id))
}

#[test]
fn neighbour_ids_follow_highd_semantics() {
    let rec = run(&config(1.5, 13));
    let index: std::collections::HashMap<u32, &Track> =
        rec.tracks.iter().map(|t| (t.id, t)).collect();
    let mut with_preceding = 0;
    let mut with_alongside = 0;
    for (i, t) in rec.tracks.iter().enumerate() {
        for r in 0..t.len() {
            assert_eq!(
                t.neighbours[r],
                expected_neighbours(&rec, i, r),
                "track {} frame {}",
                t.id,
                t.frame[r]
            );
            let n = t.neighbours[r];
            let p = n[Neighbour::Preceding as usize];
            if p != 0 {
                with_preceding += 1;
                // B precedes A: same lane, ahead, and A is B's follower.
                let b = index[&p];
                let q = b.row_of(t.frame[r]).unwrap();
                assert_eq!(b.lane_id[q], t.lane_id[r]);
                assert!(along(b, q) > along(t, r));
                assert_eq!(b.neighbours[q][Neighbour::Following as usize], t.id);
            }
            with_alongside += usize::from(
                n[Neighbour::LeftAlongside as usize] != 0
                    || n[Neighbour::RightAlongside as usize] != 0,
            );
        }
    }
    assert!(
        with_preceding > 1000 && with_alongside > 100,
        "{with_preceding} / {with_alongside}: too few to test"
    );
}

#[test]
fn noise_moves_positions_only() {
    let clean = run(&config(1.0, 14));
    let noisy = run(&SimulationConfig {
        noise_std: 0.1,
        ..config(1.0, 14)
    });
    assert_eq!(clean.tracks.len(), noisy.tracks.len());
    let mut squares = 0.0;
    let mut n = 0usize;
    for (a, b) in clean.tracks.iter().zip(&noisy.tracks) {
        assert_eq!(
            (&a.frame, &a.lane_id, &a.neighbours),
            (&b.frame, &b.lane_id, &b.neighbours)
        );
        assert_eq!(
            (&a.x_velocity, &a.y_acceleration),
            (&b.x_velocity, &b.y_acceleration)
        );
        assert_eq!((a.x.len(), a.y.len()), (b.x.len(), b.y.len()));
        for (u, v) in a.x.iter().zip(&b.x).chain(a.y.iter().zip(&b.y)) {
            squares += (u - v).powi(2);
            n += 1;
        }
    }
    let std = (squares / n as f64).sqrt();
    assert!((0.09..0.11).contains(&std), "noise std {std}");
}

#[test]
fn invalid_configs_name_the_field() {
    let base = config(1.0, 1);
    let cases = [
        (
            "lanes_per_direction",
            SimulationConfig {
                lanes_per_direction: 0,
                ..base.clone()
            },
        ),
        (
            "minutes",
            SimulationConfig {
                minutes: -1.0,
                ..base.clone()
            },
        ),
        (
            "flow_per_direction",
            SimulationConfig {
                flow_per_direction: f64::NAN,
                ..base.clone()
            },
        ),
        (
            "truck_share",
            SimulationConfig {
                truck_share: 1.5,
                ..base.clone()
            },
        ),
        (
            "lane_change_duration",
            SimulationConfig {
                lane_change_duration: (5.0, 3.0),
                ..base.clone()
            },
        ),
        (
            "lane_width",
            SimulationConfig {
                lane_width: 2.5,
                ..base.clone()
            },
        ),
    ];
    for (field, cfg) in cases {
        match simulate(&cfg, "01") {
            Err(DataError::Config { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{field}: {:?}", other.map(|s| s.stats)),
        }
    }
}

/// The full highD-sized run (the bench reports the same figures). `cargo test -- --ignored`.
#[test]
#[ignore = "20 simulated minutes; about a second in release, longer in test builds"]
fn twenty_minutes_three_lanes_has_hundreds_of_lane_changes_and_no_collisions() {
    let synthetic = simulate(&SimulationConfig::default(), "01").unwrap();
    let rec = &synthetic.recording;
    let [upper, lower] = lane_changes_per_direction(rec);
    assert!(
        upper >= 200 && lower >= 200,
        "lane changes: upper {upper}, lower {lower}"
    );
    assert!(
        (800..1300).contains(&rec.tracks.len()),
        "{} vehicles",
        rec.tracks.len()
    );
    assert!(overlapping_boxes(rec).is_empty());
    assert_eq!(synthetic.stats.emergency_stops, 0);
}

#[test]
fn one_to_five_lanes_are_all_collision_free_with_highd_lane_ids() {
    for lanes in 1..=5usize {
        let cfg = SimulationConfig {
            lanes_per_direction: lanes,
            flow_per_direction: 700.0 * lanes as f64,
            ..config(1.0, 20 + lanes as u64)
        };
        let rec = run(&cfg);
        assert!(overlapping_boxes(&rec).is_empty(), "{lanes} lanes");
        // Upper lanes 2..=lanes+1, lower lanes (lanes+1 markings above them) + 2 onwards.
        let n_upper = lanes as i32 + 1;
        for t in &rec.tracks {
            let ids = match t.direction {
                DrivingDirection::Upper => 2..=n_upper,
                DrivingDirection::Lower => n_upper + 2..=n_upper + 1 + lanes as i32,
            };
            assert!(
                t.lane_id.iter().all(|l| ids.contains(l)),
                "{lanes} lanes, track {}",
                t.id
            );
            assert!(t
                .lane_id
                .iter()
                .all(|&l| rec.lane_index(t.direction, l).is_some()));
        }
        if lanes == 1 {
            assert_eq!(lane_changes_per_direction(&rec), [0, 0]);
        }
    }
}

#[test]
fn written_recording_is_found_and_its_meta_matches() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = SimulationConfig {
        speed_limit: Some(33.3),
        ..config(0.5, 30)
    };
    write_synthetic(dir.path(), "05", &cfg).unwrap();
    assert_eq!(
        mmntp_data::find_highd_recordings(dir.path()).unwrap(),
        vec!["05".to_string()]
    );
    let read = mmntp_data::highd::read_highd_with(dir.path(), "05", Default::default()).unwrap();
    assert_eq!(read.meta.speed_limit, Some(33.3));
    let text = std::fs::read_to_string(dir.path().join("05_recordingMeta.csv")).unwrap();
    let values: Vec<&str> = text.lines().nth(1).unwrap().split(',').collect();
    // id 5, 25 Hz, location 0, the limit, ..., duration = 0.5 min = 30.00 s.
    assert_eq!(&values[..4], &["5", "25", "0", "33.30"]);
    assert_eq!(values[7], "30.00");
    let first = read
        .recording
        .tracks
        .iter()
        .map(|t| t.frame[0])
        .min()
        .unwrap();
    let last = read
        .recording
        .tracks
        .iter()
        .map(|t| *t.frame.last().unwrap())
        .max()
        .unwrap();
    assert_eq!((first, last), (1, 750));
}
