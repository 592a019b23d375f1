//! `mmntp plan` and `mmntp plot plan` on a real CommonRoad US-101 scene (skips when
//! `../shared/data` is absent), with a tiny untrained checkpoint: the command runs end to end,
//! the tree shares its first input, the output is reproducible, bad ids are clear errors.

use std::path::Path;
use std::process::Command;

fn mmntp(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_mmntp"))
        .args(args)
        .output()
        .expect("binary runs");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn plan_on_a_real_scene_and_plot_it() {
    let scene = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/data/real/commonroad_ngsim_us101/USA_US101-24_2_T-1.xml"
    );
    if !Path::new(scene).exists() {
        mmntp_io::report_skip(&format!("{scene} is absent"));
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let ckpt = crate::common::tiny_checkpoint(dir.path());
    let ck = ckpt.to_str().unwrap();
    let out = dir.path().join("plan.json");
    let run = |out: &Path, ego: &str, extra: &[&str]| {
        let mut a = vec![
            "plan",
            "--checkpoint",
            ck,
            "--format",
            "commonroad",
            scene,
            "--ego",
            ego,
            "--frame",
            "40",
            "--no-timing",
            "--out",
            out.to_str().unwrap(),
        ];
        a.extend_from_slice(extra);
        mmntp(&a)
    };
    // Vehicle 26's left-following vehicle (27) is the default target.
    let (ok, err) = run(&out, "26", &[]);
    assert!(ok, "{err}");
    let text = std::fs::read_to_string(&out).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(v["planner"], "contingency");
    assert_eq!(v["target"], 27);
    let branches = v["branches"].as_array().unwrap();
    assert!(!branches.is_empty());
    for b in branches {
        assert_eq!(b["inputs"][0], v["executed_input"]);
        assert_eq!(b["states"].as_array().unwrap().len(), 25);
        assert_eq!(b["positions"].as_array().unwrap().len(), 25);
        assert!(b["probability"].as_f64().unwrap() > 0.0);
    }
    // Same input, same bytes.
    let again = dir.path().join("again.json");
    assert!(run(&again, "26", &[]).0);
    assert_eq!(std::fs::read(&again).unwrap(), text.as_bytes());
    // Every planner that needs no logged future runs.
    for p in ["cv", "ml", "robust"] {
        let o = dir.path().join(format!("{p}.json"));
        let (ok, err) = run(&o, "26", &["--planner", p]);
        assert!(ok, "{p}: {err}");
    }
    let svg = dir.path().join("fig.svg");
    let (ok, err) = mmntp(&[
        "plot",
        "plan",
        out.to_str().unwrap(),
        "--out",
        svg.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let s = std::fs::read_to_string(&svg).unwrap();
    assert!(
        s.contains("stroke-dasharray:7,5") && s.contains("<polyline"),
        "no modes or plans drawn"
    );

    let (ok, err) = run(&dir.path().join("x.json"), "9999", &[]);
    assert!(!ok && err.contains("no vehicle 9999"), "{err}");
    let (ok, err) = run(&dir.path().join("y.json"), "26", &["--planner", "fancy"]);
    assert!(!ok && err.contains("unknown planner"), "{err}");
    let (ok, err) = run(&dir.path().join("z.json"), "26", &["--target", "4242"]);
    assert!(!ok && err.contains("no vehicle 4242"), "{err}");
}
