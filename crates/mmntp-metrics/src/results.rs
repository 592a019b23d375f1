//! The long-table form of every number: one [`ResultRow`] per metric, model, K, convention
//! and manoeuvre class, serialised as `{"rows": [...]}` (the CLI's `results.json`).
//!
//! ```json
//! {"rows": [{"table": "minRMSE", "convention": "cumulative", "model": "MMnTP-N6", "K": 1,
//!            "N": 6, "horizon_s": [1, 2, 3, 4, 5], "value": [0.19, 0.38, 0.62, 0.95, 1.39],
//!            "unit": "m", "n_samples": 1000}]}
//! ```
//!
//! `table` names the metric (`minRMSE`, `minADE`, `minFDE`, `MissRate`, `meanNLL`, `maxACC`,
//! `div`, `CollisionRate`, `OffroadRate`, `Coverage`, `medianMahalanobisSq`). Rates and
//! accuracies are in percent, as in the tables. `Coverage` rows (one per `sigma`, 1 or 2)
//! give the share of true positions inside the most probable mode's `sigma`-ellipse at the
//! horizons 1, 3 and 5 s (those evaluated), `medianMahalanobisSq` the median squared
//! Mahalanobis distance there (see [`Coverage`](crate::Coverage)). Absent keys: `convention`
//! (metrics with one convention), `K` (metrics over a fixed set of modes: meanNLL over all N,
//! CollisionRate and OffroadRate over the configured ones), `sigma` (all but Coverage), `manoeuvre` (rows over all samples),
//! `test_set` (rows on the test set as given; `"balanced"` marks maxACC on the
//! manoeuvre-balanced set). `split` names the set a row was computed on (`"test"`, `"val"`
//! for Table III's rows on the validation split, or what the caller scored, e.g.
//! `"recordings"`); it is absent only in files written before it existed. A non-finite value
//! is written as `null` and read back as NaN.

use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::evaluation::{Convention, DisplacementMetrics, Evaluation};
use crate::types::Manoeuvre;

pub const MIN_RMSE: &str = "minRMSE";
pub const MIN_ADE: &str = "minADE";
pub const MIN_FDE: &str = "minFDE";
pub const MISS_RATE: &str = "MissRate";
pub const MEAN_NLL: &str = "meanNLL";
pub const MAX_ACC: &str = "maxACC";
pub const DIV: &str = "div";
pub const COLLISION_RATE: &str = "CollisionRate";
pub const OFFROAD_RATE: &str = "OffroadRate";
pub const COVERAGE: &str = "Coverage";
pub const MEDIAN_MAHALANOBIS_SQ: &str = "medianMahalanobisSq";

/// The horizons (s) of the Coverage rows, where evaluated.
pub const COVERAGE_HORIZONS_S: [f64; 3] = [1.0, 3.0, 5.0];

/// The test-set tag of rows computed on a manoeuvre-balanced set.
pub const BALANCED: &str = "balanced";

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResultRow {
    /// The metric's name (kept under the key `table` for the `results.json` schema).
    pub table: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub convention: Option<Convention>,
    pub model: String,
    #[serde(rename = "K", default, skip_serializing_if = "Option::is_none")]
    pub k: Option<usize>,
    /// The model's number of modes.
    #[serde(rename = "N")]
    pub n_modes: usize,
    /// The ellipse of a `Coverage` row: 1 or 2 standard deviations.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma: Option<u32>,
    pub horizon_s: Vec<f64>,
    #[serde(with = "nullable_f64s")]
    pub value: Vec<f64>,
    pub unit: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub manoeuvre: Option<Manoeuvre>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub test_set: Option<String>,
    /// The split (or evaluation set) the row comes from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub split: Option<String>,
    pub n_samples: usize,
}

