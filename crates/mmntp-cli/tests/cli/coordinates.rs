//! `mmntp predict` writes positions in the input file's own coordinates (issue 12 item 3): for
//! each format the last history point (and the whole history) equals the position the file
//! itself records at those frames, read here from the file directly (CSV rows, NGSIM columns,
//! XML states), not through the project's readers.
//!
//! exiD is not here: its output stays in the reader's Frenet frame (`x = s`, `y = y0 - d`),
//! as `mmntp predict --help` says.

use std::path::Path;

use mmntp_nn::{save_checkpoint, ModelConfig, Normalisation, ParamStore};

use crate::common;
use common::{mmntp, s};

/// A random-weight checkpoint: the coordinates under test do not depend on the weights.
fn checkpoint(dir: &Path) -> std::path::PathBuf {
    let config = ModelConfig {
        d_model: 16,
        heads: 2,
        ff: 16,
        man_hidden: 16,
        modes: 2,
        ..ModelConfig::small()
    };
    let path = dir.join("random.safetensors");
    save_checkpoint(
        &path,
        &config,
        &Normalisation::identity(18),
        &ParamStore::init(&config, 3),
    )
    .unwrap();
    path
}

/// Runs `mmntp predict` on one vehicle at one frame and returns that vehicle's record and the
/// file's `coordinates`.
fn predict(
    dir: &Path,
    format: &str,
    input: &Path,
    frame: i64,
    vehicle: u32,
) -> (serde_json::Value, serde_json::Value) {
    let out = dir.join(format!("{format}_{vehicle}_{frame}.json"));
    let run = mmntp(&[
        "predict",
        "--checkpoint",
        s(&checkpoint(dir)),
        "--format",
        format,
        s(input),
        "--frame",
        &frame.to_string(),
        "--vehicle",
        &vehicle.to_string(),
        "--out",
        s(&out),
    ]);
    assert!(
        run.status.success(),
        "predict failed: {}",
        String::from_utf8_lossy(&run.stderr)
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let vehicles = json["vehicles"].as_array().unwrap();
    assert_eq!(vehicles.len(), 1);
    assert_eq!(vehicles[0]["vehicle"], vehicle);
    (vehicles[0].clone(), json["coordinates"].clone())
}

fn pair(v: &serde_json::Value) -> [f64; 2] {
    [v[0].as_f64().unwrap(), v[1].as_f64().unwrap()]
}

/// The written history against the file's positions at its 15 frames (oldest first).
fn assert_history(vehicle: &serde_json::Value, expected: &[[f64; 2]], tolerance: f64) {
    let history: Vec<[f64; 2]> = vehicle["history"]
        .as_array()
        .unwrap()
        .iter()
        .map(pair)
        .collect();
    assert_eq!(history.len(), expected.len());
    for (k, (got, want)) in history.iter().zip(expected).enumerate() {
        assert!(
            (got[0] - want[0]).abs() < tolerance && (got[1] - want[1]).abs() < tolerance,
            "history point {k}: written {got:?}, file {want:?}"
        );
    }
    assert_eq!(pair(&vehicle["origin"]), history[14]);
    // Predicted positions are in the same frame: the first step lies near the origin.
    let first = pair(&vehicle["modes"][0]["positions"][0]);
    let o = history[14];
    assert!(
        (first[0] - o[0]).hypot(first[1] - o[1]) < 50.0,
        "{first:?} vs {o:?}"
    );
}

#[test]
fn highd_history_is_the_recorded_box_centre() {
    let dir = tempfile::tempdir().unwrap();
    let recordings = dir.path().join("rec");
    let config = mmntp_data::SimulationConfig {
        seed: 2,
        minutes: 0.5,
        ..mmntp_data::SimulationConfig::default()
    };
    mmntp_data::write_synthetic(&recordings, "01", &config).unwrap();
    // The tracks file read as plain CSV: frame, id, upper-left corner x, y, width, height.
    let tracks = recordings.join("01_tracks.csv");
    let mut reader = csv::Reader::from_path(&tracks).unwrap();
    let headers = reader.headers().unwrap().clone();
    let col = |name: &str| headers.iter().position(|h| h == name).unwrap();
    let (cf, ci, cx, cy, cw, ch) = (
        col("frame"),
        col("id"),
        col("x"),
        col("y"),
        col("width"),
        col("height"),
    );
    let mut centres: std::collections::BTreeMap<(u32, i64), [f64; 2]> = Default::default();
    for record in reader.records() {
        let r = record.unwrap();
        let num = |c: usize| r[c].parse::<f64>().unwrap();
        centres.insert(
            (r[ci].parse().unwrap(), r[cf].parse().unwrap()),
            [num(cx) + num(cw) / 2.0, num(cy) + num(ch) / 2.0],
        );
    }
    // A vehicle with 3 s of history at a 5 Hz step frame (every 5th frame at 25 Hz).
    let (&(id, first), _) = centres.iter().next().unwrap();
    let frame = (first + 14 * 5 + 4) / 5 * 5 + 5;
    let expected: Vec<[f64; 2]> = (0..15)
        .map(|k| centres[&(id, frame - 5 * (14 - k))])
        .collect();
    let (vehicle, coordinates) = predict(dir.path(), "highd", &recordings, frame, id);
    assert_eq!(coordinates["unit"], "m");
    assert_history(&vehicle, &expected, 1e-3);
    assert!(vehicle.get("history_orientation_rad").is_none());
}

/// NGSIM text layout (18 columns, feet), three vehicles on two lanes at 10 Hz for 7 s; the
/// third drifts from lane 1 towards lane 2.
fn ngsim_rows() -> (String, Vec<(u32, i64, f64, f64)>) {
    let mut text = String::new();
    let mut positions = Vec::new();
    for (id, lane, x0, y0, drift) in [
        (1u32, 1, 6.0, 100.0, 0.0),
        (2, 2, 18.0, 140.0, 0.0),
        (3, 1, 5.5, 60.0, 0.05),
    ] {
        for k in 0..71i64 {
            let frame = 100 + k;
            let local_x: f64 = x0 + drift * k as f64;
            let local_y = y0 + 3.1 * k as f64;
            positions.push((id, frame, local_x, local_y));
            text += &format!(
                "{id} {frame} 71 {} {local_x:.3} {local_y:.3} {:.3} {:.3} 15.0 6.0 2 31.00 0.00 {lane} 0 0 0.00 0.00\n",
                1_118_846_979_700i64 + 100 * k,
                6_451_137.0 + local_x,
                1_873_344.0 + local_y,
            );
        }
    }
    (text, positions)
}

#[test]
fn ngsim_history_is_local_x_and_local_y_in_feet() {
    let dir = tempfile::tempdir().unwrap();
    let (text, rows) = ngsim_rows();
    let file = dir.path().join("trajectories.txt");
    std::fs::write(&file, text).unwrap();
    for (vehicle, frame) in [(1u32, 150i64), (3, 170)] {
        let expected: Vec<[f64; 2]> = (0..15)
            .map(|k| {
                let f = frame - 2 * (14 - k);
                let &(_, _, x, y) = rows.iter().find(|r| r.0 == vehicle && r.1 == f).unwrap();
                [x, y]
            })
            .collect();
        let (v, coordinates) = predict(dir.path(), "ngsim", &file, frame, vehicle);
        assert_eq!(coordinates["unit"], "ft");
        assert!(coordinates["description"]
            .as_str()
            .unwrap()
            .contains("Local_X, Local_Y"));
        // The file writes 3 decimals.
        assert_history(&v, &expected, 1e-6);
    }
}

/// States of one obstacle read from the XML: time -> (x, y, orientation).
type States = std::collections::BTreeMap<i64, (f64, f64, f64)>;

fn child<'a>(node: roxmltree::Node<'a, 'a>, path: &[&str]) -> Option<roxmltree::Node<'a, 'a>> {
    let mut n = node;
    for name in path {
        n = n.children().find(|c| c.has_tag_name(*name))?;
    }
    Some(n)
}

