//! A whole report: every table for a set of models, as text, Markdown and the
//! `results.json` long form, with the same numbers in all three. Files are written
//! atomically (a temporary file in the target directory, then a rename).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{MetricsError, Result};
use crate::evaluation::{Convention, Evaluation};
use crate::results::Results;
use crate::tables::{
    ablation_table, coverage_table, displacement_table, max_acc_table, min_rmse_table,
    mode_comparison_table, per_manoeuvre_table, Table,
};

/// The evaluations to report, in row order (put CV first to match the paper's Table I).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct Report {
    pub evaluations: Vec<Evaluation>,
    /// The same models on a manoeuvre-balanced test set (see
    /// [`balance_by_manoeuvre`](crate::balance_by_manoeuvre)); when given, Table II uses them.
    pub balanced: Vec<Evaluation>,
    /// Lines about the models or the test set (e.g. where CV's velocity comes from), shown
    /// under the summary and under Table I.
    #[serde(default)]
    pub notes: Vec<String>,
    /// The name of the set `evaluations` scored (`"test"`, ...), written as `split` in every
    /// row of `results.json`; `None` leaves the rows untagged.
    #[serde(default)]
    pub split: Option<String>,
    /// The same models on another split for Table III (the paper's ablation is on the
    /// validation set), with that split's name; when absent, Table III uses `evaluations`.
    #[serde(default)]
    pub ablation: Option<(String, Vec<Evaluation>)>,
    /// How the balanced set was made ([`BalancedSubset::describe`](crate::BalancedSubset)),
    /// shown under Table II.
    #[serde(default)]
    pub balance_rule: Option<String>,
}

/// The files [`Report::write_to_dir`] writes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WrittenFiles {
    pub text: PathBuf,
    pub markdown: PathBuf,
    pub json: PathBuf,
}

impl Report {
    pub fn new(evaluations: Vec<Evaluation>) -> Self {
        Self {
            evaluations,
            balanced: Vec::new(),
            notes: Vec::new(),
            split: None,
            ablation: None,
            balance_rule: None,
        }
    }

    /// Says under Table II how its balanced set was made.
    pub fn with_balance_rule(mut self, rule: String) -> Self {
        self.balance_rule = Some(rule);
        self
    }

    /// Names the scored set (see [`Report::split`]).
    pub fn with_split(mut self, split: &str) -> Self {
        self.split = Some(split.into());
        self
    }

    /// Table III from `evaluations` on the split `split` instead of the main set.
    pub fn with_ablation(mut self, split: &str, evaluations: Vec<Evaluation>) -> Self {
        self.ablation = Some((split.into(), evaluations));
        self
    }

    pub fn with_notes(mut self, notes: Vec<String>) -> Self {
        self.notes = notes;
        self
    }

    pub fn with_balanced(mut self, balanced: Vec<Evaluation>) -> Self {
        self.balanced = balanced;
        self
    }

    /// Table I in both conventions, Table II, Table III, Table IV, the per-manoeuvre
    /// breakdown (K = 1 and K = the largest N, both conventions), the displacement table and,
    /// when some model has covariances, the Coverage (calibration) table.
    pub fn tables(&self) -> Vec<Table> {
        let e = &self.evaluations;
        let mut tables = vec![
            min_rmse_table(e, Convention::Cumulative),
            min_rmse_table(e, Convention::AtHorizon),
        ];
        for t in &mut tables {
            t.notes.extend(self.notes.iter().cloned());
        }
        let mut table_ii = if self.balanced.is_empty() {
            max_acc_table(e, false)
        } else {
            max_acc_table(&self.balanced, true)
        };
        if let (false, Some(rule)) = (self.balanced.is_empty(), &self.balance_rule) {
            table_ii.notes.push(rule.clone());
        }
        tables.push(table_ii);
        let mut ablation = match &self.ablation {
            Some((split, on)) => {
                let mut t = ablation_table(on, Convention::Cumulative);
                t.title = format!("{} (on the {split} split)", t.title);
                t
            }
            None => ablation_table(e, Convention::Cumulative),
        };
        if let (None, Some(split)) = (&self.ablation, &self.split) {
            ablation.title = format!("{} (on the {split} set)", ablation.title);
        }
        tables.push(ablation);
        tables.push(mode_comparison_table(e, Convention::Cumulative));
        if e.iter().any(|e| e.per_manoeuvre.is_some()) {
            let max_n = e.iter().map(|e| e.n_modes).max().unwrap_or(1);
            let mut ks = vec![1, max_n];
            ks.dedup();
            for convention in Convention::ALL {
                for &k in &ks {
                    tables.push(per_manoeuvre_table(e, convention, k));
                }
            }
        }
        tables.push(displacement_table(e));
        if e.iter().any(|e| e.coverage.is_some()) {
            tables.push(coverage_table(e));
        }
        tables
    }

