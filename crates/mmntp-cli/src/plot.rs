//! `mmntp plot training|scene`: SVG figures.

use std::path::{Path, PathBuf};

use clap::{Args, Subcommand};
use mmntp_data::{Dataset, WindowSet};
use mmntp_metrics::Mode;

use mmntp_cli::glue;
use mmntp_cli::svg::{sigma_ellipse, ticks, Svg};

use crate::evaluate::{load_for, predict_windows};
use crate::train::write_atomic;

#[derive(Args, Debug)]
pub struct PlotArgs {
    #[command(subcommand)]
    figure: Figure,
}

#[derive(Subcommand, Debug)]
enum Figure {
    /// Training loss and validation minRMSE-1 at 5 s per epoch, from RUN_DIR/metrics.csv.
    Training(TrainingArgs),
    /// Bird's-eye view of test scenes: lanes, the target and surrounding vehicles, history,
    /// ground truth and every predicted mode with its probability and 1-sigma ellipses.
    #[command(alias = "scenes")]
    Scene(SceneArgs),
    /// A plan tree from `mmntp plan` (the paper's Fig. 5): the target's modes dashed, the ego's
    /// branches solid in the matching colours, lanes and vehicles, in the ego's road frame.
    Plan(PlanPlotArgs),
}

#[derive(Args, Debug)]
struct PlanPlotArgs {
    /// `plan.json` written by `mmntp plan`.
    plan: PathBuf,
    /// Output SVG.
    #[arg(long)]
    out: PathBuf,
}

#[derive(Args, Debug)]
struct TrainingArgs {
    /// Run directory written by `mmntp train`.
    run_dir: PathBuf,
    /// Output SVG (default RUN_DIR/training.svg).
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(Args, Debug)]
struct SceneArgs {
    /// Prepared dataset directory; scenes come from its test split.
    #[arg(long)]
    data: PathBuf,
    /// Model checkpoint.
    #[arg(long)]
    checkpoint: PathBuf,
    /// Test window to draw.
    #[arg(long, conflicts_with = "count")]
    index: Option<usize>,
    /// Draw this many windows, evenly spread over the test windows with a lane change
    /// (all windows when none has one).
    #[arg(long, value_parser = clap::builder::TypedValueParser::map(
        clap::value_parser!(u64).range(1..),
        |v| v as usize,
    ))]
    count: Option<usize>,
    /// An `.svg` file (one scene) or a directory (scene_<index>.svg per scene).
    #[arg(long)]
    out: PathBuf,
}

pub fn run(args: &PlotArgs) -> Result<(), String> {
    match &args.figure {
        Figure::Training(a) => training(a),
        Figure::Scene(a) => scenes(a),
        Figure::Plan(a) => crate::plan::plot(&a.plan, &a.out, &MODE_COLOURS),
    }
}

struct Curve {
    epoch: Vec<f64>,
    train_loss: Vec<f64>,
    val: Vec<f64>,
}

