//! CommonRoad reader: the four real US-101 scenarios (counts from the data README), a
//! hand-made scenario worked by hand, and bad input.

use std::path::{Path, PathBuf};

use mmntp_data::commonroad::Side;
use mmntp_data::{read_commonroad, DataError, DrivingDirection, Neighbour, Recording};

/// Every change of lane id: (track id, side, frame of the new lane). On the lower
/// carriageway (travel +x, image y down) the driver's right is +y, i.e. a larger lane index.
fn lane_changes(rec: &Recording) -> Vec<(u32, Side, i64)> {
    let mut out = Vec::new();
    for t in &rec.tracks {
        assert_eq!(t.direction, DrivingDirection::Lower);
        for i in 1..t.len() {
            let (a, b) = (t.lane_id[i - 1], t.lane_id[i]);
            if a != b {
                out.push((
                    t.id,
                    if b > a { Side::Right } else { Side::Left },
                    t.frame[i],
                ));
            }
        }
    }
    out
}

fn real(name: &str) -> Option<PathBuf> {
    let base = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data"));
    if !base.is_dir() {
        mmntp_io::report_skip(&format!("{} is absent", base.display()));
        return None;
    }
    Some(base.join("real/commonroad_ngsim_us101").join(name))
}

/// `adjacent`: the README's lane changes (moves into the lanelet named `adjacentLeft/Right`);
/// `unlinked`: further lane-id changes into lanelets the map does not link (ramps).
fn check_real(
    name: &str,
    vehicles: usize,
    rows: usize,
    adjacent: &[(u32, Side)],
    unlinked: &[(u32, Side, i64, i64)],
    outside: usize,
) {
    let Some(path) = real(name) else { return };
    let reading = read_commonroad(&path).unwrap();
    let rec = &reading.recording;
    assert_eq!(rec.frame_rate, 10.0, "{name}");
    assert_eq!(rec.tracks.len(), vehicles, "{name}");
    assert_eq!(rec.rows(), rows, "{name}");
    let linked: Vec<(u32, Side)> = reading
        .lane_changes
        .iter()
        .filter_map(|m| m.adjacency.map(|side| (m.track, side)))
        .collect();
    assert_eq!(linked, adjacent, "{name}");
    let others: Vec<(u32, Side, i64, i64)> = reading
        .lane_changes
        .iter()
        .filter(|m| m.adjacency.is_none())
        .map(|m| {
            let side = if m.to_lane_id > m.from_lane_id {
                Side::Right
            } else {
                Side::Left
            };
            (m.track, side, m.from_lanelet, m.to_lanelet)
        })
        .collect();
    assert_eq!(others, unlinked, "{name}");
    // The lane-id changes of the model are exactly these moves, and an adjacency-named move
    // goes the way the lane ids do (left = smaller id on the lower carriageway).
    let from_ids: Vec<(u32, Side, i64)> = lane_changes(rec);
    let from_moves: Vec<(u32, Side, i64)> = reading
        .lane_changes
        .iter()
        .map(|m| {
            (
                m.track,
                if m.to_lane_id > m.from_lane_id {
                    Side::Right
                } else {
                    Side::Left
                },
                m.frame,
            )
        })
        .collect();
    assert_eq!(from_ids, from_moves, "{name}");
    assert_eq!(reading.states_outside_lanelets, outside, "{name}");
    // The geometric lane order agrees with the map's adjacency: an `adjacentLeft`
    // (same direction) lanelet is in the lane just left (one id lower).
    let lane_of = |lanelet: i64| {
        reading
            .lanes
            .iter()
            .position(|l| l.contains(&lanelet))
            .unwrap()
    };
    let text = std::fs::read_to_string(&path).unwrap();
    let doc = roxmltree::Document::parse(&text).unwrap();
    let mut checked = 0;
    for lanelet in doc
        .root_element()
        .children()
        .filter(|c| c.has_tag_name("lanelet"))
    {
        let id: i64 = lanelet.attribute("id").unwrap().parse().unwrap();
        for (tag, step) in [("adjacentLeft", -1i64), ("adjacentRight", 1)] {
            if let Some(a) = lanelet.children().find(|c| c.has_tag_name(tag)) {
                if a.attribute("drivingDir") == Some("same") {
                    let other: i64 = a.attribute("ref").unwrap().parse().unwrap();
                    assert_eq!(
                        lane_of(other) as i64,
                        lane_of(id) as i64 + step,
                        "{name}: {id} {tag} {other}"
                    );
                    checked += 1;
                }
            }
        }
    }
    assert!(checked >= 8, "{name}: {checked}");
    // Every lane id names a lane between two markings, and every centre is on the road
    // within a lane width (the markings are straight-line estimates).
    let markings = &rec.lower_lane_markings;
    assert_eq!(markings.len(), reading.lanes.len() + 1, "{name}");
    // US-101 lanes are 12 ft (3.66 m) wide by design; the estimates land within 0.6 m.
    assert!(
        markings
            .windows(2)
            .all(|w| (3.1..4.2).contains(&(w[1] - w[0]))),
        "{name}: {markings:?}"
    );
    for t in &rec.tracks {
        assert!(t.frame.windows(2).all(|w| w[1] == w[0] + 1));
        for i in 0..t.len() {
            let lane = rec
                .lane_index(DrivingDirection::Lower, t.lane_id[i])
                .unwrap();
            let (cx, cy) = t.centre(i);
            assert!(cx > -50.0);
            assert!(
                cy > markings[lane] - 2.0 && cy < markings[lane + 1] + 2.0,
                "{name}: track {} row {i}: y {cy} lane {lane} {markings:?}",
                t.id
            );
            // Travel is +x: NGSIM US-101 traffic never reverses.
            assert!(t.x_velocity[i] >= -0.5, "{name}: {}", t.x_velocity[i]);
        }
    }
}

