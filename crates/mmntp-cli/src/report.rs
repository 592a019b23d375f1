//! `mmntp report DIR`: one self-contained HTML page of a run directory (`mmntp train`) or of a
//! main-job folder (`cargo xtask train-and-evaluate`): its provenance, the tables
//! (`tables.md`, rendered), the training curves of every run and the scene plots, the figures
//! inlined as SVG, so the page opens anywhere without its folder.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use clap::Args;

#[derive(Args, Debug)]
pub struct ReportArgs {
    /// A run directory of `mmntp train` or the output folder of `cargo xtask
    /// train-and-evaluate`.
    dir: PathBuf,
    /// The HTML file to write (default DIR/report.html).
    #[arg(long)]
    out: Option<PathBuf>,
}

impl ReportArgs {
    /// What the command reads, which the page may never overwrite (an earlier report.html
    /// is not among them: it is replaced).
    pub fn inputs(&self) -> Vec<PathBuf> {
        let d = &self.dir;
        let mut files: Vec<PathBuf> = ["tables.md", "provenance.json", "metrics.csv", "scenes"]
            .iter()
            .map(|f| d.join(f))
            .collect();
        files.extend(
            runs(d)
                .unwrap_or_default()
                .into_iter()
                .map(|(_, r)| r.join("metrics.csv")),
        );
        files
    }
}

const STYLE: &str = "body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;\
padding:0 1em;color:#222}table{border-collapse:collapse;margin:0.6em 0 1.2em;font-size:0.9em}\
th,td{border:1px solid #ccc;padding:0.2em 0.55em}td{text-align:right}th{background:#f3f3f3}\
td:first-child,td:nth-child(2){text-align:left}h2{border-bottom:1px solid #ddd;\
padding-bottom:0.2em;margin-top:2em}figure{margin:1em 0}figcaption{font-size:0.9em;color:#555}\
svg{max-width:100%;height:auto}.provenance{color:#555;font-size:0.9em}code{font-size:0.95em}";

pub fn run(args: &ReportArgs) -> Result<(), String> {
    let dir = &args.dir;
    if !dir.is_dir() {
        return Err(format!("{} is not a directory", dir.display()));
    }
    let page = page(dir)?;
    let out = args.out.clone().unwrap_or_else(|| dir.join("report.html"));
    mmntp_io::write_file(&out, page.as_bytes()).map_err(|e| format!("{}: {e}", out.display()))?;
    if !mmntp_io::is_stream(&out) {
        crate::log::note!("wrote {}", out.display());
    }
    Ok(())
}

/// The page of `dir`; an error when it holds nothing to report.
pub fn page(dir: &Path) -> Result<String, String> {
    let runs = runs(dir)?;
    let scenes = svg_files(&dir.join("scenes"))?;
    let tables = read_optional(&dir.join("tables.md"))?;
    if tables.is_none() && runs.is_empty() && scenes.is_empty() {
        return Err(format!(
            "{}: nothing to report (no tables.md, no metrics.csv, no runs/*/metrics.csv, no \
             scenes/*.svg): give a run directory of `mmntp train` or the folder of `cargo xtask \
             train-and-evaluate`",
            dir.display()
        ));
    }
    let name = dir
        .canonicalize()
        .ok()
        .and_then(|d| d.file_name().map(|n| n.to_string_lossy().into_owned()))
        .unwrap_or_else(|| dir.display().to_string());
    let mut html = String::new();
    let _ = write!(
        html,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>mmntp \
         report: {}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n<h1>mmntp report: {}</h1>\n",
        escape(&name),
        escape(&name)
    );
    if let Some(p) = provenance(dir)? {
        html.push_str(&p);
    }
    let mut sections = Vec::new();
    if tables.is_some() {
        sections.push(("tables", "Tables"));
    }
    if !runs.is_empty() {
        sections.push(("training", "Training"));
    }
    if !scenes.is_empty() {
        sections.push(("scenes", "Scenes"));
    }
    html.push_str("<nav><p>");
    for (i, (id, title)) in sections.iter().enumerate() {
        let sep = if i == 0 { "" } else { " · " };
        let _ = write!(html, "{sep}<a href=\"#{id}\">{title}</a>");
    }
    html.push_str("</p></nav>\n");
    if let Some(markdown) = tables {
        html.push_str("<section id=\"tables\">\n<h2>Tables</h2>\n");
        html.push_str(&markdown_html(&markdown));
        html.push_str("</section>\n");
    }
    if !runs.is_empty() {
        html.push_str("<section id=\"training\">\n<h2>Training</h2>\n");
        for (label, run_dir) in &runs {
            let figure = crate::plot::training_svg(run_dir)?;
            let _ = write!(
                html,
                "<figure>\n{}\n<figcaption>{}: training loss and validation minRMSE-1 at 5 s \
                 per epoch (<code>{}</code>)</figcaption>\n</figure>\n",
                inline_svg(&figure),
                escape(label),
                escape(&run_dir.join("metrics.csv").display().to_string())
            );
        }
        html.push_str("</section>\n");
    }
    if !scenes.is_empty() {
        html.push_str("<section id=\"scenes\">\n<h2>Scenes</h2>\n");
        for path in &scenes {
            let svg = read(path)?;
            let _ = write!(
                html,
                "<figure>\n{}\n<figcaption><code>{}</code></figcaption>\n</figure>\n",
                inline_svg(&svg),
                escape(&path.display().to_string())
            );
        }
        html.push_str("</section>\n");
    }
    html.push_str("</body>\n</html>\n");
    Ok(html)
}