fn read_curve(path: &Path) -> Result<Curve, String> {
    let mut reader =
        csv::Reader::from_path(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let headers = reader
        .headers()
        .map_err(|e| format!("{}: {e}", path.display()))?
        .clone();
    let col = |name: &str| {
        headers
            .iter()
            .position(|h| h == name)
            .ok_or_else(|| format!("{}: no column `{name}`", path.display()))
    };
    let (ce, cl, cv) = (
        col("epoch")?,
        col("train_loss")?,
        col("val_min_rmse_1_5s_m")?,
    );
    let mut curve = Curve {
        epoch: vec![],
        train_loss: vec![],
        val: vec![],
    };
    for (i, record) in reader.records().enumerate() {
        let record = record.map_err(|e| format!("{}: {e}", path.display()))?;
        let num = |c: usize, name: &str| -> Result<f64, String> {
            record
                .get(c)
                .and_then(|s| s.trim().parse::<f64>().ok())
                .ok_or_else(|| {
                    format!(
                        "{}: line {}, column `{name}` is not a number",
                        path.display(),
                        i + 2
                    )
                })
        };
        curve.epoch.push(num(ce, "epoch")?);
        curve.train_loss.push(num(cl, "train_loss")?);
        curve.val.push(num(cv, "val_min_rmse_1_5s_m")?);
    }
    if curve.epoch.is_empty() {
        return Err(format!("{}: no epochs recorded yet", path.display()));
    }
    Ok(curve)
}

/// One panel: a line chart of `y` over `x` inside the rectangle at `(left, top)`.
fn panel(svg: &mut Svg, left: f64, top: f64, x: &[f64], y: &[f64], title: &str, colour: &str) {
    let (w, h) = (340.0, 220.0);
    let finite: Vec<f64> = y.iter().copied().filter(|v| v.is_finite()).collect();
    let (mut y0, mut y1) = finite
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    if !y0.is_finite() {
        (y0, y1) = (0.0, 1.0);
    }
    if y1 - y0 < 1e-9 {
        y0 -= 0.5;
        y1 += 0.5;
    }
    let pad = (y1 - y0) * 0.08;
    let (y0, y1) = (y0 - pad, y1 + pad);
    let (x0, x1) = (x[0].min(1.0) - 0.0, x[x.len() - 1].max(x[0] + 1.0));
    let px = |v: f64| left + (v - x0) / (x1 - x0) * w;
    let py = |v: f64| top + h - (v - y0) / (y1 - y0) * h;
    svg.rect(left, top, w, h, "fill:none;stroke:#444;stroke-width:1");
    svg.text(left + w / 2.0, top - 8.0, 13.0, "middle", title);
    for t in ticks(y0, y1, 5) {
        svg.line(left, py(t), left + w, py(t), "stroke:#ddd;stroke-width:0.5");
        svg.text(left - 4.0, py(t) + 4.0, 10.0, "end", &format!("{t}"));
    }
    for t in ticks(x0, x1, 6) {
        svg.text(px(t), top + h + 14.0, 10.0, "middle", &format!("{t}"));
    }
    svg.text(left + w / 2.0, top + h + 30.0, 11.0, "middle", "epoch");
    let pts: Vec<(f64, f64)> = x.iter().zip(y).map(|(&a, &b)| (px(a), py(b))).collect();
    svg.polyline(&pts, &format!("stroke:{colour};stroke-width:2"));
    for &(a, b) in pts.iter().filter(|(a, b)| a.is_finite() && b.is_finite()) {
        svg.circle(a, b, 2.5, &format!("fill:{colour}"));
    }
}

fn training(args: &TrainingArgs) -> Result<(), String> {
    let curve = read_curve(&args.run_dir.join("metrics.csv"))?;
    let mut svg = Svg::new(820.0, 320.0);
    let name = crate::train::run_name(&args.run_dir.join("best.safetensors"))
        .unwrap_or_else(|| args.run_dir.display().to_string());
    svg.text(410.0, 18.0, 14.0, "middle", &name);
    panel(
        &mut svg,
        60.0,
        50.0,
        &curve.epoch,
        &curve.train_loss,
        "training loss",
        "#1f77b4",
    );
    panel(
        &mut svg,
        460.0,
        50.0,
        &curve.epoch,
        &curve.val,
        "validation minRMSE-1 at 5 s (m)",
        "#d62728",
    );
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| args.run_dir.join("training.svg"));
    write_atomic(&out, svg.finish().as_bytes())?;
    eprintln!("wrote {}", out.display());
    Ok(())
}

pub(crate) const MODE_COLOURS: [&str; 6] = [
    "#d62728", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2",
];

/// The observed positions of window `w` relative to its last observed one (from the per-step
/// displacements, walking backwards).
fn history_positions(windows: &WindowSet, w: usize) -> Vec<(f64, f64)> {
    let h = windows.history(w);
    let n = h.len() / 2;
    let mut pos = vec![(0.0, 0.0); n];
    for k in (1..n).rev() {
        pos[k - 1] = (pos[k].0 - h[2 * k] as f64, pos[k].1 - h[2 * k + 1] as f64);
    }
    pos
}

