//! `mmntp plot scene`: readable scenes from a test window and from a recording at a frame,
//! checked on the SVG's own elements (stroke widths, label boxes, drawing order, legend
//! text against `mmntp predict`'s JSON for the same vehicle and frame) and the PNG beside it.

use crate::common;

use std::path::Path;
use std::sync::OnceLock;

use common::{mmntp, s, simulate_prepare_train, TINY_CONFIG};

struct Fixture {
    _dir: tempfile::TempDir,
    root: std::path::PathBuf,
    highd: std::path::PathBuf,
    dataset: std::path::PathBuf,
    checkpoint: std::path::PathBuf,
    recording: mmntp_data::Recording,
}

fn simulation() -> mmntp_data::SimulationConfig {
    mmntp_data::SimulationConfig {
        seed: 11,
        minutes: 1.0,
        lanes_per_direction: 3,
        ..mmntp_data::SimulationConfig::default()
    }
}

fn fixture() -> &'static Fixture {
    static FIXTURE: OnceLock<Fixture> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().to_path_buf();
        let highd = root.join("highd");
        let trained = simulate_prepare_train(&root, &highd, &simulation(), TINY_CONFIG, &[]);
        // The same simulation again (it is deterministic), for the recording's own numbers.
        let (again, _) =
            mmntp_data::write_synthetic(root.join("again"), "01", &simulation()).unwrap();
        Fixture {
            _dir: dir,
            root,
            highd,
            dataset: trained.dataset_dir,
            checkpoint: trained.run.join("last.safetensors"),
            recording: again.recording,
        }
    })
}

