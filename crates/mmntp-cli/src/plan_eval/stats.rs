//! Per-planner summaries of the episodes, bootstrap 95 % intervals over episodes, the paired
//! differences against `contingency`, and the table and `results.json` rows.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{json, Value};

use super::episode::EpisodeOutcome;

/// Bootstrap resamples of the episodes.
const RESAMPLES: usize = 2000;

/// The mean of `values` and its percentile-bootstrap 95 % interval (resampling episodes with
/// the seeded `rng`; `None` values are left out).
pub fn mean_ci(values: &[Option<f64>], seed: u64) -> Option<(f64, f64, f64)> {
    let v: Vec<f64> = values.iter().flatten().copied().collect();
    if v.is_empty() {
        return None;
    }
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut means: Vec<f64> = (0..RESAMPLES)
        .map(|_| {
            (0..v.len())
                .map(|_| v[rng.gen_range(0..v.len())])
                .sum::<f64>()
                / v.len() as f64
        })
        .collect();
    means.sort_by(f64::total_cmp);
    let at = |q: f64| means[((RESAMPLES - 1) as f64 * q).round() as usize];
    Some((mean, at(0.025), at(0.975)))
}

/// The median of the finite values.
pub fn median(values: &[f64]) -> Option<f64> {
    percentile(values, 0.5)
}

pub fn percentile(values: &[f64], q: f64) -> Option<f64> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(v[((v.len() - 1) as f64 * q).round() as usize])
}

/// One metric's per-episode values for a planner.
pub struct Metric {
    pub name: &'static str,
    pub unit: &'static str,
    /// Scale for the table (100 for a share shown in %).
    pub scale: f64,
    pub of: fn(&EpisodeOutcome) -> Option<f64>,
}

fn flag(b: bool) -> Option<f64> {
    Some(if b { 1.0 } else { 0.0 })
}

/// The metrics with bootstrap intervals, in table order.
pub const METRICS: [Metric; 9] = [
    Metric {
        name: "collision_rate",
        unit: "%",
        scale: 100.0,
        of: |o| flag(o.collision),
    },
    Metric {
        name: "at_fault_collision_rate",
        unit: "%",
        scale: 100.0,
        of: |o| flag(o.at_fault),
    },
    Metric {
        name: "success_rate",
        unit: "%",
        scale: 100.0,
        of: |o| flag(o.success),
    },
    Metric {
        name: "time_to_merge",
        unit: "s",
        scale: 1.0,
        of: |o| o.time_to_merge,
    },
    Metric {
        name: "progress_vs_human",
        unit: "ratio",
        scale: 1.0,
        of: |o| {
            o.human_progress
                .filter(|h| *h > 1.0)
                .map(|h| o.progress / h)
        },
    },
    Metric {
        name: "min_target_gap",
        unit: "m",
        scale: 1.0,
        of: |o| o.min_target_gap.is_finite().then_some(o.min_target_gap),
    },
    Metric {
        name: "max_abs_jerk",
        unit: "m/s^3",
        scale: 1.0,
        of: |o| Some(o.max_abs_jerk),
    },
    Metric {
        name: "comfortable_share",
        unit: "%",
        scale: 100.0,
        of: |o| Some(o.comfortable_share),
    },
    Metric {
        name: "input_change",
        unit: "m/s^3",
        scale: 1.0,
        of: |o| Some(o.input_change),
    },
];

/// The paired difference `planner - reference` of a metric over the episodes both have, with
/// its bootstrap interval.
pub fn paired(
    a: &[EpisodeOutcome],
    b: &[EpisodeOutcome],
    m: &Metric,
    seed: u64,
) -> Option<(f64, f64, f64)> {
    let d: Vec<Option<f64>> = a
        .iter()
        .zip(b)
        .map(|(x, y)| Some((m.of)(x)? - (m.of)(y)?))
        .collect();
    mean_ci(&d, seed)
}

