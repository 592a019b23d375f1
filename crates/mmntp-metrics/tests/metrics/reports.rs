//! Tables contain every row, render as text and Markdown, and the JSON long form round-trips.

use mmntp_metrics::*;

fn p(lat: f64, long: f64) -> Position {
    Position::new(lat, long)
}

/// A small synthetic test set: truths drive at 25 m/s, half of them changing lane to the
/// left; "CV" holds the velocity, a 3-mode and a 2-mode model with covariances and
/// manoeuvres hedge between keeping and changing lane.
fn models() -> (Vec<Evaluation>, Vec<GroundTruth>) {
    let time = TimeGrid::default();
    let steps = time.steps;
    let mut truths = Vec::new();
    for s in 0..8 {
        let changes = s % 2 == 1;
        let positions = (1..=steps)
            .map(|n| {
                let lat = if changes {
                    3.5 * (n as f64 / steps as f64)
                } else {
                    0.0
                };
                p(lat, 5.0 * n as f64 + 0.1 * s as f64)
            })
            .collect();
        let labels = vec![
            if changes {
                Manoeuvre::LeftLaneChange
            } else {
                Manoeuvre::LaneKeep
            };
            steps
        ];
        let sv = VehicleBox::new(p(3.5, 40.0), VehicleSize::new(4.5, 1.8));
        truths.push(
            GroundTruth::new(positions)
                .with_manoeuvres(labels)
                .with_surrounding(VehicleSize::new(4.5, 1.8), vec![vec![sv]; steps])
                .with_road(RoadBounds::Constant(LateralBounds::new(-1.75, 5.25))),
        );
    }
    let cv: Vec<_> = truths
        .iter()
        .map(|_| {
            constant_velocity(
                Velocity {
                    lat: 0.0,
                    long: 25.0,
                },
                &time,
            )
        })
        .collect();
    let model = |n_modes: usize| -> Vec<Prediction> {
        truths
            .iter()
            .map(|_| {
                let modes = (0..n_modes)
                    .map(|m| {
                        let lat_end = [0.0, 3.5, -3.5][m];
                        let steps_g: Vec<_> = (1..=steps)
                            .map(|_| StepGaussian {
                                mean: p(lat_end / steps as f64, 5.0),
                                covariance: Covariance::new(0.1, 0.3, 0.1),
                            })
                            .collect();
                        let label = Manoeuvre::ALL[[0, 2, 1][m]];
                        Mode::from_displacement_gaussians(
                            [0.5, 0.3, 0.2][m] / [0.5, 0.8, 1.0][n_modes - 1],
                            &steps_g,
                        )
                        .with_manoeuvres(vec![label; steps])
                    })
                    .collect();
                Prediction::new(modes)
            })
            .collect()
    };
    let config = EvalConfig::default();
    let evals = vec![
        evaluate("CV", &cv, &truths, &config).unwrap(),
        evaluate("MMnTP-N2", &model(2), &truths, &config).unwrap(),
        evaluate("MMnTP-N3", &model(3), &truths, &config).unwrap(),
    ];
    (evals, truths)
}

#[test]
fn every_table_contains_every_model_row() {
    let (evals, _) = models();
    let report = Report::new(evals.clone());
    let text = report.render_text();
    let md = report.render_markdown();
    // Table I: CV at K=1 only, N2 at K=1..2, N3 at K=1..3: 6 rows per convention.
    for convention in Convention::ALL {
        let t1 = tables::min_rmse_table(&evals, convention);
        let labels: Vec<_> = t1.rows.iter().map(|r| r.labels.join("/")).collect();
        assert_eq!(
            labels,
            [
                "1/CV",
                "1/MMnTP-N2",
                "1/MMnTP-N3",
                "2/MMnTP-N2",
                "2/MMnTP-N3",
                "3/MMnTP-N3"
            ]
        );
        let rendered = t1.render_text();
        assert_eq!(rendered.lines().count(), 3 + 6, "{rendered}");
        assert!(rendered.contains(&convention.horizon_heading(5.0)));
    }
    // Table II skips CV (no manoeuvres) and pads N2's K=3 with "-".
    let t2 = tables::max_acc_table(&evals, false);
    assert_eq!(t2.rows.len(), 2);
    assert_eq!(t2.rows[0].values[2], None);
    assert!(t2.render_text().contains("NOT balanced"));
    // Table III: minRMSE-1 x3, minRMSE-2 x2, minRMSE-3 x1, meanNLL x2 (not CV).
    let t3 = tables::ablation_table(&evals, Convention::Cumulative);
    assert_eq!(t3.rows.len(), 8);
    assert_eq!(
        t3.rows.iter().filter(|r| r.labels[0] == "meanNLL").count(),
        2
    );
    // Table IV: one row per model, 7 numbers; CV has no minRMSE-2 or div.
    let t4 = tables::mode_comparison_table(&evals, Convention::Cumulative);
    assert_eq!(t4.rows.len(), 3);
    assert_eq!(t4.rows[0].values[1], None);
    assert!(t4.rows[2].values.iter().all(Option::is_some));
    for e in &evals {
        assert!(text.contains(&e.model) && md.contains(&e.model));
    }
    for table in report.tables() {
        assert!(text.contains(&table.title), "{}", table.title);
        assert!(md.contains(&format!("### {}", table.title)));
        // Markdown: header, alignment row, one line per row.
        let md_t = table.render_markdown();
        let pipe_lines = md_t.lines().filter(|l| l.starts_with('|')).count();
        assert_eq!(pipe_lines, 2 + table.rows.len());
    }
}

