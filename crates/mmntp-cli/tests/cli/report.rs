//! `mmntp report`: one self-contained HTML page of a main-job folder, checked against the
//! files it was made from; the training figure's best epoch against metrics.csv.

use std::path::Path;

use crate::common::{mmntp, s, tiny_run};

fn ok(out: &std::process::Output, what: &str) {
    assert!(
        out.status.success(),
        "{what} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The epoch and value of the least validation minRMSE-1 in a run's metrics.csv.
fn best_epoch(metrics: &Path) -> (String, f64) {
    let text = std::fs::read_to_string(metrics).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (e, v) = (col("epoch"), col("val_min_rmse_1_5s_m"));
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[e].to_string(), f[v].parse::<f64>().unwrap())
        })
        .filter(|(_, v)| v.is_finite())
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap()
}

#[test]
fn a_main_job_folder_becomes_one_page_with_its_tables_curves_and_scenes() {
    let tiny = tiny_run(7);
    let job = tiny.root.join("job");
    let run = job.join("runs").join("Tiny");
    std::fs::create_dir_all(&run).unwrap();
    std::fs::copy(tiny.run.join("metrics.csv"), run.join("metrics.csv")).unwrap();
    std::fs::write(
        job.join("tables.md"),
        "# Evaluation report\n\n### Table I: minRMSE-K (m)\n\n| K | Model | < 1 s |\n|---|---|---:|\n\
         | 1 | CV | 0.35 |\n| 1 | Tiny | 0.47 |\n\n*CV = constant velocity* <script>x</script>\n",
    )
    .unwrap();
    std::fs::write(
        job.join("provenance.json"),
        r#"{"command": "cargo xtask train-and-evaluate", "commit": "abc1234", "date_utc": "2026-12-17 08:00 UTC", "machine": "test box", "wall_minutes": 1.5}"#,
    )
    .unwrap();
    let scenes = job.join("scenes");
    ok(
        &mmntp(&[
            "plot",
            "scene",
            "--data",
            s(&tiny.dataset),
            "--checkpoint",
            s(&tiny.checkpoint),
            "--index",
            "0",
            "--out",
            s(&scenes),
        ]),
        "plot scene",
    );
    let scene_files = std::fs::read_dir(&scenes).unwrap().count();
    assert_eq!(scene_files, 1);

    ok(&mmntp(&["report", s(&job)]), "report");
    let page = std::fs::read_to_string(job.join("report.html")).unwrap();
    // The tables, rendered: a table whose cells are the markdown's.
    assert!(page.contains("<table>"), "{page}");
    for cell in ["<td>CV</td>", "<td>Tiny</td>", "0.47"] {
        assert!(page.contains(cell), "no {cell} in the page");
    }
    assert!(page.contains("<h3>Table I: minRMSE-K (m)</h3>"));
    // Raw HTML in the tables is shown, not run.
    assert!(!page.contains("<script>") && page.contains("&lt;script&gt;"));
    // The provenance line.
    for field in [
        "abc1234",
        "2026-12-17 08:00 UTC",
        "test box",
        "cargo xtask train-and-evaluate",
    ] {
        assert!(page.contains(field), "no {field} in the provenance");
    }
    // Every figure inlined: one training figure per run and every scene; nothing fetched.
    assert_eq!(page.matches("<svg").count(), 1 + scene_files);
    assert!(!page.contains("<?xml"));
    assert!(!page.contains("src=") && !page.contains("href=\"http"));
    // The training figure marks the epoch best.safetensors keeps: the least validation error.
    let (epoch, value) = best_epoch(&run.join("metrics.csv"));
    assert!(
        page.contains(&format!("best: epoch {epoch}, {value:.3}")),
        "no best-epoch label for epoch {epoch} ({value:.3})"
    );
    // `plot training` draws the same mark.
    let figure = tiny.root.join("training.svg");
    ok(
        &mmntp(&["plot", "training", s(&tiny.run), "--out", s(&figure)]),
        "plot training",
    );
    let svg = std::fs::read_to_string(&figure).unwrap();
    assert!(svg.contains(&format!("best: epoch {epoch}, {value:.3}")));

    // Made again, the page replaces the old one with the same bytes.
    ok(&mmntp(&["report", s(&job)]), "report again");
    assert_eq!(
        std::fs::read_to_string(job.join("report.html")).unwrap(),
        page
    );

    // A run directory of `mmntp train` on its own is a page too.
    let single = tiny.root.join("single.html");
    ok(
        &mmntp(&["report", s(&tiny.run), "--out", s(&single)]),
        "report of a run",
    );
    assert_eq!(
        std::fs::read_to_string(&single)
            .unwrap()
            .matches("<svg")
            .count(),
        1
    );
}

#[test]
fn nothing_to_report_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let out = mmntp(&["report", s(dir.path())]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("nothing to report"), "{err}");
    assert!(!dir.path().join("report.html").exists());
    let missing = dir.path().join("missing");
    let out = mmntp(&["report", s(&missing)]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("is not a directory"));
}
