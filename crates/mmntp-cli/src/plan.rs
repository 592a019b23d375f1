//! `mmntp plan`: predict one target vehicle with a checkpoint and plan the ego's contingency
//! tree against its modes (`mmntp-plan`). The prediction comes from `mmntp predict`'s
//! recording path (`predict::predict_recording`), read back from its JSON; this module only
//! converts it into the planner's road-frame structs and writes the plan.

use std::path::{Path, PathBuf};

use clap::{Args, FromArgMatches, ValueEnum};
use mmntp_data::features::direction_sign;
use mmntp_data::{Neighbour, Recording, Track};
use mmntp_nn::load_checkpoint;
use mmntp_plan::{
    plan_with, Ego, Mode, Params, PlanOptions, PlannerKind, Road, Scene, Target, Vehicle,
};
use serde_json::{json, Value};

use crate::input::{read_one, resolve_format, InputFormat};
use crate::predict::{predict_recording, write_json, PredictArgs};

#[derive(Args, Debug)]
#[command(after_help = "\
The road frame is the ego's: s along its driving direction (metres from the ego at --frame), \
d across, positive to the left (the recording's lateral axis, metres). plan.json holds the \
planner's output (planner, fallback, executed_input, cost, slack_sum, iterations, \
solve_time_ms, branches with probability, inputs [js, jd] and states [s, v, a, d, vd, ad] per \
step) and, per branch, `positions` in the recording's own coordinates; plus the target's \
modes, the vehicles and the lane markings for `mmntp plot plan`.")]
pub struct PlanArgs {
    /// Model checkpoint (`.safetensors`).
    #[arg(long)]
    checkpoint: PathBuf,
    /// Recording format of INPUT (default: told from the file).
    #[arg(long, value_enum)]
    format: Option<InputFormat>,
    /// Recording: a highD/exiD directory or `XX_tracks.csv`, an NGSIM file, a CommonRoad XML.
    input: PathBuf,
    /// Recording id in a highD/exiD directory (default: the first), or NGSIM period (1-based).
    #[arg(long)]
    recording: Option<String>,
    /// The ego vehicle (track id).
    #[arg(long)]
    ego: u32,
    /// The target vehicle (default: the ego's left-following vehicle at --frame).
    #[arg(long)]
    target: Option<u32>,
    /// Frame to plan from (recording's own numbering; a 5 Hz step frame).
    #[arg(long)]
    frame: i64,
    /// cv, ml, robust, contingency, oracle (needs the target's logged future) or human.
    #[arg(long, default_value = "contingency")]
    planner: String,
    /// Planner parameters (TOML; keys left out keep the defaults of mmntp-plan's plan.default.toml).
    #[arg(long)]
    params: Option<PathBuf>,
    /// Leave solve_time_ms out so the same input writes the same bytes.
    #[arg(long)]
    no_timing: bool,
    /// Output JSON file.
    #[arg(long)]
    out: PathBuf,
    /// Threads for the predictor's matrix products.
    #[arg(long, default_value_t = 1)]
    threads: usize,
}

impl PlanArgs {
    pub fn inputs(&self) -> Vec<PathBuf> {
        std::iter::once(self.checkpoint.clone())
            .chain(self.params.clone())
            .collect()
    }
}

/// The ego's road frame: `s = long - s0`, `d = lat` (the data crate's common frame).
#[derive(Clone, Copy)]
struct RoadFrame {
    sign: f64,
    s0: f64,
}

impl RoadFrame {
    fn road_of_image(&self, x: f64, y: f64) -> [f64; 2] {
        [-self.sign * x - self.s0, self.sign * y]
    }
    fn image_of_road(&self, s: f64, d: f64) -> (f64, f64) {
        (-self.sign * (s + self.s0), self.sign * d)
    }
}

