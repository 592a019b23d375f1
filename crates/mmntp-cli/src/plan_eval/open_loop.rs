//! Open loop on real recordings (PLANNER.md section 5.1, S2; protocol P1): at each episode's
//! start the planner plans once; the branch that is executed (for `contingency` the one whose
//! mode is closest to the target's logged future, for the others their one branch) is checked
//! over the 5 s horizon against every vehicle's logged positions, which do not react to it.

use clap::ValueEnum;
use mmntp_data::features::direction_sign;
use mmntp_data::synthetic::{find_lane_change_episodes, Episode, EpisodeConfig};
use mmntp_data::{Recording, Track};
use mmntp_plan::{plan_with, Ego, Mode, Params, PlanOptions, PlannerKind, Scene, Target, Vehicle};

use super::episode::{road_of, EpisodeOutcome, Predictor};
use super::PlanEvalArgs;
use crate::input::{read_inputs, InputFormat, ReadOptions};

/// A vehicle at a row in the ego's road frame (`s` of its centre from `origin`, `d` left).
fn at(track: &Track, row: usize, origin: f64) -> Vehicle {
    let sign = direction_sign(track.direction);
    let (x, y) = track.centre(row);
    Vehicle {
        s: -sign * x - origin,
        d: sign * y,
        vs: -sign * track.x_velocity[row],
        vd: sign * track.y_velocity[row],
        length: track.length.max(0.1),
        width: track.width.max(0.1),
    }
}

fn boxes_overlap(a: [f64; 2], la: f64, wa: f64, b: [f64; 2], lb: f64, wb: f64) -> bool {
    (a[0] - b[0]).abs() < 0.5 * (la + lb) && (a[1] - b[1]).abs() < 0.5 * (wa + wb)
}

/// One planner on one recorded episode.
fn episode(
    rec: &Recording,
    ep: &Episode,
    frame: i64,
    dec: i64,
    kind: PlannerKind,
    predictor: &Predictor<'_>,
    params: &Params,
) -> Result<Option<EpisodeOutcome>, String> {
    let h = params.horizon;
    let find = |id: u32| rec.tracks.iter().find(|t| t.id == id);
    let (Some(ego_t), Some(tv_t)) = (find(ep.ego), find(ep.target)) else {
        return Ok(None);
    };
    let (Some(er), Some(tr)) = (ego_t.row_of(frame), tv_t.row_of(frame)) else {
        return Ok(None);
    };
    let sign = direction_sign(ego_t.direction);
    let origin = -sign * ego_t.centre(er).0;
    let ego_now = at(ego_t, er, origin);
    let future = |t: &Track| -> Option<Vec<[f64; 2]>> {
        (1..=h as i64)
            .map(|k| {
                let v = at(t, t.row_of(frame + k * dec)?, origin);
                Some([v.s, v.d])
            })
            .collect()
    };
    let (Some(truth), Some(human)) = (future(tv_t), future(ego_t)) else {
        return Ok(None);
    };
    let now = at(tv_t, tr, origin);
    let modes: Vec<Mode> = predictor
        .modes(rec, frame, ep.target, &now)?
        .unwrap_or_default();
    if modes.is_empty() && kind != PlannerKind::Cv && kind != PlannerKind::Oracle {
        return Ok(None);
    }
    let modes = if modes.is_empty() {
        vec![Mode {
            probability: 1.0,
            means: truth.clone(),
            covariances: vec![[[0.0; 2]; 2]; h],
        }]
    } else {
        modes
    };
    let road = road_of(rec, ego_t.direction);
    let d_target = road
        .lane_centres
        .get(ep.target_lane)
        .copied()
        .unwrap_or(now.d);
    let others: Vec<(&Track, Vehicle)> = rec
        .tracks
        .iter()
        .filter(|t| t.id != ep.ego && t.id != ep.target && t.direction == ego_t.direction)
        .filter_map(|t| t.row_of(frame).map(|r| (t, at(t, r, origin))))
        .collect();
    let scene = Scene {
        ego: Ego {
            state: [
                0.0,
                ego_now.vs,
                -sign * ego_t.x_acceleration[er],
                ego_now.d,
                ego_now.vd,
                sign * ego_t.y_acceleration[er],
            ],
            length: ego_now.length,
            width: ego_now.width,
        },
        target: Some(Target {
            now,
            modes: modes.clone(),
            truth: Some(truth.clone()),
        }),
        others: others.iter().map(|(_, v)| *v).collect(),
        road,
        v_ref: ego_now.vs.max(0.0),
        d_ref: d_target,
        human: Some(human.clone()),
    };
    let plan = plan_with(&scene, params, kind, &PlanOptions::default())
        .map_err(|e| format!("{}: episode of vehicle {}: {e}", rec.name, ep.ego))?;
    // The branch that is executed: the one answering the mode closest to what happened.
    let ade = |m: &Mode| -> f64 {
        m.means
            .iter()
            .zip(&truth)
            .map(|(a, b)| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt())
            .sum::<f64>()
    };
    let branch = plan
        .branches
        .iter()
        .min_by(|a, b| {
            let da = a.mode.map_or(0.0, |i| ade(&modes[i]));
            let db = b.mode.map_or(0.0, |i| ade(&modes[i]));
            da.total_cmp(&db)
        })
        .ok_or("a plan without branches")?;
    let mut out = EpisodeOutcome {
        min_ttc: f64::INFINITY,
        min_target_gap: f64::INFINITY,
        plans: 1,
        fallbacks: usize::from(plan.fallback),
        solve_ms: vec![plan.solve_time_ms.unwrap_or(f64::NAN)],
        seconds: h as f64 * params.step_s,
        human_progress: Some(human[h - 1][0]),
        ..EpisodeOutcome::default()
    };
    let (le, we) = (ego_now.length, ego_now.width);
    let mut comfortable = 0;
    'steps: for (k, (x, u)) in branch.states.iter().zip(&branch.inputs).enumerate() {
        let p = [x[0], x[3]];
        let tv_p = truth[k];
        let mut check = |q: [f64; 2], l: f64, w: f64, v: f64, is_target: bool| -> bool {
            if boxes_overlap(p, le, we, q, l, w) {
                out.collision = true;
                out.collided_with_target |= is_target;
                out.at_fault |= !(q[0] < p[0] && x[4].abs() < 0.2);
                return true;
            }
            if (q[1] - p[1]).abs() < 0.5 * (w + we) && q[0] > p[0] {
                let gap = q[0] - p[0] - 0.5 * (l + le);
                if x[1] > v {
                    out.min_ttc = out.min_ttc.min(gap / (x[1] - v));
                }
            }
            if is_target {
                out.min_target_gap = out
                    .min_target_gap
                    .min(((q[0] - p[0]).abs() - 0.5 * (l + le)).max(0.0));
            }
            false
        };
        let tv_v = if k > 0 {
            (tv_p[0] - truth[k - 1][0]) / params.step_s
        } else {
            now.vs
        };
        if check(tv_p, now.length, now.width, tv_v, true) {
            break 'steps;
        }
        for (t, v) in &others {
            let Some(r) = t.row_of(frame + (k as i64 + 1) * dec) else {
                continue;
            };
            let q = at(t, r, origin);
            if check([q.s, q.d], v.length, v.width, q.vs, false) {
                break 'steps;
            }
        }
        out.max_abs_accel = out.max_abs_accel.max(x[2].abs());
        out.max_abs_lat_accel = out.max_abs_lat_accel.max(x[5].abs());
        out.max_abs_jerk = out.max_abs_jerk.max(u[0].abs().max(u[1].abs()));
        comfortable +=
            usize::from((-4.05..=2.40).contains(&x[2]) && x[5].abs() <= 4.89 && u[0].abs() <= 4.13);
        if out.time_to_merge.is_none() && (x[3] - d_target).abs() < 0.5 {
            out.time_to_merge = Some((k + 1) as f64 * params.step_s);
            out.success = true;
        }
    }
    out.progress = branch.states.last().map_or(0.0, |x| x[0]);
    out.comfortable_share = comfortable as f64 / branch.states.len().max(1) as f64;
    Ok(Some(out))
}

