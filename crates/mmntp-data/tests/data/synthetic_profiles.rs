//! Traffic profiles of the synthetic highway, each checked against facts independent of the
//! simulator: speed distributions, lane geometry in the written files, where vehicles are
//! allowed to be (merges before lane ends, exits through the auxiliary lane), collisions,
//! determinism, measurement noise statistics, and 10 Hz files through the pipeline.

use std::collections::HashMap;
use std::path::Path;

use mmntp_data::synthetic::{
    overlapping_boxes, recorded_profile, write_synthetic, Profile, SideLaneEnd, PROFILES,
};
use mmntp_data::{simulate, DataError, DrivingDirection, Recording, SimulationConfig, Track};

/// A profile's recording with exact measurements (geometry checks need true positions).
fn exact(profile: Profile, seed: u64, minutes: f64) -> SimulationConfig {
    SimulationConfig {
        noise_std: 0.0,
        box_noise_std: 0.0,
        ..profile.config(seed, minutes)
    }
}

fn run(config: &SimulationConfig) -> (Recording, mmntp_data::synthetic::SimulationStats) {
    let synthetic = simulate(config, "01").unwrap();
    assert_eq!(
        synthetic.stats.emergency_stops, 0,
        "{:?}: IDM never needed the safety net",
        config.profile
    );
    let overlaps = overlapping_boxes(&synthetic.recording);
    assert!(
        overlaps.is_empty(),
        "{:?}: {} overlapping boxes, first {:?}",
        config.profile,
        overlaps.len(),
        overlaps.first()
    );
    (synthetic.recording, synthetic.stats)
}

/// Box centre along the direction of travel in section coordinates (0 = upstream edge).
fn along(config: &SimulationConfig, t: &Track, r: usize) -> f64 {
    let x = t.centre(r).0;
    match t.direction {
        DrivingDirection::Lower => x,
        DrivingDirection::Upper => config.section_length - x,
    }
}

/// The lane of row `r` counted from the driver's right (0 = outermost), from the image y of
/// the box centre and the recording's markings alone.
fn lane_from_right(rec: &Recording, t: &Track, r: usize) -> usize {
    let markings = rec.markings(t.direction);
    let cy = t.centre(r).1;
    let from_top = markings[1..].iter().filter(|&&m| m < cy).count();
    let lanes = markings.len() - 1;
    match t.direction {
        DrivingDirection::Upper => from_top,
        DrivingDirection::Lower => lanes - 1 - from_top,
    }
}

fn speeds(rec: &Recording) -> Vec<f64> {
    rec.tracks
        .iter()
        .flat_map(|t| t.x_velocity.iter().map(|v| v.abs()))
        .collect()
}