// Counts from shared/data/real/README.md (vehicles, state rows, lane changes found, states
// outside every lanelet).
#[test]
fn real_us101_3_4() {
    check_real(
        "USA_US101-3_4_T-1.xml",
        34,
        1985,
        &[(394, Side::Left), (397, Side::Right)],
        &[],
        0,
    );
}

#[test]
fn real_us101_4_1() {
    // Vehicle 389 also drives from lanelet 12 into 15, a lanelet right of it that converges
    // and is only linked (as adjacentRight of 13) further on: a move right in the model that
    // the README's adjacency count leaves out.
    check_real(
        "USA_US101-4_1_T-1.xml",
        22,
        1271,
        &[(373, Side::Right)],
        &[(389, Side::Right, 12, 15)],
        0,
    );
}

#[test]
fn real_us101_5_1() {
    check_real("USA_US101-5_1_T-1.xml", 25, 1619, &[], &[], 0);
}

#[test]
fn real_us101_32_1_2018b() {
    // Vehicle 367 leaves lanelet 20 through the gap to the unlinked ramp lanelet 17 (time
    // steps 18-21 are the 4 states outside every lanelet): again a move right in the model.
    check_real(
        "USA_US101-32_1_T-1.xml",
        14,
        420,
        &[],
        &[(367, Side::Right, 20, 17)],
        4,
    );
}

// ---------------------------------------------------------------- hand-made scenario

/// Two 3.5 m lanes heading north (+y in CommonRoad's y-up frame): lanelet 1 is the left lane
/// (x in [-3.5, 0]), lanelet 2 the right lane (x in [0, 3.5]); 100 m long.
fn lanelets() -> String {
    let bound = |name: &str, x: f64| {
        format!("<{name}><point><x>{x}</x><y>0</y></point><point><x>{x}</x><y>50</y></point><point><x>{x}</x><y>100</y></point></{name}>")
    };
    format!(
        "<lanelet id=\"1\">{}{}<adjacentRight ref=\"2\" drivingDir=\"same\"/></lanelet>\n\
         <lanelet id=\"2\">{}{}<adjacentLeft ref=\"1\" drivingDir=\"same\"/></lanelet>\n",
        bound("leftBound", -3.5),
        bound("rightBound", 0.0),
        bound("leftBound", 0.0),
        bound("rightBound", 3.5),
    )
}