fn number(node: roxmltree::Node, path: &[&str]) -> Option<f64> {
    child(node, path)?.text()?.trim().parse().ok()
}

/// Every dynamic obstacle's states (CommonRoad 2020a `dynamicObstacle`).
fn xml_states(text: &str) -> Vec<(u32, States)> {
    let doc = roxmltree::Document::parse(text).unwrap();
    doc.root_element()
        .children()
        .filter(|n| n.has_tag_name("dynamicObstacle"))
        .map(|o| {
            let id = o.attribute("id").unwrap().parse().unwrap();
            let mut states = States::new();
            let initial = child(o, &["initialState"]).into_iter();
            let trajectory = child(o, &["trajectory"])
                .into_iter()
                .flat_map(|t| t.children().filter(|c| c.has_tag_name("state")));
            for st in initial.chain(trajectory) {
                let time = number(st, &["time", "exact"]).unwrap() as i64;
                states.insert(
                    time,
                    (
                        number(st, &["position", "point", "x"]).unwrap(),
                        number(st, &["position", "point", "y"]).unwrap(),
                        number(st, &["orientation", "exact"]).unwrap(),
                    ),
                );
            }
            (id, states)
        })
        .collect()
}

/// Predicts obstacle `id` at the last even time step with 15 steps of 0.2 s before it and
/// checks positions and orientations against the XML's states.
fn check_commonroad(dir: &Path, file: &Path, id: u32, states: &States) {
    let last = *states.keys().next_back().unwrap();
    let frame = last - last.rem_euclid(2);
    let expected: Vec<[f64; 2]> = (0..15)
        .map(|k| {
            let (x, y, _) = states[&(frame - 2 * (14 - k))];
            [x, y]
        })
        .collect();
    let (v, coordinates) = predict(dir, "commonroad", file, frame, id);
    assert_eq!(coordinates["unit"], "m");
    assert_history(&v, &expected, 1e-6);
    let orientations = v["history_orientation_rad"].as_array().unwrap();
    assert_eq!(orientations.len(), 15);
    for (k, o) in orientations.iter().enumerate() {
        let want = states[&(frame - 2 * (14 - k as i64))].2;
        let got = o.as_f64().unwrap();
        assert_eq!(
            got, want,
            "step {k}: orientation {got} vs the file's {want}"
        );
    }
    let predicted = v["modes"][0]["orientations_rad"].as_array().unwrap();
    assert_eq!(predicted.len(), 25);
}