mod nullable_f64s {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(values: &[f64], s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(values.iter().map(|v| v.is_finite().then_some(*v)))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
        let values: Vec<Option<f64>> = Vec::deserialize(d)?;
        Ok(values.into_iter().map(|v| v.unwrap_or(f64::NAN)).collect())
    }
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Results {
    pub rows: Vec<ResultRow>,
}

fn percent(values: &[f64]) -> Vec<f64> {
    values.iter().map(|v| 100.0 * v).collect()
}

impl Results {
    /// Every number of every evaluation (all on the test set as given).
    pub fn from_evaluations(evaluations: &[Evaluation]) -> Self {
        Self {
            rows: evaluations.iter().flat_map(rows_of).collect(),
        }
    }

    /// Every number of every evaluation, each row tagged with `split`.
    pub fn from_evaluations_on(evaluations: &[Evaluation], split: &str) -> Self {
        let mut results = Self::from_evaluations(evaluations);
        results.tag_split(split);
        results
    }

    /// Sets `split` on every row that has none.
    pub fn tag_split(&mut self, split: &str) {
        for row in &mut self.rows {
            row.split.get_or_insert_with(|| split.to_string());
        }
    }

    /// Adds Table III's rows (minRMSE-K in both conventions and meanNLL, over all samples)
    /// of evaluations on another split, tagged with that `split` (e.g. `"val"`).
    pub fn add_ablation(&mut self, ablation: &[Evaluation], split: &str) {
        for e in ablation {
            self.rows.extend(
                rows_of(e)
                    .into_iter()
                    .filter(|r| {
                        (r.table == MIN_RMSE || r.table == MEAN_NLL) && r.manoeuvre.is_none()
                    })
                    .map(|r| ResultRow {
                        split: Some(split.into()),
                        ..r
                    }),
            );
        }
    }

    /// Adds the maxACC rows of evaluations on a manoeuvre-balanced set, tagged `balanced`.
    pub fn add_balanced(&mut self, balanced: &[Evaluation]) {
        for e in balanced {
            self.rows.extend(
                rows_of(e)
                    .into_iter()
                    .filter(|r| r.table == MAX_ACC)
                    .map(|r| ResultRow {
                        test_set: Some(BALANCED.into()),
                        ..r
                    }),
            );
        }
    }

    pub fn to_json(&self) -> Result<String> {
        Ok(serde_json::to_string_pretty(self)?)
    }

    pub fn from_json(json: &str) -> Result<Self> {
        Ok(serde_json::from_str(json)?)
    }

    /// The split of the first row: the set the report scored (Table III's rows on another
    /// split come after it).
    fn main_split(&self) -> Option<&str> {
        self.rows.first().and_then(|r| r.split.as_deref())
    }

    /// The row of `table` (metric) for `model` and `k` over all samples of the main set (the
    /// first row's split, see [`Results::find_in`]), and `convention` where the metric has one.
    pub fn find(
        &self,
        table: &str,
        model: &str,
        k: Option<usize>,
        convention: Option<Convention>,
    ) -> Option<&ResultRow> {
        self.find_in(self.main_split(), table, model, k, convention)
    }

    /// [`Results::find`] among the rows of `split` (`None`: rows without a split).
    pub fn find_in(
        &self,
        split: Option<&str>,
        table: &str,
        model: &str,
        k: Option<usize>,
        convention: Option<Convention>,
    ) -> Option<&ResultRow> {
        self.rows.iter().find(|r| {
            r.table == table
                && r.model == model
                && r.k == k
                && r.convention == convention
                && r.manoeuvre.is_none()
                && r.test_set.is_none()
                && r.split.as_deref() == split
        })
    }
}

impl Results {
    /// The `Coverage` row of `model` for the `sigma`-ellipse (1 or 2).
    pub fn find_coverage(&self, model: &str, sigma: u32) -> Option<&ResultRow> {
        self.rows.iter().find(|r| {
            r.table == COVERAGE
                && r.model == model
                && r.sigma == Some(sigma)
                && r.test_set.is_none()
                && r.split.as_deref() == self.main_split()
        })
    }
}

struct RowMaker<'a> {
    e: &'a Evaluation,
}

