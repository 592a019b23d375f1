//! The plan tree's interior-point method against Clarabel on the same problems: random tree QPs
//! (shared chain, branches, bounds, softened rows with costs up to 1e6) and the planner's own
//! first QPs; and the general form against the tree it comes from.

use crate::common;

use mmntp_plan::problem::solve_clarabel_to;
use mmntp_plan::tree_qp::{solve, IpmSettings, Node, Row, TreeQp};
use mmntp_plan::{first_qp, Params, PlannerKind, QpSolver};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A random tree: `shared` chained nodes, then `branches` chains of `len` nodes, slack costs
/// up to `10^max_log_cost`. Every row holds with room at the rollout of a random input
/// sequence, so the problem is feasible.
fn random_tree(seed: u64, shared: usize, branches: usize, len: usize, max_log_cost: f64) -> TreeQp {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let x0 = [
        0.0,
        rng.gen_range(10.0..30.0),
        0.0,
        rng.gen_range(-1.0..1.0),
        0.0,
        0.0,
    ];
    let mut parents = Vec::new();
    for k in 0..shared {
        parents.push(k.checked_sub(1));
    }
    for _ in 0..branches {
        for k in 0..len {
            parents.push(if k == 0 {
                shared.checked_sub(1)
            } else {
                Some(parents.len() - 1)
            });
        }
    }
    // A feasible reference: random inputs rolled out.
    let h = 0.2;
    let step = |x: &[f64; 6], u: &[f64; 2]| mmntp_plan::model::step(x, u, h);
    let u_ref: Vec<[f64; 2]> = parents
        .iter()
        .map(|_| [rng.gen_range(-2.0..2.0), rng.gen_range(-2.0..2.0)])
        .collect();
    let mut x_ref: Vec<[f64; 6]> = Vec::new();
    for (j, p) in parents.iter().enumerate() {
        let xp = p.map_or(x0, |q| x_ref[q]);
        x_ref.push(step(&xp, &u_ref[j]));
    }
    let nodes = parents
        .iter()
        .enumerate()
        .map(|(j, &parent)| {
            let mut qx = [0.0; 6];
            let mut lx = [0.0; 6];
            for c in 0..6 {
                if rng.gen_bool(0.7) {
                    qx[c] = rng.gen_range(0.0..10.0);
                    lx[c] = rng.gen_range(-50.0..50.0);
                }
            }
            let mut rows = Vec::new();
            for c in 0..2 {
                let mut u = [0.0; 2];
                u[c] = 1.0;
                rows.push(Row::input(u, u_ref[j][c] + rng.gen_range(0.1..3.0)));
                u[c] = -1.0;
                rows.push(Row::input(u, -u_ref[j][c] + rng.gen_range(0.1..3.0)));
            }
            let mut slack_cost = Vec::new();
            for _ in 0..rng.gen_range(0..4) {
                let mut x = [0.0; 6];
                for _ in 0..rng.gen_range(1..3) {
                    x[rng.gen_range(0..6)] = rng.gen_range(-1.0..1.0);
                }
                let value: f64 = (0..6).map(|c| x[c] * x_ref[j][c]).sum();
                if rng.gen_bool(0.5) {
                    rows.push(Row::state(x, None, value + rng.gen_range(0.01..2.0)));
                } else {
                    // Softened: the reference needs no slack, but the optimum may use some.
                    let k = slack_cost.len();
                    slack_cost.push(10f64.powf(rng.gen_range(0.0..max_log_cost)));
                    rows.push(Row::state([0.0; 6], Some((k, -1.0)), 0.0));
                    rows.push(Row::state(
                        x,
                        Some((k, -1.0)),
                        value - rng.gen_range(-1.0..2.0),
                    ));
                }
            }
            Node {
                parent,
                qx,
                lx,
                ru: [rng.gen_range(0.1..5.0), rng.gen_range(0.1..5.0)],
                lu: [rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0)],
                slack_cost,
                rows,
            }
        })
        .collect();
    TreeQp {
        step_s: h,
        x0,
        nodes,
        constant: rng.gen_range(-10.0..10.0),
    }
}