fn scene_svg(windows: &WindowSet, w: usize, modes: &[Mode], title: &str) -> String {
    let truth: Vec<(f64, f64)> = {
        let (mut lat, mut long) = (0.0, 0.0);
        windows
            .target(w)
            .chunks_exact(2)
            .map(|d| {
                lat += d[0] as f64;
                long += d[1] as f64;
                (lat, long)
            })
            .collect()
    };
    let history = history_positions(windows, w);
    let [right, left] = windows.road_bounds(w);
    let (right, left) = (right as f64, left as f64);
    // Longitudinal extent: everything drawn, with a margin.
    let mut lo = history[0].1.min(0.0) - 15.0;
    let mut hi = truth.last().map_or(0.0, |p| p.1) + 15.0;
    for m in modes {
        for p in &m.positions {
            lo = lo.min(p.long - 10.0);
            hi = hi.max(p.long + 10.0);
        }
    }
    for t in [0, windows.predicted - 1] {
        for slot in 0..windows.sv_ids(w).len() {
            if let Some(b) = windows.sv_box(w, t, slot).filter(|b| b[1].is_finite()) {
                lo = lo.min(b[1] as f64 - b[2] as f64);
                hi = hi.max(b[1] as f64 + b[2] as f64);
            }
        }
    }
    let lo = lo.max(-150.0);
    let hi = hi.min(250.0);
    // Lateral is stretched 3x: a highway scene is ~200 m long and ~12 m wide.
    let (sx, sy) = (1000.0 / (hi - lo), 3.0 * 1000.0 / (hi - lo));
    let (margin, top) = (40.0, 60.0);
    let width = 1000.0 + 2.0 * margin;
    let height = top + (left - right) * sy + 90.0;
    let x = |long: f64| margin + (long - lo) * sx;
    // Image up = the driver's left, as in the paper's figures.
    let y = |lat: f64| top + (left - lat) * sy;
    let mut svg = Svg::new(width, height);
    svg.text(width / 2.0, 20.0, 14.0, "middle", title);
    svg.text(
        width / 2.0,
        38.0,
        11.0,
        "middle",
        "road frame of the target vehicle, travel to the right; lateral axis stretched 3x",
    );
    svg.rect(
        x(lo),
        y(left),
        x(hi) - x(lo),
        (left - right) * sy,
        "fill:#f2f2f2;stroke:none",
    );
    svg.line(x(lo), y(left), x(hi), y(left), "stroke:#333;stroke-width:2");
    svg.line(
        x(lo),
        y(right),
        x(hi),
        y(right),
        "stroke:#333;stroke-width:2",
    );
    // Inner markings from the TV's own lane (features 2 = lane width, 6 = distance to its
    // left marking at the last observed step), repeated across the road: exact for the
    // equal-width lanes of highD and the simulator.
    let input = windows.input(w);
    let last = &input[(windows.observed - 1) * mmntp_data::FEATURES..];
    let (lane_width, to_left) = (last[2] as f64, last[6] as f64);
    if lane_width > 0.5 {
        let mut m = to_left;
        while m < left - 0.3 {
            m += lane_width;
        }
        m -= lane_width;
        while m > right + 0.3 {
            svg.line(
                x(lo),
                y(m),
                x(hi),
                y(m),
                "stroke:#888;stroke-width:1;stroke-dasharray:8,8",
            );
            m -= lane_width;
        }
    }
    let draw_box = |svg: &mut Svg, lat: f64, long: f64, len: f64, wid: f64, style: &str| {
        svg.rect(
            x(long - len / 2.0),
            y(lat + wid / 2.0),
            len * sx,
            wid * sy,
            style,
        );
    };
    for slot in 0..windows.sv_ids(w).len() {
        let track: Vec<(f64, f64)> = (0..windows.predicted)
            .filter_map(|t| windows.sv_box(w, t, slot))
            .filter(|b| b[0].is_finite())
            .map(|b| (x(b[1] as f64), y(b[0] as f64)))
            .collect();
        svg.polyline(&track, "stroke:#1f77b4;stroke-width:1;stroke-opacity:0.4");
        if let Some(b) = windows.sv_box(w, 0, slot).filter(|b| b[0].is_finite()) {
            draw_box(
                &mut svg,
                b[0] as f64,
                b[1] as f64,
                b[2] as f64,
                b[3] as f64,
                "fill:#aec7e8;stroke:#1f77b4;stroke-width:1",
            );
        }
    }
    draw_box(
        &mut svg,
        0.0,
        0.0,
        windows.tv_length[w] as f64,
        windows.tv_width[w] as f64,
        "fill:#ffbb78;stroke:#333;stroke-width:1.5",
    );
    let hist: Vec<(f64, f64)> = history.iter().map(|p| (x(p.1), y(p.0))).collect();
    svg.polyline(&hist, "stroke:#333;stroke-width:2");
    let gt: Vec<(f64, f64)> = std::iter::once((0.0, 0.0))
        .chain(truth.iter().copied())
        .map(|p| (x(p.1), y(p.0)))
        .collect();
    svg.polyline(&gt, "stroke:#000;stroke-width:2.5;stroke-dasharray:6,4");
    for (rank, m) in modes.iter().enumerate() {
        let colour = MODE_COLOURS[rank % MODE_COLOURS.len()];
        if let Some(covs) = &m.position_covariances {
            for t in (4..m.positions.len()).step_by(5) {
                let (a, b, angle) = sigma_ellipse(
                    covs[t].sigma_long * sx,
                    covs[t].sigma_lat * sy,
                    -covs[t].rho,
                );
                svg.ellipse(
                    x(m.positions[t].long),
                    y(m.positions[t].lat),
                    a,
                    b,
                    angle.to_degrees(),
                    &format!("fill:{colour};fill-opacity:0.12;stroke:{colour};stroke-width:0.8"),
                );
            }
        }
        let pts: Vec<(f64, f64)> = std::iter::once((0.0, 0.0))
            .chain(m.positions.iter().map(|p| (p.lat, p.long)))
            .map(|p| (x(p.1), y(p.0)))
            .collect();
        let width = 1.0 + 3.0 * m.probability;
        svg.polyline(&pts, &format!("stroke:{colour};stroke-width:{width:.2}"));
        if let Some(&(px, py)) = pts.last() {
            svg.text(
                px + 4.0,
                py + 4.0,
                11.0,
                "start",
                &format!("{:.0}%", 100.0 * m.probability),
            );
        }
    }
    // Legend.
    let ly = height - 30.0;
    svg.line(margin, ly, margin + 30.0, ly, "stroke:#333;stroke-width:2");
    svg.text(margin + 35.0, ly + 4.0, 11.0, "start", "observed 3 s");
    svg.line(
        margin + 140.0,
        ly,
        margin + 170.0,
        ly,
        "stroke:#000;stroke-width:2.5;stroke-dasharray:6,4",
    );
    svg.text(margin + 175.0, ly + 4.0, 11.0, "start", "ground truth 5 s");
    svg.line(
        margin + 300.0,
        ly,
        margin + 330.0,
        ly,
        "stroke:#d62728;stroke-width:3",
    );
    svg.text(
        margin + 335.0,
        ly + 4.0,
        11.0,
        "start",
        "modes by probability (label %, 1-sigma ellipses at 1..5 s)",
    );
    let sx_tick = ticks(lo, hi, 8);
    for t in sx_tick {
        svg.text(x(t), y(right) + 16.0, 10.0, "middle", &format!("{t} m"));
    }
    svg.finish()
}

