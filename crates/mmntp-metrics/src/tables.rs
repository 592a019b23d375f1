//! The paper's tables (Tables I-IV) and two the paper lacks, built from several
//! [`Evaluation`]s and rendered as aligned text or Markdown. Rendering returns `String`s.
//!
//! Columns are the horizons of the first evaluation; another evaluation without one of them
//! shows `-` there, as does any metric a model does not have (e.g. meanNLL for CV).

use serde::{Deserialize, Serialize};

use crate::evaluation::{
    Convention, Evaluation, CALIBRATED_1_SIGMA, CALIBRATED_2_SIGMA,
    CALIBRATED_MEDIAN_MAHALANOBIS_SQ,
};
use crate::results::COVERAGE_HORIZONS_S;
use crate::types::Manoeuvre;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TableRow {
    pub labels: Vec<String>,
    pub values: Vec<Option<f64>>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Table {
    /// A stable identifier, e.g. `table_i_cumulative`.
    pub id: String,
    pub title: String,
    pub label_columns: Vec<String>,
    pub value_columns: Vec<String>,
    pub rows: Vec<TableRow>,
    /// Digits after the decimal point when rendered.
    pub decimals: usize,
    pub notes: Vec<String>,
}

const MISSING: &str = "-";

/// Fixed decimals, without the "-0.00" a tiny negative value would otherwise print.
fn format_fixed(v: f64, decimals: usize) -> String {
    let s = format!("{v:.decimals$}");
    match s.strip_prefix('-') {
        Some(rest) if rest.chars().all(|c| c == '0' || c == '.') => rest.to_string(),
        _ => s,
    }
}

impl Table {
    fn cells(&self) -> (Vec<String>, Vec<Vec<String>>) {
        let header = self
            .label_columns
            .iter()
            .chain(&self.value_columns)
            .cloned()
            .collect();
        let body = self
            .rows
            .iter()
            .map(|r| {
                let mut cells = r.labels.clone();
                cells.extend(r.values.iter().map(|v| match v {
                    Some(v) if v.is_finite() => format_fixed(*v, self.decimals),
                    Some(v) => v.to_string(),
                    None => MISSING.to_string(),
                }));
                cells
            })
            .collect();
        (header, body)
    }

    /// Fixed-width text: labels left-aligned, numbers right-aligned.
    pub fn render_text(&self) -> String {
        let (header, body) = self.cells();
        let mut widths: Vec<usize> = header.iter().map(|h| h.chars().count()).collect();
        for row in &body {
            for (w, c) in widths.iter_mut().zip(row) {
                *w = (*w).max(c.chars().count());
            }
        }
        let n_labels = self.label_columns.len();
        let line = |cells: &[String]| -> String {
            let parts: Vec<String> = cells
                .iter()
                .zip(&widths)
                .enumerate()
                .map(|(i, (c, &w))| {
                    if i < n_labels {
                        format!("{c:<w$}")
                    } else {
                        format!("{c:>w$}")
                    }
                })
                .collect();
            parts.join("  ").trim_end().to_string()
        };
        let total: usize = widths.iter().sum::<usize>() + 2 * widths.len().saturating_sub(1);
        let mut out = format!("{}\n{}\n", self.title, line(&header));
        out.push_str(&"-".repeat(total));
        out.push('\n');
        for row in &body {
            out.push_str(&line(row));
            out.push('\n');
        }
        for note in &self.notes {
            out.push_str(&format!("Note: {note}\n"));
        }
        out
    }

    pub fn render_markdown(&self) -> String {
        let (header, body) = self.cells();
        let n_labels = self.label_columns.len();
        let mut out = format!("### {}\n\n| {} |\n|", self.title, header.join(" | "));
        for i in 0..header.len() {
            out.push_str(if i < n_labels { "---|" } else { "---:|" });
        }
        out.push('\n');
        for row in &body {
            out.push_str(&format!("| {} |\n", row.join(" | ")));
        }
        if !self.notes.is_empty() {
            out.push('\n');
            for note in &self.notes {
                out.push_str(&format!("*{note}*\n"));
            }
        }
        out
    }
}

fn horizons(evaluations: &[Evaluation]) -> Vec<f64> {
    evaluations
        .first()
        .map(|e| e.horizons_s().to_vec())
        .unwrap_or_default()
}

/// `values` (aligned with `e`'s horizons) re-aligned to the table's `columns`.
fn align(e: &Evaluation, values: Option<&[f64]>, columns: &[f64], scale: f64) -> Vec<Option<f64>> {
    columns
        .iter()
        .map(|&h| {
            let j = e.horizon_index(h)?;
            values.and_then(|v| v.get(j)).map(|v| v * scale)
        })
        .collect()
}

fn max_modes(evaluations: &[Evaluation]) -> usize {
    evaluations.iter().map(|e| e.n_modes).max().unwrap_or(0)
}

fn value_at_last(e: &Evaluation, values: Option<&[f64]>, last_h: f64, scale: f64) -> Option<f64> {
    align(e, values, &[last_h], scale)[0]
}

/// Table I: minRMSE-K (m) per K and horizon, one row per model having at least K modes
/// (CV and each trained model), in the order given.
pub fn min_rmse_table(evaluations: &[Evaluation], convention: Convention) -> Table {
    let columns = horizons(evaluations);
    let mut rows = Vec::new();
    for k in 1..=max_modes(evaluations) {
        for e in evaluations.iter().filter(|e| e.n_modes >= k) {
            rows.push(TableRow {
                labels: vec![k.to_string(), e.model.clone()],
                values: align(e, e.min_rmse(convention, k), &columns, 1.0),
            });
        }
    }
    Table {
        id: format!("table_i_{}", convention.name()),
        title: format!("Table I: minRMSE-K (m), {}", convention.description()),
        label_columns: vec!["K".into(), "Model".into()],
        value_columns: columns
            .iter()
            .map(|&h| convention.horizon_heading(h))
            .collect(),
        rows,
        decimals: 2,
        notes: vec![],
    }
}

/// Table II: maxACC-K (%) for K = 1..N, one row per model with manoeuvre predictions.
/// `balanced` says whether the evaluations were run on a manoeuvre-balanced test set, as
/// the paper's are; the table notes it when not.
pub fn max_acc_table(evaluations: &[Evaluation], balanced: bool) -> Table {
    let with_acc: Vec<_> = evaluations.iter().filter(|e| e.max_acc.is_some()).collect();
    let n = with_acc.iter().map(|e| e.n_modes).max().unwrap_or(0);
    let rows = with_acc
        .iter()
        .map(|e| TableRow {
            labels: vec![e.model.clone()],
            values: (1..=n).map(|k| e.max_acc_k(k).map(|a| 100.0 * a)).collect(),
        })
        .collect();
    let notes = if balanced {
        vec!["evaluated on a test set balanced by manoeuvre".into()]
    } else {
        vec!["test set NOT balanced by manoeuvre: lane keeping dominates these accuracies".into()]
    };
    Table {
        id: "table_ii".into(),
        title:
            "Table II: maxACC-K (%), best manoeuvre-vector accuracy among the K most probable modes"
                .into(),
        label_columns: vec!["Model".into()],
        value_columns: (1..=n).map(|k| format!("K={k}")).collect(),
        rows,
        decimals: 2,
        notes,
    }
}

/// Table III: the ablation over N. minRMSE-K rows for every K that is some model's N (for
/// each model with at least K modes), then meanNLL (over all modes) for every model that has
/// covariances.
pub fn ablation_table(evaluations: &[Evaluation], convention: Convention) -> Table {
    let columns = horizons(evaluations);
    let mut ks: Vec<usize> = evaluations.iter().map(|e| e.n_modes).collect();
    ks.sort_unstable();
    ks.dedup();
    let mut rows = Vec::new();
    for &k in &ks {
        for e in evaluations.iter().filter(|e| e.n_modes >= k) {
            rows.push(TableRow {
                labels: vec![
                    format!("minRMSE-{k}"),
                    e.n_modes.to_string(),
                    e.model.clone(),
                ],
                values: align(e, e.min_rmse(convention, k), &columns, 1.0),
            });
        }
    }
    for e in evaluations.iter().filter(|e| e.mean_nll.is_some()) {
        rows.push(TableRow {
            labels: vec!["meanNLL".into(), e.n_modes.to_string(), e.model.clone()],
            values: align(e, e.mean_nll.as_deref(), &columns, 1.0),
        });
    }
    Table {
        id: format!("table_iii_{}", convention.name()),
        title: format!(
            "Table III: ablation over the number of modes N (minRMSE-K in m, {}; meanNLL in nats over all modes)",
            convention.name()
        ),
        label_columns: vec!["Metric".into(), "N".into(), "Model".into()],
        value_columns: columns.iter().map(|&h| convention.horizon_heading(h)).collect(),
        rows,
        decimals: 2,
        notes: vec![],
    }
}

/// Table IV: MMP vs MTP training at the last horizon: minRMSE-1..3 (m), div_2, div_3, and
/// CollisionRate and OffroadRate (% of the modes each evaluation's
/// [`EvalConfig::plausibility_modes`](crate::EvalConfig) counts, the top 3 by default, over
/// every step up to that horizon).
pub fn mode_comparison_table(evaluations: &[Evaluation], convention: Convention) -> Table {
    let last_h = horizons(evaluations).last().copied().unwrap_or(0.0);
    let rows = evaluations
        .iter()
        .map(|e| {
            let mut values: Vec<Option<f64>> = (1..=3)
                .map(|k| value_at_last(e, e.min_rmse(convention, k), last_h, 1.0))
                .collect();
            values.extend((2..=3).map(|k| value_at_last(e, e.div_k(k), last_h, 1.0)));
            values.push(value_at_last(e, e.collision_rate.as_deref(), last_h, 100.0));
            values.push(value_at_last(e, e.offroad_rate.as_deref(), last_h, 100.0));
            TableRow {
                labels: vec![e.model.clone()],
                values,
            }
        })
        .collect();
    Table {
        id: format!("table_iv_{}", convention.name()),
        title: format!(
            "Table IV: accuracy, diversity and plausibility at {last_h} s (minRMSE {})",
            convention.name()
        ),
        label_columns: vec!["Model".into()],
        value_columns: vec![
            "minRMSE-1".into(),
            "minRMSE-2".into(),
            "minRMSE-3".into(),
            "div_2".into(),
            "div_3".into(),
            "CollisionRate (%)".into(),
            "OffroadRate (%)".into(),
        ],
        rows,
        decimals: 2,
        notes: evaluations
            .first()
            .map(|e| {
                format!(
                    "CollisionRate and OffroadRate: share of {} of every sample that collide \
                     or leave the road at some step up to {last_h} s",
                    e.config.plausibility_modes.describe()
                )
            })
            .into_iter()
            .collect(),
    }
}

/// minRMSE-K (m) per manoeuvre class of the samples (the first lane change in the future,
/// else LK), which the paper does not give. One row per model with true labels and class.
pub fn per_manoeuvre_table(evaluations: &[Evaluation], convention: Convention, k: usize) -> Table {
    let columns = horizons(evaluations);
    let mut rows = Vec::new();
    for e in evaluations.iter().filter(|e| e.n_modes >= k) {
        for class in e.per_manoeuvre.iter().flatten() {
            let values = class
                .displacement
                .as_ref()
                .and_then(|d| d.min_rmse(convention, k));
            rows.push(TableRow {
                labels: vec![
                    e.model.clone(),
                    class.class.short_name().into(),
                    class.n_samples.to_string(),
                ],
                values: align(e, values, &columns, 1.0),
            });
        }
    }
    Table {
        id: format!("per_manoeuvre_k{k}_{}", convention.name()),
        title: format!(
            "minRMSE-{k} (m) by manoeuvre class of the sample, {}",
            convention.description()
        ),
        label_columns: vec!["Model".into(), "Class".into(), "n".into()],
        value_columns: columns
            .iter()
            .map(|&h| convention.horizon_heading(h))
            .collect(),
        rows,
        decimals: 2,
        notes: vec![format!(
            "class = the first lane change in the sample's future ({}, {}), else {}",
            Manoeuvre::RightLaneChange.short_name(),
            Manoeuvre::LeftLaneChange.short_name(),
            Manoeuvre::LaneKeep.short_name()
        )],
    }
}

/// minADE-K and minFDE-K (m) and the miss rate (%, minFDE above the threshold) for every K.
pub fn displacement_table(evaluations: &[Evaluation]) -> Table {
    let columns = horizons(evaluations);
    let mut rows = Vec::new();
    type Pick = fn(&Evaluation, usize) -> &[f64];
    let metrics: [(&str, Pick, f64); 3] = [
        ("minADE", |e, i| &e.displacement.min_ade[i], 1.0),
        ("minFDE", |e, i| &e.displacement.min_fde[i], 1.0),
        ("MissRate (%)", |e, i| &e.displacement.miss_rate[i], 100.0),
    ];
    for (name, pick, scale) in metrics {
        for k in 1..=max_modes(evaluations) {
            for e in evaluations.iter().filter(|e| e.n_modes >= k) {
                rows.push(TableRow {
                    labels: vec![name.into(), k.to_string(), e.model.clone()],
                    values: align(e, Some(pick(e, k - 1)), &columns, scale),
                });
            }
        }
    }
    let thresholds: Vec<String> = evaluations
        .first()
        .map(|e| vec![format!("miss = minFDE > {} m", e.config.miss_threshold_m)])
        .unwrap_or_default();
    Table {
        id: "displacement".into(),
        title: "minADE-K, minFDE-K (m) and miss rate (%) up to / at each horizon".into(),
        label_columns: vec!["Metric".into(), "K".into(), "Model".into()],
        value_columns: columns.iter().map(|&h| format!("{h} s")).collect(),
        rows,
        decimals: 2,
        notes: thresholds,
    }
}

/// Coverage (calibration): for every model with covariances, the share (%) of true
/// positions inside the most probable mode's 1-sigma and 2-sigma ellipses and the median
/// squared Mahalanobis distance at 1, 3 and 5 s (those evaluated), beside meanNLL.
pub fn coverage_table(evaluations: &[Evaluation]) -> Table {
    let all = horizons(evaluations);
    let mut columns: Vec<f64> = COVERAGE_HORIZONS_S
        .iter()
        .copied()
        .filter(|h| all.iter().any(|a| (a - h).abs() < 1e-9))
        .collect();
    if columns.is_empty() {
        columns = all;
    }
    let mut rows = Vec::new();
    for e in evaluations.iter().filter(|e| e.coverage.is_some()) {
        let c = e.coverage.as_ref().expect("filtered");
        let metrics: [(&str, Option<&[f64]>, f64); 4] = [
            ("in 1-sigma (%)", Some(&c.within_1_sigma), 100.0),
            ("in 2-sigma (%)", Some(&c.within_2_sigma), 100.0),
            ("median d^2", Some(&c.median_mahalanobis_sq), 1.0),
            ("meanNLL (nats)", e.mean_nll.as_deref(), 1.0),
        ];
        for (name, values, scale) in metrics {
            rows.push(TableRow {
                labels: vec![e.model.clone(), name.into()],
                values: align(e, values, &columns, scale),
            });
        }
    }
    Table {
        id: "coverage".into(),
        title: "Coverage (calibration) of the most probable mode at each horizon".into(),
        label_columns: vec!["Model".into(), "Metric".into()],
        value_columns: columns.iter().map(|&h| format!("@ {h} s")).collect(),
        rows,
        decimals: 2,
        notes: vec![
            format!(
                "share of true positions at the horizon step inside the top mode's 1-sigma \
                 (d^2 <= 1) and 2-sigma (d^2 <= 4) ellipses, d = Mahalanobis distance; a \
                 calibrated Gaussian gives {:.1} % and {:.1} %, median d^2 {:.2}",
                100.0 * CALIBRATED_1_SIGMA,
                100.0 * CALIBRATED_2_SIGMA,
                CALIBRATED_MEDIAN_MAHALANOBIS_SQ
            ),
            "meanNLL: the mixture over all modes, mean over the steps up to the horizon".into(),
        ],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixed_formatting_drops_the_sign_of_a_rounded_zero() {
        assert_eq!(format_fixed(-0.001, 2), "0.00");
        assert_eq!(format_fixed(-0.006, 2), "-0.01");
        assert_eq!(format_fixed(1.005, 1), "1.0");
    }

    #[test]
    fn text_columns_are_aligned() {
        let t = Table {
            id: "t".into(),
            title: "T".into(),
            label_columns: vec!["Model".into()],
            value_columns: vec!["x".into(), "long heading".into()],
            rows: vec![
                TableRow {
                    labels: vec!["a".into()],
                    values: vec![Some(1.0), None],
                },
                TableRow {
                    labels: vec!["longer-name".into()],
                    values: vec![Some(-12.345), Some(0.5)],
                },
            ],
            decimals: 2,
            notes: vec!["n".into()],
        };
        let text = t.render_text();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "T");
        // Column widths: labels 11 ("longer-name"), x 6 ("-12.35"), long heading 12.
        let sp = |n| " ".repeat(n);
        assert_eq!(lines[1], format!("Model{}x  long heading", sp(6 + 2 + 5)));
        assert_eq!(lines[2], "-".repeat(11 + 2 + 6 + 2 + 12));
        assert_eq!(lines[3], format!("a{}1.00{}-", sp(10 + 2 + 2), sp(2 + 11)));
        assert_eq!(lines[4], format!("longer-name  -12.35{}0.50", sp(2 + 8)));
        assert_eq!(lines[5], "Note: n");
        let md = t.render_markdown();
        assert!(md.contains("| Model | x | long heading |\n|---|---:|---:|\n| a | 1.00 | - |\n"));
    }
}