impl RowMaker<'_> {
    fn row(
        &self,
        table: &str,
        convention: Option<Convention>,
        k: Option<usize>,
        value: Vec<f64>,
        unit: &str,
    ) -> ResultRow {
        ResultRow {
            table: table.into(),
            convention,
            model: self.e.model.clone(),
            k,
            n_modes: self.e.n_modes,
            sigma: None,
            horizon_s: self.e.horizons_s().to_vec(),
            value,
            unit: unit.into(),
            manoeuvre: None,
            test_set: None,
            split: None,
            n_samples: self.e.n_samples,
        }
    }

    fn displacement(&self, d: &DisplacementMetrics, out: &mut Vec<ResultRow>) {
        for convention in Convention::ALL {
            for k in 1..=self.e.n_modes {
                let v = d.min_rmse(convention, k).unwrap_or_default().to_vec();
                out.push(self.row(MIN_RMSE, Some(convention), Some(k), v, "m"));
            }
        }
    }
}

fn rows_of(e: &Evaluation) -> Vec<ResultRow> {
    let maker = RowMaker { e };
    let mut rows = Vec::new();
    let d = &e.displacement;
    maker.displacement(d, &mut rows);
    for k in 1..=e.n_modes {
        rows.push(maker.row(MIN_ADE, None, Some(k), d.min_ade[k - 1].clone(), "m"));
        rows.push(maker.row(MIN_FDE, None, Some(k), d.min_fde[k - 1].clone(), "m"));
        rows.push(maker.row(MISS_RATE, None, Some(k), percent(&d.miss_rate[k - 1]), "%"));
    }
    if let Some(nll) = &e.mean_nll {
        rows.push(maker.row(MEAN_NLL, None, None, nll.clone(), "nats"));
    }
    if let Some(c) = &e.coverage {
        let at: Vec<(f64, usize)> = COVERAGE_HORIZONS_S
            .iter()
            .filter_map(|&h| Some((h, e.horizon_index(h)?)))
            .collect();
        if !at.is_empty() {
            let pick = |v: &[f64], scale: f64| -> Vec<f64> {
                at.iter().map(|&(_, j)| scale * v[j]).collect()
            };
            let horizons: Vec<f64> = at.iter().map(|&(h, _)| h).collect();
            for sigma in [1, 2] {
                let values = c.within(sigma).unwrap_or_default();
                let mut row = maker.row(COVERAGE, None, None, pick(values, 100.0), "%");
                row.sigma = Some(sigma);
                row.horizon_s = horizons.clone();
                rows.push(row);
            }
            let mut row = maker.row(
                MEDIAN_MAHALANOBIS_SQ,
                None,
                None,
                pick(&c.median_mahalanobis_sq, 1.0),
                "ratio",
            );
            row.horizon_s = horizons;
            rows.push(row);
        }
    }
    if let Some(acc) = &e.max_acc {
        for (i, a) in acc.iter().enumerate() {
            let mut row = maker.row(MAX_ACC, None, Some(i + 1), vec![100.0 * a], "%");
            // maxACC scores the whole predicted manoeuvre vector, not a horizon.
            row.horizon_s = vec![e.config.time.duration_s()];
            rows.push(row);
        }
    }
    for (i, div) in e.div.iter().enumerate() {
        rows.push(maker.row(DIV, None, Some(i + 2), div.clone(), "ratio"));
    }
    if let Some(cr) = &e.collision_rate {
        rows.push(maker.row(COLLISION_RATE, None, None, percent(cr), "%"));
    }
    if let Some(or) = &e.offroad_rate {
        rows.push(maker.row(OFFROAD_RATE, None, None, percent(or), "%"));
    }
    for class in e.per_manoeuvre.iter().flatten() {
        if let Some(cd) = &class.displacement {
            let mut class_rows = Vec::new();
            maker.displacement(cd, &mut class_rows);
            rows.extend(class_rows.into_iter().map(|r| ResultRow {
                manoeuvre: Some(class.class),
                n_samples: class.n_samples,
                ..r
            }));
        }
    }
    rows
}