#[test]
fn every_profile_is_deterministic_and_names_itself_in_the_meta() {
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    for (k, profile) in PROFILES.into_iter().enumerate() {
        let config = profile.config(40 + k as u64, 0.4);
        assert_eq!(config, profile.config(40 + k as u64, 0.4));
        assert_eq!(config.profile, profile);
        let name = format!("{:02}", k + 1);
        let (_, paths) = write_synthetic(a.path(), &name, &config).unwrap();
        write_synthetic(b.path(), &name, &config).unwrap();
        for file in ["tracks", "tracksMeta", "recordingMeta"] {
            let file = format!("{name}_{file}.csv");
            assert_eq!(
                std::fs::read(a.path().join(&file)).unwrap(),
                std::fs::read(b.path().join(&file)).unwrap(),
                "{profile:?} {file}"
            );
        }
        assert_eq!(
            recorded_profile(&paths.recording_meta).unwrap(),
            Some(profile)
        );
        // The reader reads by column name: the extra column changes nothing it returns.
        let read = mmntp_data::highd::read_highd_with(a.path(), &name, Default::default())
            .expect("the highD reader accepts the profile column");
        assert_eq!(read.recording.frame_rate, config.frame_rate);
        assert_eq!(
            read.meta.speed_limit.is_some(),
            config.speed_limit.is_some()
        );
        // The markings say the lane width the config drew, for every lane.
        for markings in [
            &read.recording.upper_lane_markings,
            &read.recording.lower_lane_markings,
        ] {
            assert_eq!(markings.len(), config.total_lanes() + 1);
            for w in markings.windows(2) {
                assert!((w[1] - w[0] - config.lane_width).abs() < 0.011, "{w:?}");
            }
        }
        let text = std::fs::read_to_string(&paths.recording_meta).unwrap();
        let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
        let row: Vec<&str> = text.lines().nth(1).unwrap().split(',').collect();
        let cell = |column: &str| row[header.iter().position(|h| *h == column).unwrap()];
        assert_eq!(cell("profile"), profile.name());
        assert_eq!(cell("frameRate").parse::<f64>().unwrap(), config.frame_rate);
    }
    // Other seeds, other draws.
    let widths: Vec<f64> = (0..8)
        .map(|s| Profile::UsFreeway.config(s, 1.0).lane_width)
        .collect();
    let (lo, hi) = Profile::UsFreeway.spec().lane_width;
    assert!(widths.iter().all(|w| (lo..=hi).contains(w)), "{widths:?}");
    assert!(widths.windows(2).any(|w| w[0] != w[1]));
    let rates: Vec<f64> = (0..8)
        .map(|s| Profile::UsFreeway.config(s, 1.0).frame_rate)
        .collect();
    assert!(rates.contains(&10.0) && rates.contains(&25.0), "{rates:?}");
}

#[test]
fn a_plain_highd_meta_has_no_profile() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("01_recordingMeta.csv");
    std::fs::write(&path, "id,frameRate\n1,25\n").unwrap();
    assert_eq!(recorded_profile(&path).unwrap(), None);
}

#[test]
fn us_freeway_is_congested_at_5_to_25_m_s() {
    let config = exact(Profile::UsFreeway, 3, 3.0);
    assert!((4..=6).contains(&config.lanes_per_direction));
    let (rec, _) = run(&config);
    let v = speeds(&rec);
    let congested = v.iter().filter(|s| (5.0..=25.0).contains(*s)).count() as f64 / v.len() as f64;
    assert!(congested > 0.5, "congested share {congested}");
    // The limit caps desired speeds at 110 % of 65 mph.
    assert!(v.iter().all(|&s| s < 1.1 * 29.06 + 0.5));
    // Stop-and-go waves are not asserted: at this demand the queue is steady (the 10-s mean
    // speed at mid-section varies by about 1 m/s; see `print_profile_speeds`).
}

/// (range of 10-s mean speeds 190-230 m into the section, share of tracks with a speed
/// range above 5 m/s).
fn wave_figures(config: &SimulationConfig, rec: &Recording) -> (f64, f64) {
    let bin = (10.0 * config.frame_rate) as i64;
    let mut bins: HashMap<i64, (f64, usize)> = HashMap::new();
    let mut swinging = 0;
    for t in &rec.tracks {
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for r in 0..t.len() {
            let v = t.x_velocity[r].abs();
            lo = lo.min(v);
            hi = hi.max(v);
            if (190.0..230.0).contains(&along(config, t, r)) {
                let e = bins.entry(t.frame[r] / bin).or_default();
                e.0 += v;
                e.1 += 1;
            }
        }
        swinging += usize::from(hi - lo > 5.0);
    }
    let means: Vec<f64> = bins.values().map(|(s, n)| s / *n as f64).collect();
    let swing = means.iter().copied().fold(f64::NEG_INFINITY, f64::max)
        - means.iter().copied().fold(f64::INFINITY, f64::min);
    (swing, swinging as f64 / rec.tracks.len() as f64)
}