    /// One line per evaluation: model, N, sample count, mode choice, test set.
    fn summary_lines(&self) -> Vec<String> {
        let mut lines: Vec<String> = self
            .evaluations
            .iter()
            .map(|e| {
                format!(
                    "{}: N = {}, {} samples, best mode chosen {}",
                    e.model,
                    e.n_modes,
                    e.n_samples,
                    e.config.mode_choice.name()
                )
            })
            .collect();
        lines.extend(self.balanced.iter().map(|e| {
            format!(
                "{}: {} samples of the manoeuvre-balanced test set (Table II)",
                e.model, e.n_samples
            )
        }));
        if let Some((split, on)) = &self.ablation {
            lines.extend(on.iter().map(|e| {
                format!(
                    "{}: {} samples of the {split} split (Table III)",
                    e.model, e.n_samples
                )
            }));
        }
        lines.extend(self.notes.iter().cloned());
        lines
    }

    pub fn render_text(&self) -> String {
        let mut out = String::from("Evaluation report\n");
        for line in self.summary_lines() {
            out.push_str(&format!("  {line}\n"));
        }
        for table in self.tables() {
            out.push('\n');
            out.push_str(&table.render_text());
        }
        out
    }

    pub fn render_markdown(&self) -> String {
        let mut out = String::from("# Evaluation report\n\n");
        for line in self.summary_lines() {
            out.push_str(&format!("- {line}\n"));
        }
        for table in self.tables() {
            out.push('\n');
            out.push_str(&table.render_markdown());
        }
        out
    }

    /// Every number; with [`Report::split`], every row tagged with its split (the main
    /// set's, or the ablation's for Table III's rows on another split).
    pub fn results(&self) -> Results {
        let mut results = Results::from_evaluations(&self.evaluations);
        results.add_balanced(&self.balanced);
        if let Some(split) = &self.split {
            results.tag_split(split);
        }
        if let Some((split, on)) = &self.ablation {
            results.add_ablation(on, split);
        }
        results
    }

    /// Writes `report.txt`, `report.md` and `results.json` into `dir` (which must exist).
    pub fn write_to_dir(&self, dir: &Path) -> Result<WrittenFiles> {
        let files = WrittenFiles {
            text: dir.join("report.txt"),
            markdown: dir.join("report.md"),
            json: dir.join("results.json"),
        };
        write_atomic(&files.text, self.render_text().as_bytes())?;
        write_atomic(&files.markdown, self.render_markdown().as_bytes())?;
        write_atomic(&files.json, self.results().to_json()?.as_bytes())?;
        Ok(files)
    }
}

/// Writes `contents` to `path` so that readers see the old file or the whole new one, never a
/// truncated one, through the project's one output module ([`mmntp_io::write_file`]).
pub fn write_atomic(path: &Path, contents: &[u8]) -> Result<()> {
    mmntp_io::write_file(path, contents).map_err(|source| MetricsError::Io {
        path: path.to_path_buf(),
        source,
    })
}