#[test]
fn table_cells_show_the_same_numbers_as_the_json() {
    let (evals, _) = models();
    let results = Results::from_evaluations(&evals);
    let row = results
        .find("minRMSE", "MMnTP-N3", Some(2), Some(Convention::Cumulative))
        .unwrap();
    let table = tables::min_rmse_table(&evals, Convention::Cumulative);
    let cells = &table
        .rows
        .iter()
        .find(|r| r.labels == ["2", "MMnTP-N3"])
        .unwrap()
        .values;
    assert_eq!(cells.len(), row.value.len());
    for (cell, v) in cells.iter().zip(&row.value) {
        assert_eq!(cell.unwrap(), *v);
    }
    let rendered = table.render_text();
    assert!(rendered.contains(&format!("{:.2}", row.value[4])));
    // Rates in percent in both.
    let cr = results
        .find("CollisionRate", "MMnTP-N3", None, None)
        .unwrap();
    assert_eq!(cr.unit, "%");
    assert_eq!(
        cr.value[4],
        100.0 * evals[2].collision_rate.as_ref().unwrap()[4]
    );
}

#[test]
fn results_json_round_trips_and_has_the_long_form() {
    let (evals, truths) = models();
    let subset = balance_by_manoeuvre(&truths, 3).unwrap();
    assert_eq!(subset.per_class, 4);
    let report = Report::new(evals.clone()).with_balanced(vec![evals[2].clone()]);
    let results = report.results();
    let json = results.to_json().unwrap();
    let back = Results::from_json(&json).unwrap();
    assert_eq!(back, results);
    let value: serde_json::Value = serde_json::from_str(&json).unwrap();
    let first = &value["rows"][0];
    assert_eq!(first["table"], "minRMSE");
    assert_eq!(first["convention"], "cumulative");
    assert_eq!(first["model"], "CV");
    assert_eq!(first["K"], 1);
    assert_eq!(
        first["horizon_s"],
        serde_json::json!([1.0, 2.0, 3.0, 4.0, 5.0])
    );
    assert_eq!(first["value"].as_array().unwrap().len(), 5);
    // One row per (metric, model, K, convention) over all samples: count N3's rows.
    let n3 = results
        .rows
        .iter()
        .filter(|r| r.model == "MMnTP-N3" && r.manoeuvre.is_none() && r.test_set.is_none())
        .count();
    // minRMSE 2 conventions x 3 K + (ADE, FDE, Miss) x 3 K + NLL + maxACC x 3 + div x 2 + CR + OR
    // + Coverage x 2 sigma + median d^2
    assert_eq!(n3, 6 + 9 + 1 + 3 + 2 + 1 + 1 + 2 + 1);
    let balanced = results
        .rows
        .iter()
        .filter(|r| r.test_set.as_deref() == Some("balanced"))
        .count();
    assert_eq!(balanced, 3);
    // Per-manoeuvre rows: LK and LLC present (4 samples each), 2 conventions x 3 K each.
    let per_class = results
        .rows
        .iter()
        .filter(|r| r.model == "MMnTP-N3" && r.manoeuvre.is_some())
        .count();
    assert_eq!(per_class, 2 * 6);
    // The full Evaluation round-trips too.
    let e_json = serde_json::to_string(&evals[2]).unwrap();
    assert_eq!(
        serde_json::from_str::<Evaluation>(&e_json).unwrap(),
        evals[2]
    );
}