fn vehicle_at(track: &Track, row: usize, rf: &RoadFrame) -> Vehicle {
    let (x, y) = track.centre(row);
    let p = rf.road_of_image(x, y);
    Vehicle {
        s: p[0],
        d: p[1],
        vs: -rf.sign * track.x_velocity[row],
        vd: rf.sign * track.y_velocity[row],
        length: track.length.max(0.1),
        width: track.width.max(0.1),
    }
}

/// Logged centres at `frame + k * dec`, k = 1..=h, in the road frame (None if the track ends).
fn logged_future(
    track: &Track,
    frame: i64,
    dec: i64,
    h: usize,
    rf: &RoadFrame,
) -> Option<Vec<[f64; 2]>> {
    (1..=h as i64)
        .map(|k| {
            let r = track.row_of(frame + k * dec)?;
            let (x, y) = track.centre(r);
            Some(rf.road_of_image(x, y))
        })
        .collect()
}

fn find<'a>(rec: &'a Recording, id: u32, input: &Path, what: &str) -> Result<&'a Track, String> {
    rec.tracks
        .iter()
        .find(|t| t.id == id)
        .ok_or_else(|| format!("{}: no vehicle {id} (--{what})", input.display()))
}

/// Runs `predict_recording` for the target alone and returns its JSON record.
fn predict_target(
    args: &PlanArgs,
    format: InputFormat,
    target: u32,
    tmp: &Path,
) -> Result<Value, String> {
    let mut argv: Vec<String> = vec![
        "predict".into(),
        "--checkpoint".into(),
        args.checkpoint.display().to_string(),
        "--format".into(),
        format
            .to_possible_value()
            .map(|v| v.get_name().to_string())
            .unwrap_or_default(),
        args.input.display().to_string(),
        "--frame".into(),
        args.frame.to_string(),
        "--vehicle".into(),
        target.to_string(),
        "--out".into(),
        tmp.display().to_string(),
        "--threads".into(),
        args.threads.to_string(),
    ];
    if let Some(r) = &args.recording {
        argv.extend(["--recording".into(), r.clone()]);
    }
    let cmd = PredictArgs::augment_args(clap::Command::new("predict"));
    let matches = cmd.try_get_matches_from(argv).map_err(|e| e.to_string())?;
    let pargs = PredictArgs::from_arg_matches(&matches).map_err(|e| e.to_string())?;
    let checkpoint = load_checkpoint(&args.checkpoint).map_err(|e| e.to_string())?;
    predict_recording(&pargs, &checkpoint, format, &args.input)?;
    let text = std::fs::read_to_string(tmp).map_err(|e| format!("{}: {e}", tmp.display()))?;
    let v: Value = serde_json::from_str(&text).map_err(|e| format!("{}: {e}", tmp.display()))?;
    v["vehicles"]
        .as_array()
        .and_then(|a| {
            a.iter()
                .find(|x| x["vehicle"].as_u64() == Some(target as u64))
                .cloned()
        })
        .ok_or_else(|| format!("the predictor returned no prediction for vehicle {target}"))
}

fn num_pairs(v: &Value, what: &str) -> Result<Vec<[f64; 2]>, String> {
    v.as_array()
        .ok_or_else(|| format!("prediction: `{what}` is not a list"))?
        .iter()
        .map(|p| match (p[0].as_f64(), p[1].as_f64()) {
            (Some(a), Some(b)) => Ok([a, b]),
            _ => Err(format!("prediction: `{what}` holds a non-number")),
        })
        .collect()
}