fn ok(out: &std::process::Output, what: &str) {
    assert!(
        out.status.success(),
        "{what} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A style property's value: `stroke-width` of `"fill:red;stroke-width:1.8"`.
fn style(node: roxmltree::Node<'_, '_>, key: &str) -> Option<f64> {
    node.attribute("style")?.split(';').find_map(|kv| {
        let (k, v) = kv.split_once(':')?;
        (k.trim() == key).then(|| v.trim().parse().ok())?
    })
}

fn num(node: roxmltree::Node<'_, '_>, attr: &str) -> f64 {
    node.attribute(attr).unwrap().parse().unwrap()
}

/// The properties every scene must have, whatever its source; returns the legend rows.
fn check_scene(text: &str, expected_modes: usize) -> Vec<String> {
    let doc = roxmltree::Document::parse(text).unwrap();
    let nodes: Vec<_> = doc.descendants().filter(|n| n.is_element()).collect();
    let class = |n: &roxmltree::Node<'_, '_>, c: &str| n.attribute("class") == Some(c);
    // Ellipses: visible strokes and a translucent fill, 1-sigma and 2-sigma alike.
    let ellipses: Vec<_> = nodes.iter().filter(|n| n.has_tag_name("ellipse")).collect();
    assert!(!ellipses.is_empty(), "no sigma ellipses");
    for e in &ellipses {
        assert!(class(e, "sigma1") || class(e, "sigma2"));
        assert!(style(**e, "stroke-width").unwrap() >= 1.5, "{e:?}");
        let fill = style(**e, "fill-opacity").unwrap();
        assert!(fill > 0.0 && fill < 0.5, "{e:?}");
    }
    assert_eq!(
        ellipses.iter().filter(|e| class(e, "sigma1")).count(),
        ellipses.iter().filter(|e| class(e, "sigma2")).count()
    );
    // Mode paths, then the ground truth after every one of them (drawn on top).
    let position = |c: &str| -> Vec<usize> {
        nodes
            .iter()
            .enumerate()
            .filter(|(_, n)| class(n, c))
            .map(|(i, _)| i)
            .collect()
    };
    let modes = position("mode");
    let truth = position("truth");
    assert_eq!(modes.len(), expected_modes);
    assert_eq!(truth.len(), 1);
    assert!(modes.iter().all(|&m| m < truth[0]));
    assert!(position("sigma1").iter().all(|&e| e < truth[0]));
    // One label per mode, no two boxes overlapping.
    let boxes: Vec<(f64, f64, f64, f64)> = nodes
        .iter()
        .filter(|n| class(n, "label-box"))
        .map(|n| {
            (
                num(*n, "x"),
                num(*n, "y"),
                num(*n, "width"),
                num(*n, "height"),
            )
        })
        .collect();
    assert_eq!(boxes.len(), expected_modes);
    for (i, a) in boxes.iter().enumerate() {
        for b in &boxes[i + 1..] {
            let apart =
                a.0 + a.2 <= b.0 || b.0 + b.2 <= a.0 || a.1 + a.3 <= b.1 || b.1 + b.3 <= a.1;
            assert!(apart, "label boxes {a:?} and {b:?} overlap");
        }
    }
    // A lateral axis in metres.
    assert!(nodes
        .iter()
        .any(|n| n.has_tag_name("text") && n.text() == Some("lateral")));
    nodes
        .iter()
        .filter(|n| class(n, "legend-mode"))
        .map(|n| n.text().unwrap().to_string())
        .collect()
}

#[test]
fn a_test_window_scene_is_readable() {
    let f = fixture();
    let out = f.root.join("window.svg");
    ok(
        &mmntp(&[
            "plot",
            "scene",
            "--data",
            s(&f.dataset),
            "--checkpoint",
            s(&f.checkpoint),
            "--index",
            "0",
            "--out",
            s(&out),
        ]),
        "plot scene --data",
    );
    let legend = check_scene(&std::fs::read_to_string(&out).unwrap(), 2);
    assert_eq!(legend.len(), 2);
    for row in &legend {
        assert!(row.contains("manoeuvre vector [") && row.contains("change times ["));
    }
}

/// A frame at which `track` has 8 s of recording before and 5 s after (multiple of the 5 Hz
/// step of a 25 Hz recording).
fn frame_of(track: &mmntp_data::Track) -> Option<i64> {
    let first = *track.frame.first()?;
    let last = *track.frame.last()?;
    let frame = (first + 200).div_euclid(5) * 5 + 5;
    (frame + 130 <= last).then_some(frame)
}

#[test]
fn a_recording_scene_matches_predict_and_the_recorded_road() {
    let f = fixture();
    let (track, frame) = f
        .recording
        .tracks
        .iter()
        .find_map(|t| frame_of(t).map(|fr| (t, fr)))
        .expect("a vehicle with 13 s in the recording");
    let (v, fr) = (track.id.to_string(), frame.to_string());
    let json = f.root.join(format!("predict_{v}.json"));
    ok(
        &mmntp(&[
            "predict",
            "--checkpoint",
            s(&f.checkpoint),
            "--format",
            "highd",
            s(&f.highd),
            "--frame",
            &fr,
            "--vehicle",
            &v,
            "--out",
            s(&json),
        ]),
        "predict",
    );
    let predicted: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let modes = predicted["vehicles"][0]["modes"].as_array().unwrap();
    let probabilities: Vec<f64> = modes
        .iter()
        .map(|m| m["probability"].as_f64().unwrap())
        .collect();
    let svg = f.root.join(format!("rec_{v}.svg"));
    let args = [
        "plot",
        "scene",
        "--checkpoint",
        s(&f.checkpoint),
        "--format",
        "highd",
        s(&f.highd),
        "--frame",
        &fr,
        "--vehicle",
        &v,
        "--png",
        "--out",
        s(&svg),
    ];
    ok(&mmntp(&args), "plot scene --format");
    let text = std::fs::read_to_string(&svg).unwrap();
    let legend = check_scene(&text, modes.len());
    // The legend holds predict's probability, manoeuvre names and change times per mode.
    assert_eq!(
        (legend.len(), probabilities.len()),
        (modes.len(), modes.len())
    );
    for ((row, m), p) in legend.iter().zip(modes).zip(&probabilities) {
        assert!(row.contains(&format!("p = {:.1}%", 100.0 * p)), "{row}");
        let names: Vec<&str> = m["manoeuvre_type_names"]
            .as_array()
            .unwrap()
            .iter()
            .map(|n| n.as_str().unwrap())
            .collect();
        assert!(row.contains(&names.join(" > ")), "{row} lacks {names:?}");
        for t in m["change_times_s"].as_array().unwrap() {
            let t = t.as_f64().unwrap();
            if t >= 0.0 {
                assert!(row.contains(&format!("{t:.1} s")), "{row} lacks {t}");
            }
        }
    }
    // The road: the recording's markings of the target's carriageway, the outer two solid,
    // the inner ones dashed.
    let doc = roxmltree::Document::parse(&text).unwrap();
    let dashed = doc
        .descendants()
        .filter(|n| n.has_tag_name("line"))
        .filter(|n| {
            n.attribute("style")
                .is_some_and(|s| s.contains("stroke-dasharray:8,8"))
        })
        .count();
    assert_eq!(dashed, f.recording.markings(track.direction).len() - 2);
    // The PNG beside it decodes to the SVG's size.
    let png =
        resvg::tiny_skia::Pixmap::decode_png(&std::fs::read(svg.with_extension("png")).unwrap())
            .expect("a PNG");
    let root = doc.root_element();
    assert_eq!(png.width() as f64, num(root, "width").round());
    assert_eq!(png.height() as f64, num(root, "height").round());
    // Not all white: the road and the paths are drawn.
    assert!(png.pixels().iter().any(|p| p.red() < 100));

    // --min-probability hides modes below it (and says so).
    let top = probabilities.iter().copied().fold(0.0, f64::max);
    let threshold = (top - 1e-3).max(0.0);
    let kept = probabilities.iter().filter(|&&p| p >= threshold).count();
    let hidden = f.root.join(format!("rec_{v}_top.svg"));
    let t = format!("{threshold}");
    ok(
        &mmntp(&[
            "plot",
            "scene",
            "--checkpoint",
            s(&f.checkpoint),
            "--format",
            "highd",
            s(&f.highd),
            "--frame",
            &fr,
            "--vehicle",
            &v,
            "--min-probability",
            &t,
            "--out",
            s(&hidden),
        ]),
        "plot scene --min-probability",
    );
    let text = std::fs::read_to_string(&hidden).unwrap();
    check_scene(&text, kept);
    if kept < probabilities.len() {
        assert!(text.contains(&format!("{} mode(s) below", probabilities.len() - kept)));
    }
}

#[test]
fn bad_scene_arguments_are_errors() {
    let f = fixture();
    let out = f.root.join("bad.svg");
    let bad = mmntp(&[
        "plot",
        "scene",
        "--data",
        s(&f.dataset),
        "--checkpoint",
        s(&f.checkpoint),
        "--min-probability",
        "1.5",
        "--out",
        s(&out),
    ]);
    assert_eq!(bad.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--min-probability 1.5"));
    // A frame off the 5 Hz grid.
    let off = mmntp(&[
        "plot",
        "scene",
        "--checkpoint",
        s(&f.checkpoint),
        "--format",
        "highd",
        s(&f.highd),
        "--frame",
        "1003",
        "--out",
        s(&out),
    ]);
    assert_eq!(off.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&off.stderr).contains("multiple of 5"));
    // Both sources at once: a usage error.
    let both = mmntp(&[
        "plot",
        "scene",
        "--data",
        s(&f.dataset),
        "--checkpoint",
        s(&f.checkpoint),
        "--format",
        "highd",
        s(&f.highd),
        "--frame",
        "1000",
        "--out",
        s(&out),
    ]);
    assert_eq!(both.status.code(), Some(2));
    assert!(!out.exists() && !Path::new(&out.with_extension("png")).exists());
}