/// Rows of `results.json` and lines of `tables.txt` for one set.
pub fn report(
    set: &str,
    protocol: &str,
    predictor: &str,
    planners: &[(String, Vec<EpisodeOutcome>)],
) -> (Vec<Value>, String) {
    let mut rows = Vec::new();
    let mut text = String::new();
    let n = planners.first().map_or(0, |p| p.1.len());
    text.push_str(&format!(
        "Planning on {set}, predictor {predictor}: {n} episodes, {protocol}; mean [bootstrap 95 % interval]\n"
    ));
    let header = [
        "planner",
        "collisions %",
        "at fault %",
        "success %",
        "merge s",
        "progress",
        "min gap m",
        "max jerk",
        "comfort %",
        "du0",
        "solve ms p50/p95/max",
        "loop ms p50",
        "fallback %",
    ];
    let mut table: Vec<Vec<String>> = vec![header.iter().map(|s| s.to_string()).collect()];
    for (name, outcomes) in planners {
        let mut line = vec![name.clone()];
        for (i, m) in METRICS.iter().enumerate() {
            let values: Vec<Option<f64>> = outcomes.iter().map(m.of).collect();
            let ci = mean_ci(&values, 17 + i as u64);
            if let Some((mean, lo, hi)) = ci {
                rows.push(json!({
                    "table": "Planning", "set": set, "predictor": predictor, "planner": name,
                    "metric": m.name, "value": mean * m.scale, "ci95": [lo * m.scale, hi * m.scale],
                    "unit": m.unit, "episodes": values.iter().flatten().count(),
                }));
            }
            line.push(match ci {
                Some((mean, lo, hi)) => {
                    let d = if m.scale == 100.0 { 1 } else { 2 };
                    format!(
                        "{:.d$} [{:.d$}, {:.d$}]",
                        mean * m.scale,
                        lo * m.scale,
                        hi * m.scale
                    )
                }
                None => "-".into(),
            });
        }
        let times: Vec<f64> = outcomes
            .iter()
            .flat_map(|o| o.solve_ms.iter().copied())
            .collect();
        let (p50, p95, max) = (
            median(&times).unwrap_or(f64::NAN),
            percentile(&times, 0.95).unwrap_or(f64::NAN),
            percentile(&times, 1.0).unwrap_or(f64::NAN),
        );
        let loops: Vec<f64> = outcomes
            .iter()
            .flat_map(|o| o.loop_ms.iter().copied())
            .collect();
        let plans: usize = outcomes.iter().map(|o| o.plans).sum();
        let fallbacks: usize = outcomes.iter().map(|o| o.fallbacks).sum();
        let fallback_rate = 100.0 * fallbacks as f64 / plans.max(1) as f64;
        for (metric, value, unit) in [
            ("solve_time_median", p50, "ms"),
            ("solve_time_p95", p95, "ms"),
            ("solve_time_max", max, "ms"),
            (
                "predict_and_plan_median",
                median(&loops).unwrap_or(f64::NAN),
                "ms",
            ),
            (
                "predict_and_plan_p95",
                percentile(&loops, 0.95).unwrap_or(f64::NAN),
                "ms",
            ),
            ("fallback_rate", fallback_rate, "%"),
        ] {
            rows.push(json!({
                "table": "Planning", "set": set, "predictor": predictor, "planner": name,
                "metric": metric, "value": value, "unit": unit, "plans": plans,
            }));
        }
        line.push(format!("{p50:.1}/{p95:.1}/{max:.1}"));
        line.push(format!("{:.1}", median(&loops).unwrap_or(f64::NAN)));
        line.push(format!("{fallback_rate:.1}"));
        table.push(line);
    }
    text.push_str(&render(&table));
    // Paired against contingency, the paper's planner.
    if let Some((_, reference)) = planners.iter().find(|(n, _)| n == "contingency") {
        let mut lines = Vec::new();
        for (name, outcomes) in planners.iter().filter(|(n, _)| n != "contingency") {
            let mut parts = Vec::new();
            for (i, m) in METRICS.iter().enumerate().filter(|(_, m)| {
                matches!(
                    m.name,
                    "collision_rate" | "success_rate" | "progress_vs_human"
                )
            }) {
                if let Some((d, lo, hi)) = paired(reference, outcomes, m, 101 + i as u64) {
                    rows.push(json!({
                        "table": "Planning (paired)", "set": set, "predictor": predictor,
                        "planner": "contingency", "against": name, "metric": m.name,
                        "value": d * m.scale, "ci95": [lo * m.scale, hi * m.scale], "unit": m.unit,
                    }));
                    parts.push(format!(
                        "{} {:+.2} [{:+.2}, {:+.2}]",
                        m.name,
                        d * m.scale,
                        lo * m.scale,
                        hi * m.scale
                    ));
                }
            }
            lines.push(format!("  contingency - {name}: {}", parts.join(", ")));
        }
        text.push_str("Paired differences over the same episodes (contingency minus the other):\n");
        for l in lines {
            text.push_str(&l);
            text.push('\n');
        }
    }
    (rows, text)
}

fn render(table: &[Vec<String>]) -> String {
    let cols = table[0].len();
    let widths: Vec<usize> = (0..cols)
        .map(|c| {
            table
                .iter()
                .map(|r| r[c].chars().count())
                .max()
                .unwrap_or(0)
        })
        .collect();
    let mut out = String::new();
    for (i, r) in table.iter().enumerate() {
        let cells: Vec<String> = r
            .iter()
            .enumerate()
            .map(|(c, s)| format!("{s:<w$}", w = widths[c]))
            .collect();
        out.push_str(cells.join("  ").trim_end());
        out.push('\n');
        if i == 0 {
            out.push_str(&"-".repeat(widths.iter().sum::<usize>() + 2 * (cols - 1)));
            out.push('\n');
        }
    }
    out
}