fn state(tag: &str, t: i64, x: f64, y: f64, orientation: f64, speed: f64) -> String {
    format!("<{tag}><position><point><x>{x}</x><y>{y}</y></point></position><orientation><exact>{orientation}</exact></orientation><time><exact>{t}</exact></time><velocity><exact>{speed}</exact></velocity></{tag}>\n")
}

fn obstacle(id: u32, states: &[(f64, f64, f64)], orientation: f64, speed: f64) -> String {
    let mut s = format!("<dynamicObstacle id=\"{id}\"><type>car</type><shape><rectangle><length>4</length><width>2</width></rectangle></shape>\n");
    s += &state(
        "initialState",
        0,
        states[0].0,
        states[0].1,
        orientation,
        speed,
    );
    s += "<trajectory>\n";
    for (t, &(x, y, _)) in states.iter().enumerate().skip(1) {
        s += &state("state", t as i64, x, y, orientation, speed);
    }
    s += "</trajectory></dynamicObstacle>\n";
    s
}

fn scenario(body: &str) -> String {
    format!("<?xml version=\"1.0\"?>\n<commonRoad benchmarkID=\"HAND-1\" commonRoadVersion=\"2020a\" timeStepSize=\"0.1\">\n{body}</commonRoad>\n")
}

fn write(dir: &tempfile::TempDir, name: &str, text: &str) -> PathBuf {
    let p = dir.path().join(name);
    std::fs::write(&p, text).unwrap();
    p
}

const NORTH: f64 = std::f64::consts::FRAC_PI_2;

fn hand_made() -> String {
    let mut body = lanelets();
    // Vehicle 7: right lane centre (x = 1.75), y = 10, 11, 12.
    body += &obstacle(
        7,
        &[(1.75, 10.0, 0.0), (1.75, 11.0, 0.0), (1.75, 12.0, 0.0)],
        NORTH,
        10.0,
    );
    // Vehicle 8: from the right lane to the left one at y = 30.
    body += &obstacle(
        8,
        &[(1.0, 30.0, 0.0), (-0.5, 31.0, 0.0), (-1.0, 32.0, 0.0)],
        NORTH + 0.1,
        10.0,
    );
    // Vehicle 9: left lane, next to vehicle 7.
    body += &obstacle(
        9,
        &[(-1.75, 11.0, 0.0), (-1.75, 12.0, 0.0), (-1.75, 13.0, 0.0)],
        NORTH,
        10.0,
    );
    scenario(&body)
}

#[test]
fn hand_made_scenario_maps_into_the_lower_carriageway() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(&dir, "hand.xml", &hand_made());
    let reading = read_commonroad(&p).unwrap();
    let rec = &reading.recording;
    assert_eq!(reading.benchmark_id, "HAND-1");
    assert_eq!(reading.version, "2020a");
    assert!((reading.travel_heading - NORTH).abs() < 1e-12);
    assert_eq!(reading.lanes, vec![vec![1], vec![2]]);
    // Rotating by -90 degrees: along = y, left = -x; origin at along 0 and the leftmost
    // marking (left = 3.5); image y = 3.5 - left = 3.5 + x. Markings x = -3.5, 0, 3.5.
    assert_eq!(rec.lower_lane_markings, vec![0.0, 3.5, 7.0]);
    let v7 = &rec.tracks[0];
    assert_eq!((v7.id, v7.frame.clone()), (7, vec![0, 1, 2]));
    // Centre (along 10, image y 5.25), 4 x 2 box: corner (8, 4.25).
    assert!((v7.x[0] - 8.0).abs() < 1e-9 && (v7.y[0] - 4.25).abs() < 1e-9);
    assert_eq!(v7.lane_id, vec![3, 3, 3]);
    assert!((v7.x_velocity[0] - 10.0).abs() < 1e-9 && v7.y_velocity[0].abs() < 1e-9);

    let v8 = &rec.tracks[1];
    assert_eq!(v8.lane_id, vec![3, 2, 2]);
    // Heading 0.1 rad left of travel: along 10 cos 0.1, and the left component is -y.
    assert!((v8.x_velocity[0] - 10.0 * 0.1f64.cos()).abs() < 1e-9);
    assert!((v8.y_velocity[0] + 10.0 * 0.1f64.sin()).abs() < 1e-9);
    assert!(v8.y[2] < v8.y[0]);
    assert_eq!(
        reading.lane_changes,
        vec![mmntp_data::LaneletMove {
            track: 8,
            frame: 1,
            from_lanelet: 2,
            to_lanelet: 1,
            from_lane_id: 3,
            to_lane_id: 2,
            adjacency: Some(Side::Left),
        }]
    );

    // Frame 0: v7 box along [8, 12], v9 [9, 13] on v7's left: alongside both ways.
    assert_eq!(v7.neighbours[0][Neighbour::LeftAlongside as usize], 9);
    assert_eq!(
        rec.tracks[2].neighbours[0][Neighbour::RightAlongside as usize],
        7
    );
    // v8 (along 30) is ahead of v7 in the right lane at frame 0.
    assert_eq!(v7.neighbours[0][Neighbour::Preceding as usize], 8);
    assert_eq!(reading.states_outside_lanelets, 0);
}