#[test]
fn motorway_profile_is_free_flow_without_limit() {
    let config = exact(Profile::Motorway, 5, 2.0);
    assert_eq!(config.speed_limit, None);
    assert_eq!(config.frame_rate, 25.0);
    let (rec, _) = run(&config);
    let v = speeds(&rec);
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    assert!((26.0..40.0).contains(&mean), "mean speed {mean}");
    let slow = v.iter().filter(|&&s| s < 15.0).count();
    assert!(
        slow * 100 < v.len(),
        "{slow} of {} rows below 15 m/s",
        v.len()
    );
}

/// Rows of each track in the side lane (lane 0 from the right), with their along position.
fn side_lane_rows(config: &SimulationConfig, rec: &Recording) -> Vec<(u32, usize, f64, f64)> {
    let mut rows = Vec::new();
    for t in &rec.tracks {
        for r in 0..t.len() {
            if lane_from_right(rec, t, r) == 0 {
                rows.push((t.id, r, along(config, t, r), t.length));
            }
        }
    }
    rows
}

#[test]
fn on_ramp_vehicles_merge_before_the_acceleration_lane_ends() {
    let config = exact(Profile::OnRamp, 7, 3.0);
    let side = config.side_lane.clone().unwrap();
    assert_eq!(side.end_kind, SideLaneEnd::Merge);
    let (rec, _) = run(&config);
    let rows = side_lane_rows(&config, &rec);
    assert!(!rows.is_empty());
    for &(id, r, centre, length) in &rows {
        // Front bumper at or before the end (positions are exact here).
        assert!(
            centre + length / 2.0 <= side.end + 1e-6,
            "vehicle {id} row {r}: front at {} beyond the lane end {}",
            centre + length / 2.0,
            side.end
        );
    }
    // Ramp vehicles appear in the acceleration lane and leave it: those that start in it and
    // are still recorded past the lane end are in a main lane then.
    let mut merged = 0;
    for t in &rec.tracks {
        if lane_from_right(&rec, t, 0) == 0 && along(&config, t, t.len() - 1) > side.end {
            assert_ne!(lane_from_right(&rec, t, t.len() - 1), 0);
            merged += 1;
        }
    }
    assert!(merged >= 10, "{merged} ramp vehicles merged");
}

#[test]
fn lane_drop_vehicles_merge_before_the_lane_ends() {
    let config = exact(Profile::LaneDrop, 8, 3.0);
    let side = config.side_lane.clone().unwrap();
    assert!(side.through_traffic);
    let (rec, _) = run(&config);
    let rows = side_lane_rows(&config, &rec);
    for &(id, r, centre, length) in &rows {
        assert!(
            centre + length / 2.0 <= side.end + 1e-6,
            "vehicle {id} row {r} beyond the lane end"
        );
    }
    // Some vehicles are recorded in the ending lane and then in the next one.
    let merges = rec
        .tracks
        .iter()
        .filter(|t| {
            (1..t.len())
                .any(|r| lane_from_right(&rec, t, r - 1) == 0 && lane_from_right(&rec, t, r) == 1)
        })
        .count();
    assert!(merges >= 10, "{merges} merges out of the dropped lane");
    // Nobody moves into a lane that ends.
    for t in &rec.tracks {
        for r in 1..t.len() {
            assert!(
                !(lane_from_right(&rec, t, r - 1) != 0 && lane_from_right(&rec, t, r) == 0),
                "vehicle {} moved into the dropped lane",
                t.id
            );
        }
    }
}

