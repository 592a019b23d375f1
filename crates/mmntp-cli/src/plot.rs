//! `mmntp plot training|scene`: SVG figures.

use std::path::{Path, PathBuf};

use clap::{Args, Subcommand};
use mmntp_data::at_frame::windows_at;
use mmntp_data::{Dataset, RecordingIndex, WindowConfig, FEATURES};
use mmntp_nn::load_checkpoint;

use mmntp_cli::glue;
use mmntp_cli::run_dir;
use mmntp_cli::svg::{tick_label, ticks, Svg};

use crate::evaluate::{load_for, predict_windows};
use crate::input::{read_one, resolve_format, InputFormat};
use crate::output::write_atomic;
use crate::predict::change_time;
use crate::scene::{self, SceneMode};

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
    /// Also write a PNG beside the SVG (same name, `.png`), rendered with resvg.
    #[arg(long)]
    png: bool,
}

#[derive(Args, Debug)]
struct TrainingArgs {
    /// Run directory written by `mmntp train`.
    run_dir: PathBuf,
    /// Output SVG (default RUN_DIR/training.svg).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Also write a PNG beside the SVG (same name, `.png`), rendered with resvg.
    #[arg(long)]
    png: bool,
}

#[derive(Args, Debug)]
#[command(after_help = "\
Two sources of scenes: a prepared dataset's test split (--data DIR with --index or --count), \
or a recording at a frame (INPUT --frame N [--format F] [--vehicle V]: every vehicle with \
3 s of history at the frame, or only V), drawn on the recording's own lane markings. Every \
prediction goes through the same path as `mmntp predict` and `evaluate`.")]
struct SceneArgs {
    /// Prepared dataset directory; scenes come from its test split.
    #[arg(long, conflicts_with_all = ["format", "input", "frame", "vehicle", "recording"])]
    data: Option<PathBuf>,
    /// Recording format of INPUT (default: told from the file).
    #[arg(long, value_enum, requires = "input")]
    format: Option<InputFormat>,
    /// Recording to draw at --frame instead of a test window: a highD/exiD directory or
    /// `XX_tracks.csv`, an NGSIM file, a CommonRoad XML.
    #[arg(requires = "frame")]
    input: Option<PathBuf>,
    /// Recording id in a highD/exiD directory (default: the first), or NGSIM period (1-based).
    #[arg(long, requires = "input")]
    recording: Option<String>,
    /// Frame to predict from (recording's own numbering, a multiple of the 5 Hz step).
    #[arg(long, requires = "input")]
    frame: Option<i64>,
    /// Only this vehicle (track id).
    #[arg(long, requires = "input")]
    vehicle: Option<u32>,
    /// Model checkpoint.
    #[arg(long)]
    checkpoint: PathBuf,
    /// Test window to draw.
    #[arg(long, conflicts_with = "count", requires = "data")]
    index: Option<usize>,
    /// Draw this many windows, evenly spread over the test windows with a lane change
    /// (all windows when none has one).
    #[arg(long, requires = "data", value_parser = clap::builder::TypedValueParser::map(
        clap::value_parser!(u64).range(1..),
        |v| v as usize,
    ))]
    count: Option<usize>,
    /// Hide modes whose probability is below P (0 to 1); the legend counts them.
    #[arg(long, default_value_t = 0.0, value_name = "P")]
    min_probability: f64,
    /// Also write a PNG beside every SVG (same name, `.png`), rendered with resvg.
    #[arg(long)]
    png: bool,
    /// An `.svg` file (one scene) or a directory (scene_<index>.svg per test window,
    /// scene_<frame>_v<vehicle>.svg per recorded vehicle).
    #[arg(long)]
    out: PathBuf,
}

