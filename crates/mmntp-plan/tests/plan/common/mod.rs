//! Scenes shared by the planner tests: a two-lane highway, the ego in the right lane
//! (`d = 0`) wanting the left lane (`d = 3.6`), the target in the left lane behind it.
#![allow(dead_code)]

use mmntp_plan::{Ego, Mode, Params, Road, Scene, Target, Vehicle};

pub const LANE: f64 = 3.6;

pub fn road() -> Road {
    Road {
        d_min: -LANE / 2.0,
        d_max: 1.5 * LANE,
        lane_centres: vec![0.0, LANE],
    }
}

/// A mode of the target: constant speed `v` from `s0` in lane `d`, covariance growing with time.
pub fn cv_mode(p: f64, s0: f64, d: f64, v: f64, sigma0: f64, params: &Params) -> Mode {
    let h = params.step_s;
    Mode {
        probability: p,
        means: (1..=params.horizon)
            .map(|k| [s0 + v * k as f64 * h, d])
            .collect(),
        covariances: (1..=params.horizon)
            .map(|k| {
                let s = sigma0 * (1.0 + 0.1 * k as f64);
                [[s * s, 0.0], [0.0, 0.25 * s * s]]
            })
            .collect(),
    }
}

pub fn ego(v: f64) -> Ego {
    Ego {
        state: [0.0, v, 0.0, 0.0, 0.0, 0.0],
        length: 5.0,
        width: 2.0,
    }
}

pub fn vehicle(s: f64, d: f64, vs: f64) -> Vehicle {
    Vehicle {
        s,
        d,
        vs,
        vd: 0.0,
        length: 5.0,
        width: 2.0,
    }
}

/// The merge-like scene: target 15 m behind in the left lane at 27 m/s; modes: keep speed,
/// brake, speed up.
pub fn merge_scene(params: &Params) -> Scene {
    let modes = vec![
        cv_mode(0.5, -15.0, LANE, 27.0, 0.5, params),
        cv_mode(0.3, -15.0, LANE, 22.0, 0.5, params),
        cv_mode(0.2, -15.0, LANE, 31.0, 0.5, params),
    ];
    Scene {
        ego: ego(25.0),
        target: Some(Target {
            now: vehicle(-15.0, LANE, 27.0),
            modes,
            truth: None,
        }),
        others: vec![vehicle(60.0, 0.0, 24.0)],
        road: road(),
        v_ref: 25.0,
        d_ref: LANE,
        human: None,
    }
}
