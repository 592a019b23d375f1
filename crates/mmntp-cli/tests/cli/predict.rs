//! `mmntp predict`: a checkpoint and windows in, the prediction JSON out; bad input gives one
//! sentence on stderr and exit code 1, never a panic.

use std::process::Command;

fn mmntp(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_mmntp"))
        .args(args)
        .output()
        .expect("binary runs");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn predict_raw_writes_one_record_per_window_and_fails_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let ckpt = crate::common::tiny_checkpoint(dir.path());
    let window: Vec<Vec<f32>> = (0..15)
        .map(|t| (0..18).map(|f| ((t * 18 + f) % 10) as f32 / 10.0).collect())
        .collect();
    let input = serde_json::json!({ "windows": [window, window], "last_displacements": [[0.5, 0.5], [0.4, 0.6]] });
    let inp = dir.path().join("in.json");
    std::fs::write(&inp, input.to_string()).unwrap();
    let out = dir.path().join("out.json");
    let (ok, _, err) = mmntp(&[
        "predict",
        "--checkpoint",
        ckpt.to_str().unwrap(),
        "--windows",
        inp.to_str().unwrap(),
        "--raw",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let preds = v["predictions"].as_array().unwrap();
    assert_eq!(preds.len(), 2);
    assert_eq!(preds[0]["mode_probabilities"].as_array().unwrap().len(), 3);
    assert_eq!(preds[0]["gaussians"][0].as_array().unwrap().len(), 25);
    assert_eq!(preds[0]["gaussians"][0][0].as_array().unwrap().len(), 5);
    assert_eq!(preds[0]["change_times"][0].as_array().unwrap().len(), 2);
    assert!(preds[0].get("positions_m").is_none());
    let total: f64 = preds[0]["mode_probabilities"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p.as_f64().unwrap())
        .sum();
    assert!((total - 1.0).abs() < 1e-5);

    // A window with 17 features.
    let mut bad = window.clone();
    bad[3].pop();
    std::fs::write(
        &inp,
        serde_json::json!({ "windows": [bad], "last_displacements": [[0.5, 0.5]] }).to_string(),
    )
    .unwrap();
    let (ok, _, err) = mmntp(&[
        "predict",
        "--checkpoint",
        ckpt.to_str().unwrap(),
        "--windows",
        inp.to_str().unwrap(),
        "--raw",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!ok);
    assert!(err.contains("window 0 step 3 has 17 features"), "{err}");
    assert!(!err.contains("panicked"));

    // A truncated checkpoint.
    let bytes = std::fs::read(&ckpt).unwrap();
    std::fs::write(&ckpt, &bytes[..bytes.len() / 2]).unwrap();
    let (ok, _, err) = mmntp(&[
        "predict",
        "--checkpoint",
        ckpt.to_str().unwrap(),
        "--windows",
        inp.to_str().unwrap(),
        "--raw",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!ok);
    assert!(
        err.contains("m.safetensors") && err.contains("corrupt or truncated"),
        "{err}"
    );
    assert_eq!(err.lines().count(), 1, "{err}");
}