#[test]
fn off_ramp_vehicles_use_the_auxiliary_lane_and_leave() {
    let config = exact(Profile::OffRamp, 9, 3.0);
    let side = config.side_lane.clone().unwrap();
    assert_eq!(side.end_kind, SideLaneEnd::Diverge);
    let (rec, stats) = run(&config);
    assert!(
        stats.vehicles_exited >= 10,
        "{} exited",
        stats.vehicles_exited
    );
    // The auxiliary lane exists over start..end only: no box centre in it elsewhere.
    let rows = side_lane_rows(&config, &rec);
    assert!(!rows.is_empty());
    for &(id, _, centre, _) in &rows {
        assert!(
            side.start <= centre && centre <= side.end,
            "vehicle {id} in the auxiliary lane at {centre}"
        );
    }
    // Tracks that end in the auxiliary lane end at the diverge (the front within one
    // frame's travel of it), inside the section.
    let last_frame = (config.minutes * 60.0 * config.frame_rate).round() as i64;
    let mut exits = 0;
    for t in &rec.tracks {
        let r = t.len() - 1;
        if lane_from_right(&rec, t, r) == 0 && t.frame[r] < last_frame {
            let front = along(&config, t, r) + t.length / 2.0;
            let step = t.x_velocity[r].abs() / config.frame_rate;
            assert!(
                front <= side.end && front > side.end - step - 0.5,
                "vehicle {} leaves at {front}, the diverge is at {}",
                t.id,
                side.end
            );
            exits += 1;
        }
    }
    assert!(exits >= 5, "{exits} recorded exits");
}

#[test]
fn correlated_jitter_and_box_noise_have_the_configured_statistics() {
    let clean = SimulationConfig {
        minutes: 1.0,
        seed: 50,
        ..SimulationConfig::default()
    };
    let noisy = SimulationConfig {
        noise_std: 0.2,
        noise_correlation_time: 0.4,
        box_noise_std: 0.05,
        ..clean.clone()
    };
    let (a, _) = run(&clean);
    let b = simulate(&noisy, "01").unwrap().recording;
    assert_eq!(a.tracks.len(), b.tracks.len());
    let (mut sum2, mut lag, mut n, mut n_lag) = (0.0, 0.0, 0usize, 0usize);
    let mut box_errors = Vec::new();
    for (s, t) in a.tracks.iter().zip(&b.tracks) {
        assert_eq!(
            (&s.frame, &s.lane_id, &s.x_velocity),
            (&t.frame, &t.lane_id, &t.x_velocity)
        );
        box_errors.push(t.length / s.length - 1.0);
        box_errors.push(t.width / s.width - 1.0);
        // Jitter of the box centre (the box-size error keeps the centre in place).
        let e: Vec<f64> = (0..s.len())
            .map(|r| t.centre(r).0 - s.centre(r).0)
            .collect();
        for r in 0..e.len() {
            sum2 += e[r] * e[r];
            n += 1;
            if r > 0 {
                lag += e[r] * e[r - 1];
                n_lag += 1;
            }
        }
    }
    let var = sum2 / n as f64;
    let std = var.sqrt();
    let rho = (lag / n_lag as f64) / var;
    let expected = (-1.0f64 / (25.0 * 0.4)).exp();
    assert!((0.18..0.22).contains(&std), "jitter std {std}");
    assert!(
        (rho - expected).abs() < 0.03,
        "lag-1 correlation {rho}, expected {expected}"
    );
    let box_std = (box_errors.iter().map(|e| e * e).sum::<f64>() / box_errors.len() as f64).sqrt();
    assert!((0.04..0.06).contains(&box_std), "box noise {box_std}");
}