/// The runs of `dir`, by name: `dir` itself when it holds `metrics.csv`, else every
/// `dir/runs/NAME` that does, in name order.
fn runs(dir: &Path) -> Result<Vec<(String, PathBuf)>, String> {
    if dir.join("metrics.csv").is_file() {
        let name = crate::train::run_name(&dir.join("best.safetensors"))
            .unwrap_or_else(|| dir.display().to_string());
        return Ok(vec![(name, dir.to_path_buf())]);
    }
    let runs_dir = dir.join("runs");
    if !runs_dir.is_dir() {
        return Ok(Vec::new());
    }
    let mut out: Vec<(String, PathBuf)> = std::fs::read_dir(&runs_dir)
        .map_err(|e| format!("cannot read {}: {e}", runs_dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("metrics.csv").is_file())
        .map(|p| {
            let name = p
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            (name, p)
        })
        .collect();
    out.sort();
    Ok(out)
}

/// The `.svg` files directly in `dir` (none when it does not exist), in name order.
fn svg_files(dir: &Path) -> Result<Vec<PathBuf>, String> {
    if !dir.is_dir() {
        return Ok(Vec::new());
    }
    let mut out: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| format!("cannot read {}: {e}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "svg") && p.is_file())
        .collect();
    out.sort();
    Ok(out)
}

/// Figures above this size are not inlined (a page should open quickly).
const MAX_FIGURE_BYTES: u64 = 8 << 20;

fn read(path: &Path) -> Result<String, String> {
    let bytes = mmntp_io::read_input(path, MAX_FIGURE_BYTES)
        .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    String::from_utf8(bytes).map_err(|_| format!("{} is not UTF-8 text", path.display()))
}

fn read_optional(path: &Path) -> Result<Option<String>, String> {
    if path.is_file() {
        read(path).map(Some)
    } else {
        Ok(None)
    }
}

/// The main job's `provenance.json` as one line: command, commit, date, machine, minutes.
fn provenance(dir: &Path) -> Result<Option<String>, String> {
    let path = dir.join("provenance.json");
    let Some(text) = read_optional(&path)? else {
        return Ok(None);
    };
    let value: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| format!("{}: not JSON ({e})", path.display()))?;
    let field = |k: &str| {
        value
            .get(k)
            .map(|v| v.as_str().map_or_else(|| v.to_string(), str::to_owned))
    };
    let mut parts = Vec::new();
    if let Some(c) = field("command") {
        parts.push(format!("<code>{}</code>", escape(&c)));
    }
    for (key, label) in [
        ("commit", "commit"),
        ("date_utc", "date"),
        ("machine", "machine"),
        ("wall_minutes", "minutes"),
    ] {
        if let Some(v) = field(key) {
            parts.push(format!("{label} {}", escape(&v)));
        }
    }
    Ok(Some(format!(
        "<p class=\"provenance\">{}</p>\n",
        parts.join(" · ")
    )))
}

/// Markdown (the tables' file: headings, lists, tables, emphasis) as HTML. Raw HTML in the
/// input is escaped, not passed through.
fn markdown_html(markdown: &str) -> String {
    use pulldown_cmark::{html, Event, Options, Parser};
    let parser = Parser::new_ext(markdown, Options::ENABLE_TABLES).map(|event| match event {
        Event::Html(raw) | Event::InlineHtml(raw) => Event::Text(raw),
        other => other,
    });
    let mut out = String::new();
    html::push_html(&mut out, parser);
    out
}

/// An SVG document as an element for the page: without its XML declaration.
fn inline_svg(svg: &str) -> &str {
    let s = svg.trim_start();
    match s.strip_prefix("<?xml") {
        Some(rest) => rest.split_once("?>").map_or(s, |(_, r)| r.trim_start()),
        None => s,
    }
}

fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}