pub fn run(args: &PlanArgs) -> Result<(), String> {
    let kind: PlannerKind = args
        .planner
        .parse()
        .map_err(|e: mmntp_plan::PlanError| e.to_string())?;
    let params = match &args.params {
        Some(p) => Params::from_toml_file(p).map_err(|e| e.to_string())?,
        None => Params::default(),
    };
    let format = resolve_format(args.format, std::slice::from_ref(&args.input))?;
    let read = read_one(format, &args.input, args.recording.as_deref(), false)?;
    let rec = &read.recording;
    let ego_track = find(rec, args.ego, &args.input, "ego")?;
    let ego_row = ego_track.row_of(args.frame).ok_or_else(|| {
        format!(
            "{}: vehicle {} is not in frame {}",
            args.input.display(),
            args.ego,
            args.frame
        )
    })?;
    let target_id = match args.target {
        Some(t) => Some(t),
        None => {
            let lf = ego_track
                .neighbours
                .get(ego_row)
                .map_or(0, |n| n[Neighbour::LeftFollowing as usize]);
            if lf == 0 {
                eprintln!("vehicle {} has no left-following vehicle at frame {}: planning without a target", args.ego, args.frame);
                None
            } else {
                Some(lf)
            }
        }
    };
    let sign = direction_sign(ego_track.direction);
    let (ex, _) = ego_track.centre(ego_row);
    let rf = RoadFrame {
        sign,
        s0: -sign * ex,
    };
    let dec = (rec.frame_rate / 5.0).round().max(1.0) as i64;
    let h = params.horizon;

    let ego_now = vehicle_at(ego_track, ego_row, &rf);
    let ego = Ego {
        state: [
            0.0,
            ego_now.vs,
            -sign * ego_track.x_acceleration[ego_row],
            ego_now.d,
            ego_now.vd,
            sign * ego_track.y_acceleration[ego_row],
        ],
        length: ego_now.length,
        width: ego_now.width,
    };
    // Lanes of the ego's carriageway, in d.
    let mut marks: Vec<f64> = rec
        .markings(ego_track.direction)
        .iter()
        .map(|y| sign * y)
        .collect();
    marks.sort_by(f64::total_cmp);
    let (road, lane_of) = if marks.len() >= 2 {
        let centres: Vec<f64> = marks.windows(2).map(|w| 0.5 * (w[0] + w[1])).collect();
        (
            Road {
                d_min: marks[0],
                d_max: *marks.last().expect("two"),
                lane_centres: centres.clone(),
            },
            centres,
        )
    } else {
        let c = vec![ego_now.d];
        (
            Road {
                d_min: ego_now.d - 1.8,
                d_max: ego_now.d + 1.8,
                lane_centres: c.clone(),
            },
            c,
        )
    };
    let nearest_lane = |d: f64| {
        lane_of
            .iter()
            .copied()
            .min_by(|a, b| (a - d).abs().total_cmp(&(b - d).abs()))
            .unwrap_or(d)
    };

    let mut target = None;
    let mut modes_out = Vec::new();
    if let Some(tid) = target_id {
        let tt = find(rec, tid, &args.input, "target")?;
        if tt.direction != ego_track.direction {
            return Err(format!(
                "target {tid} drives the other way from ego {}",
                args.ego
            ));
        }
        let trow = tt.row_of(args.frame).ok_or_else(|| {
            format!(
                "{}: target {tid} is not in frame {}",
                args.input.display(),
                args.frame
            )
        })?;
        let now = vehicle_at(tt, trow, &rf);
        let tmp = tempfile_path(&args.out);
        let record = predict_target(args, format, tid, &tmp);
        let _ = std::fs::remove_file(&tmp);
        let record = record?;
        let (tx, ty) = tt.centre(trow);
        let origin = rf.road_of_image(tx, ty);
        let mut modes = Vec::new();
        for (i, m) in record["modes"]
            .as_array()
            .ok_or("prediction has no modes")?
            .iter()
            .enumerate()
        {
            let pos = num_pairs(&m["positions_road_m"], "positions_road_m")?;
            let cov = m["covariances_road"]
                .as_array()
                .ok_or("prediction has no covariances_road")?;
            if pos.len() != h || cov.len() != h {
                return Err(format!(
                    "mode {i}: the predictor gives {} steps, the planner's horizon is {h} (set `horizon` in --params)",
                    pos.len()
                ));
            }
            let means: Vec<[f64; 2]> = pos
                .iter()
                .map(|p| [origin[0] + p[1], origin[1] + p[0]])
                .collect();
            let covariances = cov
                .iter()
                .map(|c| {
                    // `[[lat lat, lat long], [long lat, long long]]` to the planner's
                    // `[long, lat]` order.
                    let at = |i: usize, j: usize| c[i][j].as_f64().unwrap_or(f64::NAN);
                    [[at(1, 1), at(1, 0)], [at(0, 1), at(0, 0)]]
                })
                .collect();
            let probability = m["probability"].as_f64().unwrap_or(f64::NAN);
            modes_out.push(json!({
                "probability": probability,
                "means_road": means,
                "positions": m["positions"],
            }));
            modes.push(Mode {
                probability,
                means,
                covariances,
            });
        }
        // The predictor's softmax sums to 1 up to rounding in f32.
        let total: f64 = modes.iter().map(|m| m.probability).sum();
        if total.is_finite() && total > 0.0 {
            for m in &mut modes {
                m.probability /= total;
            }
        }
        let truth = logged_future(tt, args.frame, dec, h, &rf);
        target = Some((Target { now, modes, truth }, tid));
    }
    let others: Vec<(u32, Vehicle)> = rec
        .tracks
        .iter()
        .filter(|t| {
            t.id != args.ego && Some(t.id) != target_id && t.direction == ego_track.direction
        })
        .filter_map(|t| t.row_of(args.frame).map(|r| (t.id, vehicle_at(t, r, &rf))))
        .collect();
    let d_ref = match &target {
        Some((t, _)) => nearest_lane(t.now.d),
        None => nearest_lane(ego_now.d),
    };
    let scene = Scene {
        ego,
        target: target.as_ref().map(|(t, _)| t.clone()),
        others: others.iter().map(|(_, v)| *v).collect(),
        road,
        v_ref: ego_now.vs.max(0.0),
        d_ref,
        human: logged_future(ego_track, args.frame, dec, h, &rf),
    };
    let opts = PlanOptions {
        no_timing: args.no_timing,
        ..Default::default()
    };
    let plan = plan_with(&scene, &params, kind, &opts)
        .map_err(|e| format!("{}: {e}", args.input.display()))?;

    let to_file = |s: f64, d: f64, length: f64| -> [f64; 2] {
        let (x, y) = rf.image_of_road(s, d);
        read.frame.point(x, y, length)
    };
    let mut doc = serde_json::to_value(&plan).map_err(|e| e.to_string())?;
    if let Some(branches) = doc["branches"].as_array_mut() {
        for (b, pb) in branches.iter_mut().zip(&plan.branches) {
            b["positions"] = json!(pb
                .states
                .iter()
                .map(|x| to_file(x[0], x[3], scene.ego.length))
                .collect::<Vec<_>>());
        }
    }
    let vehicle_json = |id: u32, v: &Vehicle, role: &str| {
        json!({"id": id, "role": role, "s": v.s, "d": v.d, "vs": v.vs, "length": v.length, "width": v.width,
               "position": to_file(v.s, v.d, v.length)})
    };
    let mut vehicles = vec![vehicle_json(args.ego, &ego_now, "ego")];
    if let Some((t, tid)) = &target {
        vehicles.push(vehicle_json(*tid, &t.now, "target"));
    }
    vehicles.extend(
        others
            .iter()
            .filter(|(_, v)| v.s.abs() < 120.0)
            .map(|(id, v)| vehicle_json(*id, v, "other")),
    );
    let map = doc.as_object_mut().ok_or("plan is not an object")?;
    map.insert("recording".into(), json!(rec.name));
    map.insert(
        "checkpoint".into(),
        json!(args.checkpoint.display().to_string()),
    );
    map.insert("frame".into(), json!(args.frame));
    map.insert("ego".into(), json!(args.ego));
    map.insert("target".into(), json!(target_id));
    map.insert(
        "coordinates".into(),
        json!({"road": "ego road frame: s along the driving direction from the ego at the frame, d to the left (metres)",
               "recording": read.frame.description(), "unit": read.frame.unit()}),
    );
    map.insert("lane_markings_d".into(), json!(marks));
    map.insert("target_modes".into(), json!(modes_out));
    map.insert("vehicles".into(), json!(vehicles));
    map.insert("human_road".into(), json!(scene.human));
    write_json(&args.out, &doc)?;
    crate::log::note!(
        "{} plan for ego {} at frame {} of {}: {} branch(es), topology {}, fallback {}, executed input [{:.3}, {:.3}] m/s^3{}",
        kind.name(),
        args.ego,
        args.frame,
        rec.name,
        plan.branches.len(),
        plan.topology,
        plan.fallback,
        plan.executed_input[0],
        plan.executed_input[1],
        plan.solve_time_ms.map_or(String::new(), |t| format!(", {t:.1} ms"))
    );
    Ok(())
}