fn scenes(args: &SceneArgs) -> Result<(), String> {
    let dataset = Dataset::load(&args.data).map_err(|e| e.to_string())?;
    let test = &dataset.test;
    if test.is_empty() {
        return Err(format!(
            "{}: the test split holds no windows",
            args.data.display()
        ));
    }
    let ckpt = load_for(&args.checkpoint, test)?;
    let chosen: Vec<usize> = match (args.index, args.count) {
        (Some(i), _) => {
            if i >= test.len() {
                return Err(format!(
                    "--index {i} is out of range: the test split has {} windows",
                    test.len()
                ));
            }
            vec![i]
        }
        (None, count) => {
            let k = count.unwrap_or(1).max(1);
            let lane_changes: Vec<usize> = (0..test.len())
                .filter(|&w| test.has_lane_change(w))
                .collect();
            let pool = if lane_changes.is_empty() {
                (0..test.len()).collect()
            } else {
                lane_changes
            };
            glue::subset(pool.len(), Some(k))
                .into_iter()
                .map(|i| pool[i])
                .collect()
        }
    };
    let stream = mmntp_io::is_stream(&args.out);
    if stream && chosen.len() > 1 {
        return Err(format!(
            "--out {}: standard output or a device takes one scene, not {}; give --index, \
             --count 1, or a directory",
            args.out.display(),
            chosen.len()
        ));
    }
    let single_file = chosen.len() == 1
        && (stream
            || args
                .out
                .extension()
                .is_some_and(|e| e.eq_ignore_ascii_case("svg")));
    if !single_file {
        mmntp_io::create_dir(&args.out)
            .map_err(|e| format!("cannot create {}: {e}", args.out.display()))?;
    }
    let preds = predict_windows(&ckpt, test, &chosen, 1)?;
    let name =
        crate::train::run_name(&args.checkpoint).unwrap_or_else(|| glue::model_name(&ckpt.config));
    for (&w, p) in chosen.iter().zip(&preds) {
        let prediction = glue::metrics_prediction(p, &ckpt.normalisation)?;
        let title = format!(
            "{name}: test window {w} (recording {}, track {}, frame {})",
            dataset
                .recordings
                .get(test.recording[w] as usize)
                .map_or("?", String::as_str),
            test.track_id[w],
            test.last_observed_frame[w]
        );
        let svg = scene_svg(test, w, &prediction.modes, &title);
        let path = if single_file {
            args.out.clone()
        } else {
            args.out.join(format!("scene_{w}.svg"))
        };
        write_atomic(&path, svg.as_bytes())?;
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}

impl PlotArgs {
    /// What the command reads: a run directory's files (its SVGs aside), or the dataset and
    /// the checkpoint of a scene.
    pub fn inputs(&self) -> Vec<PathBuf> {
        match &self.figure {
            Figure::Training(a) => std::fs::read_dir(&a.run_dir)
                .into_iter()
                .flatten()
                .flatten()
                .map(|e| e.path())
                .filter(|p| p.extension().is_none_or(|e| e != "svg"))
                .collect(),
            Figure::Scene(a) => vec![a.data.clone(), a.checkpoint.clone()],
            Figure::Plan(a) => vec![a.plan.clone()],
        }
    }
}