/// The interior-point method at its default tolerances against Clarabel run to 1e-12: the
/// objectives agree to `rel_obj` relative, and the inputs as closely as the objective pins them
/// (the cost is strongly convex in the inputs with modulus at least the smallest `ru`, so
/// `|du|^2 <= 2 |df| / ru_min`, with `df` widened by 1e-10 of the objective for rounding).
fn assert_agree(tree: &TreeQp, rel_obj: f64, what: &str) {
    let c = solve_clarabel_to(tree, 1e-12);
    let r = solve(tree, &IpmSettings::default());
    assert!(c.ok, "{what}: Clarabel {}", c.status);
    assert!(
        r.ok,
        "{what}: riccati {} after {} iterations",
        r.status, r.iterations
    );
    let df = (c.objective - r.objective).abs();
    let rel = df / c.objective.abs().max(1.0);
    assert!(
        rel <= rel_obj,
        "{what}: objective {} (riccati) vs {} (Clarabel), rel {rel:.2e}",
        r.objective,
        c.objective
    );
    let ru_min = tree
        .nodes
        .iter()
        .flat_map(|n| n.ru)
        .fold(f64::INFINITY, f64::min);
    let bound = (2.0 * (df + 1e-10 * c.objective.abs().max(1.0)) / ru_min).sqrt();
    assert_eq!(c.u.len(), r.u.len());
    for (j, (a, b)) in c.u.iter().zip(&r.u).enumerate() {
        for k in 0..2 {
            assert!(
                (a[k] - b[k]).abs() <= bound,
                "{what}: node {j} input {k}: riccati {} vs Clarabel {} (objectives {} and {})",
                b[k],
                a[k],
                r.objective,
                c.objective
            );
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]
    #[test]
    fn random_tree_qps_match_clarabel(
        seed in 0u64..1_000_000,
        shared in 1usize..4,
        branches in 1usize..5,
        len in 1usize..12,
    ) {
        let what = format!("seed {seed}, {shared} shared, {branches} x {len}");
        assert_agree(&random_tree(seed, shared, branches, len, 6.0), 1e-7, &what);
    }
}

#[test]
fn the_planners_qps_match_clarabel() {
    let mut params = Params::default();
    for kb in [1, 5] {
        params.shared_prefix = kb;
        for n in [1, 3, 6] {
            let mut scene = common::merge_scene(&params);
            let t = scene.target.as_mut().unwrap();
            t.modes = (0..n)
                .map(|i| {
                    let dv = if n == 1 {
                        0.0
                    } else {
                        -5.0 + 10.0 * i as f64 / (n - 1) as f64
                    };
                    common::cv_mode(1.0 / n as f64, -15.0, common::LANE, 27.0 + dv, 0.5, &params)
                })
                .collect();
            for kind in [
                PlannerKind::Ml,
                PlannerKind::Robust,
                PlannerKind::Contingency,
            ] {
                let tree = first_qp(&scene, &params, kind).unwrap();
                assert_agree(&tree, 1e-7, &format!("{kind:?}, N = {n}, K_b = {kb}"));
            }
        }
    }
}

#[test]
fn both_solvers_give_the_same_plans() {
    let params = Params::default();
    let mut clarabel = params.clone();
    clarabel.scp.solver = QpSolver::Clarabel;
    let scene = common::merge_scene(&params);
    for kind in [
        PlannerKind::Cv,
        PlannerKind::Ml,
        PlannerKind::Robust,
        PlannerKind::Contingency,
    ] {
        let a = mmntp_plan::plan(&scene, &params, kind).unwrap();
        let b = mmntp_plan::plan(&scene, &clarabel, kind).unwrap();
        assert_eq!(
            (a.fallback, &a.topology),
            (b.fallback, &b.topology),
            "{kind:?}"
        );
        assert_eq!(a.branches.len(), b.branches.len());
        for (x, y) in a.branches.iter().zip(&b.branches) {
            for (sa, sb) in x.states.iter().zip(&y.states) {
                assert!(
                    (sa[0] - sb[0]).abs() < 1e-3 && (sa[3] - sb[3]).abs() < 1e-3,
                    "{kind:?}: {sa:?} vs {sb:?}"
                );
            }
        }
    }
}

#[test]
fn the_general_form_is_the_tree() {
    let tree = random_tree(7, 2, 3, 6, 3.0);
    let qp = tree.to_sparse();
    // Any point obeying the dynamics: the general form's objective and equality rows agree with
    // the tree's cost and rollout.
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let u: Vec<[f64; 2]> = tree
        .nodes
        .iter()
        .map(|_| [rng.gen_range(-3.0..3.0), rng.gen_range(-3.0..3.0)])
        .collect();
    let mut x: Vec<[f64; 6]> = Vec::new();
    for (j, n) in tree.nodes.iter().enumerate() {
        let xp = n.parent.map_or(tree.x0, |q| x[q]);
        x.push(mmntp_plan::model::step(&xp, &u[j], tree.step_s));
    }
    let sig: Vec<Vec<f64>> = tree
        .nodes
        .iter()
        .map(|n| {
            n.slack_cost
                .iter()
                .map(|_| rng.gen_range(0.0..2.0))
                .collect()
        })
        .collect();
    let mut z = Vec::new();
    for j in 0..tree.nodes.len() {
        z.extend_from_slice(&u[j]);
        z.extend_from_slice(&x[j]);
        z.extend_from_slice(&sig[j]);
    }
    assert_eq!(z.len(), qp.n);
    let mut obj = qp.constant;
    for &(r, c, v) in &qp.p_triplets {
        assert_eq!(r, c, "the cost is diagonal");
        obj += 0.5 * v * z[r] * z[c];
    }
    obj += qp.q.iter().zip(&z).map(|(a, b)| a * b).sum::<f64>();
    let direct = tree.objective(&u, &x, &sig);
    assert!(
        (obj - direct).abs() <= 1e-9 * direct.abs().max(1.0),
        "{obj} vs {direct}"
    );
    let mut az = vec![0.0; qp.n_eq + qp.n_ineq];
    for &(r, c, v) in &qp.a_triplets {
        az[r] += v * z[c];
    }
    for (r, (v, b)) in az.iter().zip(&qp.b).take(qp.n_eq).enumerate() {
        assert!((v - b).abs() < 1e-9, "dynamics row {r}: {v} vs {b}");
    }
    let rows: Vec<f64> = tree
        .nodes
        .iter()
        .enumerate()
        .flat_map(|(j, n)| {
            let (u, x, sig) = (&u[j], &x[j], &sig[j]);
            n.rows.iter().map(move |r| {
                r.u[0] * u[0]
                    + r.u[1] * u[1]
                    + (0..6).map(|c| r.x[c] * x[c]).sum::<f64>()
                    + r.slack.map_or(0.0, |(k, c)| c * sig[k])
            })
        })
        .collect();
    assert_eq!(rows.len(), qp.n_ineq);
    for (i, v) in rows.iter().enumerate() {
        assert!((az[qp.n_eq + i] - v).abs() < 1e-9);
    }
}