fn tempfile_path(out: &Path) -> PathBuf {
    let dir = out
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    dir.join(format!(".mmntp-plan-predict-{}.json", std::process::id()))
}

fn pairs_of(v: &Value) -> Vec<(f64, f64)> {
    v.as_array()
        .map(|a| {
            a.iter()
                .filter_map(|p| Some((p[0].as_f64()?, p[1].as_f64()?)))
                .collect()
        })
        .unwrap_or_default()
}

/// `mmntp plot plan`: the plan tree in the ego's road frame, s to the right, d (left) up.
pub fn plot(path: &Path, colours: &[&str]) -> Result<String, String> {
    use mmntp_cli::svg::{ticks, Svg};
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let doc: Value =
        serde_json::from_str(&text).map_err(|e| format!("{}: not JSON: {e}", path.display()))?;
    let branches = doc["branches"].as_array().ok_or_else(|| {
        format!(
            "{}: no `branches` (not a plan.json from `mmntp plan`)",
            path.display()
        )
    })?;
    let modes = doc["target_modes"].as_array().cloned().unwrap_or_default();
    let branch_pts: Vec<Vec<(f64, f64)>> = branches
        .iter()
        .map(|b| {
            b["states"]
                .as_array()
                .map(|xs| {
                    xs.iter()
                        .filter_map(|x| Some((x[0].as_f64()?, x[3].as_f64()?)))
                        .collect()
                })
                .unwrap_or_default()
        })
        .collect();
    let mode_pts: Vec<Vec<(f64, f64)>> = modes.iter().map(|m| pairs_of(&m["means_road"])).collect();
    let marks: Vec<f64> = doc["lane_markings_d"]
        .as_array()
        .map(|a| a.iter().filter_map(Value::as_f64).collect())
        .unwrap_or_default();
    let vehicles = doc["vehicles"].as_array().cloned().unwrap_or_default();
    // Extent: every drawn point, plus the vehicles near the ego.
    let mut s_lo = -20.0f64;
    let mut s_hi = 20.0f64;
    let mut d_lo = f64::INFINITY;
    let mut d_hi = f64::NEG_INFINITY;
    for &(s, d) in branch_pts.iter().chain(&mode_pts).flatten() {
        s_lo = s_lo.min(s);
        s_hi = s_hi.max(s);
        d_lo = d_lo.min(d);
        d_hi = d_hi.max(d);
    }
    for m in &marks {
        d_lo = d_lo.min(*m);
        d_hi = d_hi.max(*m);
    }
    if !d_lo.is_finite() {
        (d_lo, d_hi) = (-2.0, 2.0);
    }
    s_lo -= 10.0;
    s_hi += 10.0;
    d_lo -= 1.0;
    d_hi += 1.0;
    let (w, ml, mt, mb) = (1000.0, 50.0, 40.0, 40.0);
    // Equal scale along and across would make the road a thin strip: stretch d by up to 4x.
    let kx = (w - ml - 20.0) / (s_hi - s_lo);
    let ky = (kx * 4.0).min(300.0 / (d_hi - d_lo)).max(kx);
    let h = mt + mb + ky * (d_hi - d_lo);
    let px = |s: f64| ml + (s - s_lo) * kx;
    let py = |d: f64| mt + (d_hi - d) * ky;
    let mut svg = Svg::new(w, h.ceil());
    for m in &marks {
        svg.line(
            px(s_lo),
            py(*m),
            px(s_hi),
            py(*m),
            "stroke:#888;stroke-width:1;stroke-dasharray:8,6",
        );
    }
    for t in ticks(s_lo, s_hi, 10) {
        svg.text(px(t), h - 15.0, 11.0, "middle", &format!("{t:.0}"));
    }
    svg.text(
        w / 2.0,
        h - 2.0,
        11.0,
        "middle",
        "s (m, along the ego's driving direction)",
    );
    for v in &vehicles {
        let (Some(s), Some(d), Some(l), Some(wd)) = (
            v["s"].as_f64(),
            v["d"].as_f64(),
            v["length"].as_f64(),
            v["width"].as_f64(),
        ) else {
            continue;
        };
        if s < s_lo || s > s_hi {
            continue;
        }
        let style = match v["role"].as_str() {
            Some("ego") => "fill:#1f77b4;fill-opacity:0.35;stroke:#1f77b4",
            Some("target") => "fill:#d62728;fill-opacity:0.35;stroke:#d62728",
            _ => "fill:#999;fill-opacity:0.3;stroke:#666",
        };
        svg.rect(px(s - l / 2.0), py(d + wd / 2.0), l * kx, wd * ky, style);
        svg.text(
            px(s),
            py(d) + 4.0,
            10.0,
            "middle",
            &v["role"]
                .as_str()
                .unwrap_or("")
                .replace("other", &v["id"].to_string()),
        );
    }
    if let Some(hu) = doc["human_road"].as_array() {
        let pts: Vec<(f64, f64)> = hu
            .iter()
            .filter_map(|p| Some((px(p[0].as_f64()?), py(p[1].as_f64()?))))
            .collect();
        svg.polyline(&pts, "stroke:#555;stroke-width:1.5;stroke-dasharray:2,3");
    }
    for (i, pts) in mode_pts.iter().enumerate() {
        let c = colours[i % colours.len()];
        let pp: Vec<(f64, f64)> = pts.iter().map(|&(s, d)| (px(s), py(d))).collect();
        svg.polyline(
            &pp,
            &format!("stroke:{c};stroke-width:2;stroke-dasharray:7,5"),
        );
        if let Some(&(x, y)) = pp.last() {
            let p = modes[i]["probability"].as_f64().unwrap_or(f64::NAN);
            svg.text(x + 4.0, y - 4.0, 10.0, "start", &format!("p = {p:.2}"));
        }
    }
    for (b, pts) in branches.iter().zip(&branch_pts) {
        let c = b["mode"]
            .as_u64()
            .map_or("#000", |m| colours[m as usize % colours.len()]);
        let pp: Vec<(f64, f64)> = pts.iter().map(|&(s, d)| (px(s), py(d))).collect();
        svg.polyline(&pp, &format!("stroke:{c};stroke-width:2.5"));
        for &(x, y) in &pp {
            svg.circle(x, y, 1.8, &format!("fill:{c}"));
        }
    }
    let title = format!(
        "{} plan, ego {} at frame {} of {}{}{}",
        doc["planner"].as_str().unwrap_or("?"),
        doc["ego"],
        doc["frame"],
        doc["recording"].as_str().unwrap_or("?"),
        if doc["fallback"].as_bool() == Some(true) {
            " (fallback)"
        } else {
            ""
        },
        "; modes dashed, plans solid"
    );
    svg.text(ml, 20.0, 13.0, "start", &title);
    Ok(svg.finish())
}