/// Two 3.5 m lanes 400 m long heading 0.6 rad from the scenario's x axis, shifted away from
/// the origin, so that rotation, flip and shift all matter.
fn rotated_scenario() -> String {
    let h: f64 = 0.6;
    let (u, n) = ((h.cos(), h.sin()), (-h.sin(), h.cos()));
    let at = |along: f64, left: f64| {
        (
            100.0 + along * u.0 + left * n.0,
            -50.0 + along * u.1 + left * n.1,
        )
    };
    let bound = |name: &str, left: f64| {
        let points: String = [0.0, 200.0, 400.0]
            .iter()
            .map(|&a| {
                let (x, y) = at(a, left);
                format!("<point><x>{x}</x><y>{y}</y></point>")
            })
            .collect();
        format!("<{name}>{points}</{name}>")
    };
    let mut body = format!(
        "<lanelet id=\"1\">{}{}<adjacentRight ref=\"2\" drivingDir=\"same\"/></lanelet>\n\
         <lanelet id=\"2\">{}{}<adjacentLeft ref=\"1\" drivingDir=\"same\"/></lanelet>\n",
        bound("leftBound", 3.5),
        bound("rightBound", 0.0),
        bound("leftBound", 0.0),
        bound("rightBound", -3.5),
    );
    // Vehicle 5 in the right lane at 12 m/s; vehicle 6 in the left lane at 10 m/s, turned
    // slightly towards the right lane and drifting into it.
    for (id, left0, speed, drift, turn) in
        [(5, -1.75, 12.0, 0.0, 0.0), (6, 1.75, 10.0, -0.03, -0.02)]
    {
        let state = |tag: &str, t: i64| {
            let (x, y) = at(20.0 + speed * 0.1 * t as f64, left0 + drift * t as f64);
            format!(
                "<{tag}><position><point><x>{x}</x><y>{y}</y></point></position>\
                 <orientation><exact>{}</exact></orientation><time><exact>{t}</exact></time>\
                 <velocity><exact>{speed}</exact></velocity></{tag}>\n",
                h + turn
            )
        };
        body += &format!(
            "<dynamicObstacle id=\"{id}\"><type>car</type><shape><rectangle><length>4.5</length>\
             <width>1.8</width></rectangle></shape>\n{}<trajectory>\n",
            state("initialState", 0)
        );
        for t in 1..=50 {
            body += &state("state", t);
        }
        body += "</trajectory></dynamicObstacle>\n";
    }
    format!(
        "<?xml version=\"1.0\"?>\n<commonRoad benchmarkID=\"ROT-1\" commonRoadVersion=\"2020a\" \
         timeStepSize=\"0.1\">\n{body}</commonRoad>\n"
    )
}

#[test]
fn commonroad_history_is_the_scenario_position_and_orientation() {
    let dir = tempfile::tempdir().unwrap();
    let text = rotated_scenario();
    let file = dir.path().join("rotated.xml");
    std::fs::write(&file, &text).unwrap();
    for (id, states) in xml_states(&text) {
        check_commonroad(dir.path(), &file, id, &states);
    }
}

#[test]
fn commonroad_real_us101_scenes_keep_their_coordinates() {
    let base = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/data/real/commonroad_ngsim_us101"
    );
    if !Path::new(base).is_dir() {
        mmntp_io::report_skip(&format!(
            "{base} is absent (no real CommonRoad scenes to check)"
        ));
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let mut checked = 0;
    for name in ["USA_US101-3_4_T-1.xml", "USA_US101-4_1_T-1.xml"] {
        let file = Path::new(base).join(name);
        let text = std::fs::read_to_string(&file)
            .unwrap_or_else(|e| panic!("{}: {e} (the folder exists)", file.display()));
        // The obstacle with the most states whose states are contiguous and moving.
        let mut obstacles = xml_states(&text);
        obstacles.retain(|(_, st)| {
            st.len() >= 40 && st.keys().zip(st.keys().skip(1)).all(|(a, b)| b - a == 1)
        });
        obstacles.sort_by_key(|(id, st)| (std::cmp::Reverse(st.len()), *id));
        assert!(
            !obstacles.is_empty(),
            "{name}: no obstacle with 4 s of states"
        );
        for (id, states) in obstacles.iter().take(2) {
            check_commonroad(dir.path(), &file, *id, states);
            checked += 1;
        }
    }
    assert_eq!(checked, 4);
}