/// Driver noise moves the vehicles themselves: in free flow the true accelerations (written
/// without measurement noise) spread by the configured standard deviation and decorrelate over
/// the configured time, where the deterministic IDM holds its speed.
#[test]
fn driver_noise_has_the_configured_statistics() {
    let clean = SimulationConfig {
        minutes: 1.5,
        seed: 51,
        flow_per_direction: 400.0,
        ..SimulationConfig::default()
    };
    let noisy = SimulationConfig {
        driver_noise: (0.4, 1.0),
        ..clean.clone()
    };
    let frames_per_second = clean.frame_rate as usize;
    let stats = |config: &SimulationConfig| {
        let (rec, _) = run(config);
        let (mut sum2, mut lag, mut n, mut n_lag) = (0.0, 0.0, 0usize, 0usize);
        for t in &rec.tracks {
            let a = &t.x_acceleration;
            for r in 0..a.len() {
                sum2 += a[r] * a[r];
                n += 1;
                if r >= frames_per_second {
                    lag += a[r] * a[r - frames_per_second];
                    n_lag += 1;
                }
            }
        }
        let var = sum2 / n as f64;
        (var.sqrt(), (lag / n_lag as f64) / var, n)
    };
    let (clean_std, _, clean_rows) = stats(&clean);
    let (std, rho_1s, rows) = stats(&noisy);
    assert!(
        clean_rows > 4_000 && rows > 4_000,
        "{clean_rows} and {rows} rows"
    );
    // The deterministic IDM accelerates only after insertions and behind slower vehicles.
    assert!(
        clean_std < 0.2,
        "deterministic IDM in free flow: acceleration std {clean_std}"
    );
    let added = (std * std - clean_std * clean_std).max(0.0).sqrt();
    assert!(
        (0.34..0.46).contains(&added),
        "driver noise 0.4 m/s^2: acceleration std {std} against {clean_std} without, {added} added"
    );
    // exp(-1) = 0.37 for the noise alone; IDM's pull back to the desired speed adds a little.
    assert!(
        (0.25..0.55).contains(&rho_1s),
        "1 s autocorrelation {rho_1s}"
    );
}

/// `frame,id,x,y,width,height` of every row of a highD tracks file, by column name.
fn raw_rows(path: &Path) -> HashMap<(u32, i64), (f64, f64, f64, f64)> {
    let mut reader = csv::Reader::from_path(path).unwrap();
    let header = reader.headers().unwrap().clone();
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    let (f, i, x, y, w, h) = (
        col("frame"),
        col("id"),
        col("x"),
        col("y"),
        col("width"),
        col("height"),
    );
    reader
        .records()
        .map(|r| {
            let r = r.unwrap();
            let v = |c: usize| r[c].parse::<f64>().unwrap();
            (
                (r[i].parse().unwrap(), r[f].parse().unwrap()),
                (v(x), v(y), v(w), v(h)),
            )
        })
        .collect()
}

#[test]
fn a_10_hz_recording_prepares_into_windows_of_0_2_s_steps() {
    let dir = tempfile::tempdir().unwrap();
    let config = SimulationConfig {
        frame_rate: 10.0,
        minutes: 1.0,
        seed: 60,
        ..SimulationConfig::default()
    };
    let (synthetic, paths) = write_synthetic(dir.path(), "01", &config).unwrap();
    assert_eq!(synthetic.recording.frame_rate, 10.0);
    // 60 s at 10 Hz.
    let last = synthetic
        .recording
        .tracks
        .iter()
        .map(|t| *t.frame.last().unwrap())
        .max();
    assert_eq!(last, Some(600));
    let read = mmntp_data::read_highd(dir.path(), "01").unwrap();
    assert_eq!(read.frame_rate, 10.0);
    let raw = raw_rows(&paths.tracks);
    let windows = mmntp_data::dataset::windows_of(
        std::slice::from_ref(&read),
        &mmntp_data::WindowConfig::default(),
    )
    .unwrap();
    assert!(windows.len() > 50, "{} windows", windows.len());
    let centre = |id: u32, frame: i64| {
        let (x, y, w, h) = raw[&(id, frame)];
        (x + w / 2.0, y + h / 2.0)
    };
    let p = windows.predicted;
    for w in (0..windows.len()).step_by(7) {
        let (id, frame) = (windows.track_id[w], windows.last_observed_frame[w]);
        // Steps are frames that are multiples of 2 (10 Hz -> 5 Hz).
        assert_eq!(frame % 2, 0);
        let (x0, y0) = centre(id, frame);
        assert!((windows.origin_x[w] - x0).abs() < 1e-9 && (windows.origin_y[w] - y0).abs() < 1e-9);
        // Target k is the displacement from frame f + 2k to f + 2(k + 1), in the common frame
        // (direction 2: lat = -y, long = +x; direction 1: lat = +y, long = -x).
        let sign = if windows.direction[w] == 1 { 1.0 } else { -1.0 };
        for k in 0..p {
            let (xa, ya) = centre(id, frame + 2 * k as i64);
            let (xb, yb) = centre(id, frame + 2 * (k as i64 + 1));
            let target = &windows.targets[(w * p + k) * 2..(w * p + k) * 2 + 2];
            assert!(
                (f64::from(target[0]) - sign * (yb - ya)).abs() < 1e-4,
                "window {w} step {k}"
            );
            assert!(
                (f64::from(target[1]) + sign * (xb - xa)).abs() < 1e-4,
                "window {w} step {k}"
            );
            // 0.2 s at highway speed, not 0.08 s or 0.5 s.
            let speed = (xb - xa).abs() / 0.2;
            assert!((15.0..50.0).contains(&speed), "{speed} m/s");
        }
    }
    // The whole preparation accepts it too.
    let dataset = mmntp_data::prepare(&[read], &mmntp_data::PrepareConfig::default()).unwrap();
    assert!(!dataset.train.is_empty());
    assert!(dataset.train.last_observed_frame.iter().all(|f| f % 2 == 0));
}