/// Every planner on every episode of the recordings named by `args.set`; episodes where any
/// planner cannot run (a track ends within the horizon, no prediction) are left out for all.
pub fn evaluate(
    args: &PlanEvalArgs,
    kinds: &[PlannerKind],
    predictor: &Predictor<'_>,
    params: &Params,
) -> Result<(String, Vec<Vec<EpisodeOutcome>>), String> {
    let (format, path) = args
        .set
        .split_once(':')
        .ok_or_else(|| format!("--set takes `synthetic` or FORMAT:PATH, got `{}`", args.set))?;
    let format = InputFormat::from_str(format, true)
        .map_err(|_| format!("--set {}: unknown format `{format}`", args.set))?;
    let recordings = read_inputs(format, &[path.into()], &ReadOptions::default())?;
    let mut out: Vec<Vec<EpisodeOutcome>> = vec![Vec::new(); kinds.len()];
    let mut found = 0;
    'all: for source in &recordings {
        let rec = &source.recording;
        let dec = (rec.frame_rate * params.step_s).round().max(1.0) as i64;
        let config = EpisodeConfig {
            duration_seconds: params.horizon as f64 * params.step_s,
            ..EpisodeConfig::default()
        };
        for ep in find_lane_change_episodes(rec, &config) {
            if found >= args.episodes {
                break 'all;
            }
            let frame = (ep.start_frame + dec - 1).div_euclid(dec) * dec;
            let mut row = Vec::with_capacity(kinds.len());
            for &kind in kinds {
                match episode(rec, &ep, frame, dec, kind, predictor, params)? {
                    Some(o) => row.push(o),
                    None => break,
                }
            }
            if row.len() == kinds.len() {
                for (k, o) in row.into_iter().enumerate() {
                    out[k].push(o);
                }
                found += 1;
            }
        }
    }
    if found == 0 {
        return Err(format!("--set {}: no episode (a left lane change with a left-following vehicle within 60 m and 3 s of history) in the recordings", args.set));
    }
    Ok((args.set.clone(), out))
}