#[test]
fn bad_scenarios_give_located_errors() {
    let dir = tempfile::tempdir().unwrap();
    let good = hand_made();

    let p = write(&dir, "broken.xml", &good.replacen("</lanelet>", "", 1));
    match read_commonroad(&p) {
        Err(DataError::Xml { path, line, .. }) => assert_eq!((path, line > 1), (p.clone(), true)),
        other => panic!("{other:?}"),
    }

    let without_lanelets = scenario(&obstacle(
        7,
        &[(1.75, 10.0, 0.0), (1.75, 11.0, 0.0)],
        NORTH,
        10.0,
    ));
    let p = write(&dir, "nolanes.xml", &without_lanelets);
    assert!(matches!(
        read_commonroad(&p),
        Err(DataError::Inconsistent { .. })
    ));

    // Velocity missing from the first trajectory state of vehicle 7 (line 8 of the file:
    // declaration, root, two lanelets, obstacle header, initialState, trajectory, state).
    let text = good.replacen(
        "<velocity><exact>10</exact></velocity></state>",
        "</state>",
        1,
    );
    let p = write(&dir, "novel.xml", &text);
    match read_commonroad(&p) {
        Err(DataError::XmlContent {
            line,
            element,
            message,
            ..
        }) => {
            assert_eq!((line, element.as_str()), (8, "state"));
            assert!(message.contains("<velocity>"), "{message}");
        }
        other => panic!("{other:?}"),
    }

    let p = write(
        &dir,
        "nan.xml",
        &good.replacen("<x>1.75</x>", "<x>NaN</x>", 1),
    );
    match read_commonroad(&p) {
        Err(e @ DataError::XmlContent { .. }) => assert!(
            e.to_string().contains("`NaN` is not a finite number"),
            "{e}"
        ),
        other => panic!("{other:?}"),
    }

    let p = write(
        &dir,
        "nostep.xml",
        &good.replace(" timeStepSize=\"0.1\"", ""),
    );
    assert!(matches!(
        read_commonroad(&p),
        Err(DataError::XmlContent { line: 2, .. })
    ));

    // Time step 1 written twice for vehicle 9.
    let mut body = lanelets();
    let mut v = obstacle(
        9,
        &[(-1.75, 11.0, 0.0), (-1.75, 12.0, 0.0), (-1.75, 13.0, 0.0)],
        NORTH,
        10.0,
    );
    v = v.replace(
        "<time><exact>2</exact></time>",
        "<time><exact>1</exact></time>",
    );
    body += &v;
    let p = write(&dir, "dup.xml", &scenario(&body));
    match read_commonroad(&p) {
        Err(DataError::DuplicateFrame {
            vehicle,
            frame,
            row,
            first_row,
            ..
        }) => {
            assert_eq!((vehicle, frame, first_row, row), (9, 1, 8, 9));
        }
        other => panic!("{other:?}"),
    }

    let p = write(&dir, "empty.xml", "");
    assert!(matches!(read_commonroad(&p), Err(DataError::Xml { .. })));
}
