//! Plans the two-lane merge used by the tests and prints the tree: `cargo run --release -p mmntp-plan --example merge`.
#[path = "../tests/plan/common/mod.rs"]
mod common;

use mmntp_plan::{plan, Params, PlannerKind};

fn main() {
    let params = Params::default();
    let scene = common::merge_scene(&params);
    for kind in [
        PlannerKind::Cv,
        PlannerKind::Ml,
        PlannerKind::Robust,
        PlannerKind::Contingency,
    ] {
        let p = plan(&scene, &params, kind).expect("valid scene");
        println!(
            "{:12} topology {:7} fallback {} cost {:10.1} u0 [{:+.3}, {:+.3}] scp {} ipm {} time {:.2} ms",
            kind.name(),
            p.topology,
            p.fallback,
            p.cost,
            p.executed_input[0],
            p.executed_input[1],
            p.scp_iterations,
            p.solver_iterations,
            p.solve_time_ms.unwrap_or(f64::NAN)
        );
        for b in &p.branches {
            let x = b.states[24];
            println!(
                "    p {:.2} mode {:?}: s(5 s) {:6.1} v {:5.1} d {:5.2}",
                b.probability, b.mode, x[0], x[1], x[3]
            );
        }
    }
}