/// `cargo test -p mmntp-data --test data synthetic_profiles:: -- --ignored --nocapture`: speed
/// figures per profile and seed, for tuning the ranges.
#[test]
#[ignore = "diagnostic print"]
fn print_profile_speeds() {
    for profile in PROFILES {
        for seed in 0..3 {
            let config = profile.config(seed, 3.0);
            let started = std::time::Instant::now();
            let synthetic = simulate(&config, "01").unwrap();
            let v = speeds(&synthetic.recording);
            let share = |lo: f64, hi: f64| {
                v.iter().filter(|s| (lo..hi).contains(*s)).count() as f64 / v.len() as f64
            };
            let mean = v.iter().sum::<f64>() / v.len() as f64;
            let (swing, waves) = wave_figures(&config, &synthetic.recording);
            println!(
                "{:<10} seed {seed}: swing {swing:.1} m/s, waves {waves:.2}, {} lanes, {:.0} veh/h, {} Hz, {} tracks, mean {mean:.1} m/s, <5 {:.2}, 5-25 {:.2}, >25 {:.2}, dropped {:?}, stops {}, {:.2} s",
                profile.name(),
                config.total_lanes(),
                config.flow_per_direction,
                config.frame_rate,
                synthetic.recording.tracks.len(),
                share(0.0, 5.0),
                share(5.0, 25.0),
                share(25.0, 99.0),
                synthetic.stats.arrivals_dropped,
                synthetic.stats.emergency_stops,
                started.elapsed().as_secs_f64()
            );
        }
    }
}

#[test]
fn invalid_profile_fields_name_the_field() {
    let base = Profile::OnRamp.config(1, 1.0);
    let mut no_room = base.clone();
    no_room.side_lane.as_mut().unwrap().end = no_room.side_lane.as_ref().unwrap().start + 10.0;
    let cases = [
        ("side_lane", no_room),
        (
            "frame_rate",
            SimulationConfig {
                frame_rate: 0.0,
                ..base.clone()
            },
        ),
        (
            "lanes_per_direction",
            SimulationConfig {
                lanes_per_direction: 7,
                ..base.clone()
            },
        ),
        (
            "box_noise_std",
            SimulationConfig {
                box_noise_std: -0.1,
                ..base.clone()
            },
        ),
        (
            "noise_correlation_time",
            SimulationConfig {
                noise_correlation_time: f64::NAN,
                ..base.clone()
            },
        ),
        (
            "driver_noise",
            SimulationConfig {
                driver_noise: (-0.1, 1.0),
                ..base.clone()
            },
        ),
        (
            "driver_noise",
            SimulationConfig {
                driver_noise: (0.3, 0.0),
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
