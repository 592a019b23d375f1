//! Scores the constant-velocity baseline and a two-mode variant on real recorded trajectories
//! (NGSIM Peachtree, `../shared/data/real`), end to end through the public API. Skips when the
//! data folder is absent (a user's clone has none).

use std::collections::BTreeMap;
use std::path::Path;

use mmntp_metrics::*;

const FEET: f64 = 0.3048;
const OBSERVED: usize = 15;
const PREDICTED: usize = 25;

/// Per vehicle, (frame, lat, long) in metres at 5 Hz (even frames of the 10 Hz data), sorted.
fn tracks(path: &Path) -> BTreeMap<u64, Vec<(u64, f64, f64)>> {
    let mut reader = csv::Reader::from_path(path).unwrap();
    let headers = reader.headers().unwrap().clone();
    let col = |name: &str| headers.iter().position(|h| h == name).unwrap();
    let (id, frame, x, y) = (
        col("Vehicle_ID"),
        col("Frame_ID"),
        col("Local_X"),
        col("Local_Y"),
    );
    let mut out: BTreeMap<u64, Vec<(u64, f64, f64)>> = BTreeMap::new();
    for record in reader.records() {
        let r = record.unwrap();
        let f: u64 = r[frame].parse().unwrap();
        if f % 2 != 0 {
            continue;
        }
        // Local_X grows to the right of travel: lat (towards the left) is its negative.
        let lat = -r[x].parse::<f64>().unwrap() * FEET;
        let long = r[y].parse::<f64>().unwrap() * FEET;
        out.entry(r[id].parse().unwrap())
            .or_default()
            .push((f, lat, long));
    }
    for t in out.values_mut() {
        t.sort_by_key(|p| p.0);
        t.dedup_by_key(|p| p.0);
    }
    out
}

#[test]
fn cv_on_real_ngsim_trajectories() {
    let path = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/data/real/ngsim_portal_export_sample/ngsim_peachtree_portal_export_first5000.csv"
    ));
    if !path.exists() {
        mmntp_io::report_skip(&format!("{} not found", path.display()));
        return;
    }
    let time = TimeGrid::default();
    let (mut truths, mut cv, mut two_modes) = (Vec::new(), Vec::new(), Vec::new());
    for track in tracks(path).values() {
        // Windows of 15 observed + 25 future steps with no gap in the frames, stride 1 s.
        let mut start = 0;
        while start + OBSERVED + PREDICTED <= track.len() {
            let w = &track[start..start + OBSERVED + PREDICTED];
            start += 5;
            if w.windows(2).any(|p| p[1].0 != p[0].0 + 2) {
                continue;
            }
            let (_, lat0, long0) = w[OBSERVED - 1];
            let (_, lat_prev, long_prev) = w[OBSERVED - 2];
            let future: Vec<_> = w[OBSERVED..]
                .iter()
                .map(|&(_, lat, long)| Position::new(lat - lat0, long - long0))
                .collect();
            let last = Position::new(lat0 - lat_prev, long0 - long_prev);
            let prediction = constant_velocity_from_displacement(last, time.step_s, &time);
            // A second, stopping hypothesis: 0.3 probability of standing still.
            let mut modes = prediction.modes.clone();
            modes[0].probability = 0.7;
            modes.push(Mode::from_positions(0.3, vec![Position::ORIGIN; PREDICTED]));
            truths.push(GroundTruth::new(future));
            cv.push(prediction);
            two_modes.push(Prediction::new(modes));
        }
    }
    assert!(truths.len() > 100, "only {} windows", truths.len());
    let config = EvalConfig::default();
    let e_cv = evaluate("CV", &cv, &truths, &config).unwrap();
    let e_two = evaluate("CV+stop", &two_modes, &truths, &config).unwrap();
    let cum = e_cv.min_rmse(Convention::Cumulative, 1).unwrap();
    let at = e_cv.min_rmse(Convention::AtHorizon, 1).unwrap();
    println!(
        "{} real windows; CV minRMSE-1 cumulative {cum:.2?}, at horizon {at:.2?}",
        truths.len()
    );
    assert!(cum.iter().chain(at).all(|v| v.is_finite()));
    // Real CV errors grow with the horizon, and the pooled cumulative error lags the point one.
    assert!(cum.windows(2).all(|w| w[0] < w[1]), "{cum:?}");
    assert!(cum[4] < at[4]);
    // K = 1 of the two-mode model is CV itself (p 0.7); K = 2 can only be better.
    assert_eq!(e_two.min_rmse(Convention::Cumulative, 1).unwrap(), cum);
    let k2 = e_two.min_rmse(Convention::Cumulative, 2).unwrap();
    assert!(k2.iter().zip(cum).all(|(b, a)| b <= a));
    let report = Report::new(vec![e_cv, e_two]);
    assert!(report.render_text().contains("CV+stop"));
}
