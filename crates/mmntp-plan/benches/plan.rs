//! Solve time of the contingency planner for N = 1, 3, 6 target modes on the two-lane merge
//! scene of the tests (the target behind in the left lane, a leader ahead), modes spread in
//! speed. Each case plans `MMNTP_BENCH_PLANS` (default 200) perturbed scenes with the default
//! QP solver (the plan tree's Riccati interior-point method) and a quarter as many with
//! Clarabel, side by side in the same run.
//! The last line printed is one JSON object (`cargo xtask bench plan --json`).

#[path = "../tests/plan/common/mod.rs"]
mod common;

use mmntp_plan::{plan, Params, PlannerKind, QpSolver, Target};

fn percentile(sorted: &[f64], q: f64) -> f64 {
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i]
}

fn main() {
    let plans: usize = std::env::var("MMNTP_BENCH_PLANS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(200);
    // `cases`: the default solver; `clarabel_cases`: the reference on the first scenes.
    let (mut cases, mut clarabel_cases) = (Vec::new(), Vec::new());
    for solver in [QpSolver::Riccati, QpSolver::Clarabel] {
        let mut params = Params::default();
        params.scp.solver = solver;
        let (name, plans) = match solver {
            QpSolver::Riccati => ("riccati", plans),
            QpSolver::Clarabel => ("clarabel", plans.div_ceil(4)),
        };
        for n in [1usize, 3, 6] {
            let mut times = Vec::with_capacity(plans);
            let mut fallbacks = 0;
            let mut scp = 0usize;
            let mut ipm = 0u32;
            for r in 0..plans {
                // Deterministic spread of scenes: target gap and speed vary per plan.
                let gap = -25.0 + 20.0 * ((r * 37 % 101) as f64 / 100.0);
                let v_tv = 24.0 + 6.0 * ((r * 53 % 97) as f64 / 96.0);
                let mut scene = common::merge_scene(&params);
                let p = 1.0 / n as f64;
                let modes = (0..n)
                    .map(|i| {
                        let dv = if n == 1 {
                            0.0
                        } else {
                            -5.0 + 10.0 * i as f64 / (n - 1) as f64
                        };
                        common::cv_mode(p, gap, common::LANE, v_tv + dv, 0.5, &params)
                    })
                    .collect();
                scene.target = Some(Target {
                    now: common::vehicle(gap, common::LANE, v_tv),
                    modes,
                    truth: None,
                });
                let out = plan(&scene, &params, PlannerKind::Contingency).expect("valid scene");
                times.push(out.solve_time_ms.expect("timed"));
                fallbacks += out.fallback as usize;
                scp += out.scp_iterations;
                ipm += out.solver_iterations;
            }
            times.sort_by(f64::total_cmp);
            let median = percentile(&times, 0.5);
            let p95 = percentile(&times, 0.95);
            let max = *times.last().expect("plans > 0");
            eprintln!("{name:8} N = {n}: median {median:.2} ms, p95 {p95:.2} ms, max {max:.2} ms, fallbacks {fallbacks}/{plans}");
            let list = match solver {
                QpSolver::Riccati => &mut cases,
                QpSolver::Clarabel => &mut clarabel_cases,
            };
            list.push(format!(
                "{{\"solver\": \"{name}\", \"modes\": {n}, \"plans\": {plans}, \"median_ms\": {median:.3}, \"p95_ms\": {p95:.3}, \"max_ms\": {max:.3}, \"fallback_rate\": {:.4}, \"mean_scp_iterations\": {:.2}, \"mean_ipm_iterations\": {:.1}}}",
                fallbacks as f64 / plans as f64,
                scp as f64 / plans as f64,
                ipm as f64 / plans as f64
            ));
        }
    }
    let params = Params::default();
    println!(
        "{{\"benchmark\": \"plan\", \"horizon\": {}, \"step_s\": {}, \"threads\": 1, \"solver\": \"riccati\", \"cases\": [{}], \"clarabel_cases\": [{}]}}",
        params.horizon,
        params.step_s,
        cases.join(", "),
        clarabel_cases.join(", ")
    );
}
