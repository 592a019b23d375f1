//! Peer check: the planner's QP, exported to JSON, solved by OSQP from Python, agrees with
//! Clarabel's objective to 1e-5 relative. Skips (with a note) when `import osqp` fails.
//! Python: `MMNTP_PYTHON` if set, else `python3`.

use crate::common;

use std::process::Command;
use std::time::Instant;

use mmntp_plan::{export_first_qp, Params, PlannerKind};

fn python() -> String {
    std::env::var("MMNTP_PYTHON").unwrap_or_else(|_| "python3".into())
}

#[test]
fn osqp_agrees_on_the_objective() {
    let py = python();
    let ok = Command::new(&py)
        .args(["-c", "import osqp, scipy, numpy"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if !ok {
        mmntp_io::report_skip(&format!(
            "the OSQP peer: `{py} -c 'import osqp, scipy, numpy'` failed (pip install osqp)"
        ));
        return;
    }
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/python/osqp_peer.py");
    let dir = tempfile::tempdir().unwrap();
    let params = Params::default();
    // The target 40 m behind: a QP whose slacks stay at zero (ADMM converges slowly on the
    // 1e6-weighted slacks of a colliding start, and that is not what this compares).
    let mut scene = common::merge_scene(&params);
    let t = scene.target.as_mut().unwrap();
    for m in &mut t.modes {
        for mu in &mut m.means {
            mu[0] -= 25.0;
        }
    }
    t.now.s -= 25.0;
    for kind in [
        PlannerKind::Ml,
        PlannerKind::Robust,
        PlannerKind::Contingency,
    ] {
        let t = Instant::now();
        let (qp, ours) = export_first_qp(&scene, &params, kind).unwrap();
        let our_ms = t.elapsed().as_secs_f64() * 1e3;
        let path = dir.path().join(format!("{}.json", kind.name()));
        std::fs::write(&path, serde_json::to_string(&qp).unwrap()).unwrap();
        let out = Command::new(&py).arg(script).arg(&path).output().unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let theirs = v["objective"].as_f64().unwrap();
        let rel = (ours - theirs).abs() / theirs.abs().max(1.0);
        eprintln!(
            "{:12} n {} m {}: Clarabel {ours:.9} ({our_ms:.2} ms build + solve), OSQP {theirs:.9} ({:.2} ms, {} iterations, {}), rel {rel:.2e}",
            kind.name(),
            qp.n,
            qp.n_eq + qp.n_ineq,
            v["solve_time_ms"].as_f64().unwrap_or(f64::NAN),
            v["iterations"],
            v["status"]
        );
        assert!(
            rel < 1e-5,
            "{kind:?}: Clarabel {ours} vs OSQP {theirs} (rel {rel:e})"
        );
    }
}
