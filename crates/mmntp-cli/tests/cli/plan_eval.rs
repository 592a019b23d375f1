//! `mmntp plan-eval`: closed loop on the synthetic highway and open loop on a real US-101
//! scene (skips when `../shared/data` is absent), with a tiny untrained checkpoint: the tables
//! hold every planner and metric over the same episodes, the results are reproducible, a
//! finished evaluation is kept without --force, and impossible requests are clear errors.

use std::path::Path;

use serde_json::Value;

/// Runs the binary: whether it succeeded, and its stderr.
fn mmntp(args: &[&str]) -> (bool, String) {
    let out = crate::common::mmntp(args);
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn tiny_checkpoint(dir: &Path) -> String {
    crate::common::tiny_checkpoint(dir)
        .to_str()
        .unwrap()
        .to_string()
}

fn rows(dir: &Path) -> Vec<Value> {
    let v: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("results.json")).unwrap()).unwrap();
    v["rows"].as_array().unwrap().clone()
}

/// The rows without the wall-clock ones.
fn timeless(rows: &[Value]) -> Vec<Value> {
    rows.iter()
        .filter(|r| {
            let m = r["metric"].as_str().unwrap();
            !m.starts_with("solve_time") && !m.starts_with("predict_and_plan")
        })
        .cloned()
        .collect()
}

#[test]
fn closed_loop_on_the_synthetic_highway() {
    let dir = tempfile::tempdir().unwrap();
    let ck = tiny_checkpoint(dir.path());
    let out = dir.path().join("eval");
    let out_s = out.to_str().unwrap();
    let args = [
        "plan-eval",
        "--checkpoint",
        &ck,
        "--episodes",
        "3",
        "--minutes",
        "2",
        "--seconds",
        "4",
        "--profile",
        "on-ramp,motorway",
        "--out",
        out_s,
    ];
    let (ok, err) = mmntp(&args);
    assert!(ok, "{err}");
    let first = rows(&out);
    let tables = std::fs::read_to_string(out.join("tables.txt")).unwrap();
    for planner in ["cv", "ml", "robust", "contingency"] {
        assert!(tables.contains(planner), "{tables}");
        let mine: Vec<&Value> = first
            .iter()
            .filter(|r| r["table"] == "Planning" && r["planner"] == planner)
            .collect();
        for metric in [
            "collision_rate",
            "success_rate",
            "progress_vs_human",
            "solve_time_median",
            "fallback_rate",
        ] {
            let r = mine
                .iter()
                .find(|r| r["metric"] == metric)
                .unwrap_or_else(|| panic!("{planner}: no {metric} row"));
            let v = r["value"].as_f64().unwrap();
            assert!(v.is_finite(), "{planner} {metric}: {v}");
            if let Some(ci) = r["ci95"].as_array() {
                let (lo, hi) = (ci[0].as_f64().unwrap(), ci[1].as_f64().unwrap());
                assert!(
                    lo <= v + 1e-9 && v <= hi + 1e-9,
                    "{planner} {metric}: {v} outside [{lo}, {hi}]"
                );
            }
        }
        // Every planner saw the same episodes.
        let n = mine
            .iter()
            .find(|r| r["metric"] == "collision_rate")
            .unwrap()["episodes"]
            .as_u64();
        assert_eq!(n, Some(3), "{planner}");
    }
    assert!(first
        .iter()
        .any(|r| r["table"] == "Planning (paired)" && r["against"] == "ml"));
    // A finished evaluation is kept without --force; with it the same numbers come back.
    let (ok, err) = mmntp(&args);
    assert!(!ok && err.contains("--force"), "{err}");
    assert_eq!(rows(&out), first);
    let mut forced = args.to_vec();
    forced.push("--force");
    let (ok, err) = mmntp(&forced);
    assert!(ok, "{err}");
    assert_eq!(timeless(&rows(&out)), timeless(&first));
}

#[test]
fn impossible_requests_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let ck = tiny_checkpoint(dir.path());
    let out = dir.path().join("eval");
    let out_s = out.to_str().unwrap();
    for (extra, says) in [
        (vec!["--planners", "oracle"], "oracle"),
        (vec!["--planners", "human"], "human"),
        (vec!["--planners", "fast"], "unknown planner"),
        (vec!["--profile", "moon"], "unknown profile"),
        (
            vec!["--set", "commonroad:nowhere", "--closed-loop"],
            "--closed-loop",
        ),
        (vec!["--set", "nowhere"], "FORMAT:PATH"),
    ] {
        let mut a = vec![
            "plan-eval",
            "--checkpoint",
            &ck,
            "--episodes",
            "1",
            "--out",
            out_s,
        ];
        a.extend(extra);
        let (ok, err) = mmntp(&a);
        assert!(!ok, "{a:?} succeeded");
        assert!(err.contains(says), "{a:?}: {err}");
        assert!(!out.join("results.json").exists());
    }
}

#[test]
fn open_loop_on_real_scenes() {
    let scenes = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/data/real/commonroad_ngsim_us101"
    );
    if !Path::new(scenes).exists() {
        mmntp_io::report_skip(&format!("{scenes} is absent"));
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let ck = tiny_checkpoint(dir.path());
    let out = dir.path().join("eval");
    let set = format!("commonroad:{scenes}");
    let (ok, err) = mmntp(&[
        "plan-eval",
        "--checkpoint",
        &ck,
        "--set",
        &set,
        "--planners",
        "cv,contingency,oracle",
        "--episodes",
        "4",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let rows = rows(&out);
    for planner in ["cv", "contingency", "oracle"] {
        let r = rows
            .iter()
            .find(|r| r["planner"] == planner && r["metric"] == "collision_rate")
            .unwrap_or_else(|| panic!("{planner}: no collision row"));
        assert!(r["episodes"].as_u64().unwrap() >= 1);
        assert_eq!(r["set"], set.as_str());
    }
}