pub fn run(args: &PlotArgs) -> Result<(), String> {
    match &args.figure {
        Figure::Training(a) => training(a),
        Figure::Scene(a) => scenes(a),
        Figure::Plan(a) => {
            let svg = crate::plan::plot(&a.plan, &MODE_COLOURS)?;
            write_figure(&a.out, &svg, a.png)
        }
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

/// One panel: a line chart of `y` over `x` inside the rectangle at `(left, top)`; with
/// `mark_best` the least finite `y` is ringed and labelled (the epoch `best.safetensors` keeps).
#[allow(clippy::too_many_arguments)]
fn panel(
    svg: &mut Svg,
    left: f64,
    top: f64,
    x: &[f64],
    y: &[f64],
    title: &str,
    colour: &str,
    mark_best: bool,
) {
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
    let y_ticks = ticks(y0, y1, 5);
    for &t in &y_ticks {
        svg.line(left, py(t), left + w, py(t), "stroke:#ddd;stroke-width:0.5");
        svg.text(
            left - 4.0,
            py(t) + 4.0,
            10.0,
            "end",
            &tick_label(t, &y_ticks),
        );
    }
    // Epochs are whole numbers: a short run gets ticks 1, 2, not 1.2, 1.4, ...
    let x_ticks: Vec<f64> = ticks(x0, x1, 6)
        .into_iter()
        .filter(|t| t.fract() == 0.0)
        .collect();
    for &t in &x_ticks {
        svg.text(px(t), top + h + 14.0, 10.0, "middle", &format!("{t:.0}"));
    }
    svg.text(left + w / 2.0, top + h + 30.0, 11.0, "middle", "epoch");
    let pts: Vec<(f64, f64)> = x.iter().zip(y).map(|(&a, &b)| (px(a), py(b))).collect();
    svg.polyline(&pts, &format!("stroke:{colour};stroke-width:2"));
    for &(a, b) in pts.iter().filter(|(a, b)| a.is_finite() && b.is_finite()) {
        svg.circle(a, b, 2.5, &format!("fill:{colour}"));
    }
    let best = (0..y.len())
        .filter(|&i| y[i].is_finite())
        .min_by(|&i, &j| y[i].total_cmp(&y[j]));
    if let (true, Some(i)) = (mark_best, best) {
        let (a, b) = pts[i];
        svg.circle(a, b, 6.0, "fill:none;stroke:#111;stroke-width:1.5");
        // Inside the panel, on the side away from the point.
        let (tx, anchor) = if a > left + w / 2.0 {
            (a - 9.0, "end")
        } else {
            (a + 9.0, "start")
        };
        let ty = if b > top + h / 2.0 { b - 9.0 } else { b + 16.0 };
        svg.text(
            tx,
            ty,
            11.0,
            anchor,
            &format!("best: epoch {}, {:.3}", x[i], y[i]),
        );
    }
}

fn training(args: &TrainingArgs) -> Result<(), String> {
    let svg = training_svg(&args.run_dir)?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| args.run_dir.join(run_dir::TRAINING_PLOT));
    write_figure(&out, &svg, args.png)
}

/// The training figure of a run directory (its `metrics.csv`): the loss and the validation
/// minRMSE-1 per epoch, the best epoch marked.
pub(crate) fn training_svg(dir: &Path) -> Result<String, String> {
    let curve = read_curve(&dir.join(run_dir::METRICS))?;
    let mut svg = Svg::new(820.0, 320.0);
    let name = crate::train::run_name(&dir.join(run_dir::BEST_CHECKPOINT))
        .unwrap_or_else(|| dir.display().to_string());
    svg.text(410.0, 18.0, 14.0, "middle", &name);
    panel(
        &mut svg,
        60.0,
        50.0,
        &curve.epoch,
        &curve.train_loss,
        "training loss",
        "#1f77b4",
        false,
    );
    panel(
        &mut svg,
        460.0,
        50.0,
        &curve.epoch,
        &curve.val,
        "validation minRMSE-1 at 5 s (m)",
        "#d62728",
        true,
    );
    Ok(svg.finish())
}

pub(crate) use crate::scene::MODE_COLOURS;

/// The plot's modes from a model prediction: probabilities renormalised and position spreads
/// as the metrics see them ([`glue::metrics_prediction`]), manoeuvre vectors and change times
/// in seconds as `mmntp predict` writes them.
fn scene_modes(
    p: &mmntp_nn::Prediction,
    checkpoint: &mmntp_nn::Checkpoint,
) -> Result<Vec<SceneMode>, String> {
    let scored = glue::metrics_prediction(p, &checkpoint.normalisation)?;
    Ok(p.modes
        .iter()
        .zip(&scored.modes)
        .map(|(m, g)| SceneMode {
            probability: g.probability,
            positions: g.positions.iter().map(|q| (q.lat, q.long)).collect(),
            spreads: g
                .position_covariances
                .iter()
                .flatten()
                .map(|c| (c.sigma_lat, c.sigma_long, c.rho))
                .collect(),
            types: m.manoeuvre.types.clone(),
            change_times_s: (0..m.manoeuvre.change_times.len())
                .map(|i| {
                    let (_, s) = change_time(&checkpoint.config, &m.manoeuvre, i);
                    (s >= 0.0).then_some(s)
                })
                .collect(),
            step_manoeuvres: m.step_manoeuvres.clone(),
        })
        .collect())
}

/// Where the scenes go: one file, or a directory with one file per scene.
fn scene_paths(out: &Path, names: &[String]) -> Result<Vec<PathBuf>, String> {
    let stream = mmntp_io::is_stream(out);
    if stream && names.len() > 1 {
        return Err(format!(
            "--out {}: standard output or a device takes one scene, not {}; give one scene \
             or a directory",
            out.display(),
            names.len()
        ));
    }
    let single_file = names.len() == 1
        && (stream
            || out
                .extension()
                .is_some_and(|e| e.eq_ignore_ascii_case("svg")));
    if single_file {
        return Ok(vec![out.to_path_buf()]);
    }
    mmntp_io::create_dir(out).map_err(|e| format!("cannot create {}: {e}", out.display()))?;
    Ok(names.iter().map(|n| out.join(format!("{n}.svg"))).collect())
}

/// Writes `svg` to `path` and, with `png`, its rendering beside it.
fn write_figure(path: &Path, svg: &str, png: bool) -> Result<(), String> {
    write_atomic(path, svg.as_bytes())?;
    crate::log::note!("wrote {}", path.display());
    if png && !mmntp_io::is_stream(path) {
        let png_path = path.with_extension("png");
        let bytes = svg_to_png(svg).map_err(|e| format!("{}: {e}", png_path.display()))?;
        write_atomic(&png_path, &bytes)?;
        crate::log::note!("wrote {}", png_path.display());
    }
    Ok(())
}

/// Renders an SVG to PNG at its own size (text in the system's sans-serif font; without
/// fonts on the machine the text is left out of the PNG, the SVG keeps it).
pub(crate) fn svg_to_png(svg: &str) -> Result<Vec<u8>, String> {
    use resvg::{tiny_skia, usvg};
    let mut options = usvg::Options::default();
    let fonts = options.fontdb_mut();
    fonts.load_system_fonts();
    // The SVGs ask for `sans-serif`, which fontdb maps to Arial: take DejaVu Sans or
    // Liberation Sans where Arial is absent (most Linux machines).
    let families: Vec<String> = fonts
        .faces()
        .flat_map(|f| f.families.iter().map(|(name, _)| name.clone()))
        .collect();
    if let Some(sans) = ["Arial", "DejaVu Sans", "Liberation Sans", "Noto Sans"]
        .iter()
        .find(|want| families.iter().any(|f| f == *want))
    {
        fonts.set_sans_serif_family(*sans);
    }
    let tree = usvg::Tree::from_str(svg, &options).map_err(|e| format!("not a valid SVG: {e}"))?;
    let size = tree.size().to_int_size();
    let mut pixmap = tiny_skia::Pixmap::new(size.width(), size.height())
        .ok_or_else(|| format!("cannot render {}x{} pixels", size.width(), size.height()))?;
    resvg::render(
        &tree,
        tiny_skia::Transform::identity(),
        &mut pixmap.as_mut(),
    );
    pixmap
        .encode_png()
        .map_err(|e| format!("cannot encode PNG: {e}"))
}

fn scenes(args: &SceneArgs) -> Result<(), String> {
    if !(0.0..=1.0).contains(&args.min_probability) {
        return Err(format!(
            "--min-probability {}: give a probability from 0 to 1",
            args.min_probability
        ));
    }
    match (&args.data, &args.input) {
        (Some(data), None) => dataset_scenes(args, data),
        (None, Some(input)) => {
            let format = resolve_format(args.format, std::slice::from_ref(input))?;
            recording_scenes(args, format, input)
        }
        _ => Err("give either --data DIR or a recording INPUT --frame N [--format F]".into()),
    }
}

fn dataset_scenes(args: &SceneArgs, data: &Path) -> Result<(), String> {
    let dataset = Dataset::load(data).map_err(|e| e.to_string())?;
    let test = &dataset.test;
    if test.is_empty() {
        return Err(format!(
            "{}: the test split holds no windows",
            data.display()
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
    let names: Vec<String> = chosen.iter().map(|w| format!("scene_{w}")).collect();
    let paths = scene_paths(&args.out, &names)?;
    let preds = predict_windows(&ckpt, test, &chosen, 1)?;
    let name =
        crate::train::run_name(&args.checkpoint).unwrap_or_else(|| glue::model_name(&ckpt.config));
    for ((&w, p), path) in chosen.iter().zip(&preds).zip(&paths) {
        let title = format!(
            "{name}: test window {w} (recording {}, track {}, frame {})",
            dataset
                .recordings
                .get(test.recording[w] as usize)
                .map_or("?", String::as_str),
            test.track_id[w],
            test.last_observed_frame[w]
        );
        let view = scene::from_window(test, w, scene_modes(p, &ckpt)?, title);
        write_figure(path, &scene::render(&view, args.min_probability), args.png)?;
    }
    Ok(())
}

/// Scenes of a recording at `--frame`: the model inputs of `mmntp predict`
/// ([`windows_at`]), predicted by [`glue::Forecaster`], drawn on the recording's road.
fn recording_scenes(args: &SceneArgs, format: InputFormat, input: &Path) -> Result<(), String> {
    let frame = args.frame.ok_or("--format INPUT needs --frame N")?;
    let ckpt = load_checkpoint(&args.checkpoint).map_err(|e| e.to_string())?;
    let config = &ckpt.config;
    if config.features != FEATURES {
        return Err(format!(
            "{}: the model takes {} features, the pipeline makes {FEATURES}",
            args.checkpoint.display(),
            config.features
        ));
    }
    let read = read_one(format, input, args.recording.as_deref(), false)?;
    let recording = &read.recording;
    if let Some(v) = args.vehicle {
        if recording.tracks.iter().all(|t| t.id != v) {
            return Err(format!("{}: no vehicle {v}", input.display()));
        }
    }
    let window = WindowConfig {
        observed: config.obs_len,
        ..WindowConfig::default()
    };
    let index = RecordingIndex::new(recording, window.step_rate).map_err(|e| e.to_string())?;
    let dec = index.decimation;
    if frame.rem_euclid(dec) != 0 {
        return Err(format!(
            "--frame {frame}: the model runs at 5 Hz, so the frame must be a multiple of {dec}"
        ));
    }
    let windows = windows_at(&index, &window, frame, args.vehicle);
    if windows.is_empty() {
        return Err(format!(
            "{}: no vehicle{} has {} s of history at frame {frame}",
            input.display(),
            args.vehicle.map_or(String::new(), |v| format!(" {v}")),
            config.obs_len as f64 * glue::STEP_S
        ));
    }
    let forecaster = glue::Forecaster::new(&ckpt, 1)
        .map_err(|e| format!("{}: {e}", args.checkpoint.display()))?;
    let predictions = forecaster.predict_at_frame(&windows).map_err(|e| {
        format!(
            "{} on {} at frame {frame}: {e}",
            args.checkpoint.display(),
            read.path.display()
        )
    })?;
    let names: Vec<String> = windows
        .iter()
        .map(|w| format!("scene_{frame}_v{}", w.track.id))
        .collect();
    let paths = scene_paths(&args.out, &names)?;
    let name = crate::train::run_name(&args.checkpoint).unwrap_or_else(|| glue::model_name(config));
    for ((w, p), path) in windows.iter().zip(&predictions).zip(&paths) {
        let title = format!(
            "{name}: recording {}, vehicle {}, frame {frame}",
            recording.name, w.track.id
        );
        let view = scene::from_recording(
            recording,
            w.track,
            &w.rows,
            dec,
            config.pred_len,
            scene_modes(p, &ckpt)?,
            title,
        );
        write_figure(path, &scene::render(&view, args.min_probability), args.png)?;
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
            Figure::Scene(a) => a
                .data
                .iter()
                .chain(&a.input)
                .chain([&a.checkpoint])
                .cloned()
                .collect(),
            Figure::Plan(a) => vec![a.plan.clone()],
        }
    }
}