#[test]
fn non_finite_values_are_written_as_null() {
    let row = ResultRow {
        table: "meanNLL".into(),
        convention: None,
        model: "m".into(),
        k: None,
        n_modes: 1,
        sigma: None,
        horizon_s: vec![1.0, 2.0],
        value: vec![f64::INFINITY, 1.5],
        unit: "nats".into(),
        manoeuvre: None,
        test_set: None,
        split: None,
        n_samples: 1,
    };
    let json = Results { rows: vec![row] }.to_json().unwrap();
    assert!(json.contains("null"));
    let back = Results::from_json(&json).unwrap();
    assert!(back.rows[0].value[0].is_nan());
    assert_eq!(back.rows[0].value[1], 1.5);
}

#[test]
fn write_to_dir_writes_three_files_atomically() {
    let (evals, _) = models();
    let dir = tempfile::tempdir().unwrap();
    let report = Report::new(evals);
    let files = report.write_to_dir(dir.path()).unwrap();
    assert_eq!(
        std::fs::read_to_string(&files.text).unwrap(),
        report.render_text()
    );
    assert_eq!(
        std::fs::read_to_string(&files.markdown).unwrap(),
        report.render_markdown()
    );
    let back = Results::from_json(&std::fs::read_to_string(&files.json).unwrap()).unwrap();
    assert_eq!(back, report.results());
    // Only the three files: no temporary left behind.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 3);
    let missing = dir.path().join("no/such/dir");
    assert!(matches!(
        report.write_to_dir(&missing),
        Err(MetricsError::Io { .. })
    ));
}

#[test]
fn table_iii_comes_from_the_ablation_split_and_every_row_names_its_split() {
    let (evals, _) = models();
    // The "validation" evaluation: CV at another speed on the first four truths only, so its
    // numbers differ from the test set's.
    let (_, truths) = models();
    let time = TimeGrid::default();
    let fast: Vec<_> = truths[..4]
        .iter()
        .map(|_| {
            constant_velocity(
                Velocity {
                    lat: 0.0,
                    long: 30.0,
                },
                &time,
            )
        })
        .collect();
    let val_evals = vec![evaluate("CV", &fast, &truths[..4], &EvalConfig::default()).unwrap()];
    let report = Report::new(evals.clone())
        .with_split("test")
        .with_ablation("val", val_evals.clone());
    let table = report
        .tables()
        .into_iter()
        .find(|t| t.id == "table_iii_cumulative")
        .unwrap();
    assert!(table.title.contains("on the val split"), "{}", table.title);
    // Table III holds the validation evaluation's CV numbers, not the test set's.
    let cv_row = table
        .rows
        .iter()
        .find(|r| r.labels[0] == "minRMSE-1" && r.labels[2] == "CV")
        .unwrap();
    let val_cv = val_evals[0].min_rmse(Convention::Cumulative, 1).unwrap();
    let test_cv = evals[0].min_rmse(Convention::Cumulative, 1).unwrap();
    assert_eq!(cv_row.values[4], Some(val_cv[4]));
    assert_ne!(val_cv[4], test_cv[4]);
    assert!(!table.rows.iter().any(|r| r.labels[2] == "MMnTP-N3"));
    // results.json: every row says its split; find() answers from the test rows.
    let results = report.results();
    assert!(results.rows.iter().all(|r| r.split.is_some()));
    let val_rows: Vec<_> = results
        .rows
        .iter()
        .filter(|r| r.split.as_deref() == Some("val"))
        .collect();
    // CV: minRMSE-1 in two conventions (meanNLL needs covariances).
    assert_eq!(val_rows.len(), 2);
    let found = results
        .find("minRMSE", "CV", Some(1), Some(Convention::Cumulative))
        .unwrap();
    assert_eq!(found.split.as_deref(), Some("test"));
    assert_eq!(found.value, test_cv.to_vec());
    let on_val = results
        .find_in(
            Some("val"),
            "minRMSE",
            "CV",
            Some(1),
            Some(Convention::Cumulative),
        )
        .unwrap();
    assert_eq!(on_val.value, val_cv.to_vec());
    // Without an ablation split Table III is on the main set and says so.
    let plain = Report::new(evals).with_split("test");
    let t = plain
        .tables()
        .into_iter()
        .find(|t| t.id == "table_iii_cumulative")
        .unwrap();
    assert!(t.title.contains("on the test set"), "{}", t.title);
}
