//! The lanelets of a Lanelet2 map (OSM XML), projected into an exiD recording's local frame.

use std::collections::HashMap;
use std::path::Path;

use roxmltree::{Document, Node};

use super::utm::utm_forward;
use crate::error::{DataError, Result};

/// A lanelet's bounds in the local frame (UTM minus the recording's origin, y up), both
/// running in the driving direction with the right bound on the right.
#[derive(Debug, Clone, PartialEq)]
pub struct MapLanelet {
    pub id: i64,
    pub left: Vec<(f64, f64)>,
    pub right: Vec<(f64, f64)>,
}

/// Reads every `relation` tagged `type=lanelet`. Nodes are projected with UTM zone `zone`
/// (32 for exiD) and shifted by `utm_origin` (`xUtmOrigin`, `yUtmOrigin`).
pub fn read_lanelet2_map(path: &Path, utm_origin: (f64, f64), zone: u8) -> Result<Vec<MapLanelet>> {
    let text = crate::cells::read_text(path)?;
    crate::commonroad::check_depth(path, &text)?;
    let doc = Document::parse(&text).map_err(|e| DataError::Xml {
        path: path.to_path_buf(),
        line: e.pos().row,
        column: e.pos().col,
        message: e.to_string(),
    })?;
    let error = |node: Node, message: String| DataError::XmlContent {
        path: path.to_path_buf(),
        line: doc.text_pos_at(node.range().start).row,
        element: node.tag_name().name().to_string(),
        message,
    };
    let attribute = |node: Node, name: &str| -> Result<f64> {
        let raw = node
            .attribute(name)
            .ok_or_else(|| error(node, format!("missing attribute `{name}`")))?;
        raw.trim()
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| error(node, format!("`{name}` = `{raw}` is not a finite number")))
    };
    let id_of = |node: Node, name: &str| -> Result<i64> {
        let raw = node
            .attribute(name)
            .ok_or_else(|| error(node, format!("missing attribute `{name}`")))?;
        raw.trim()
            .parse::<i64>()
            .map_err(|_| error(node, format!("`{name}` = `{raw}` is not an integer")))
    };

    let root = doc.root_element();
    let mut nodes: HashMap<i64, (f64, f64)> = HashMap::new();
    let mut ways: HashMap<i64, Node> = HashMap::new();
    for element in root.children().filter(Node::is_element) {
        match element.tag_name().name() {
            "node" => {
                let (lat, lon) = (attribute(element, "lat")?, attribute(element, "lon")?);
                let (east, north) = utm_forward(lat, lon, zone);
                nodes.insert(
                    id_of(element, "id")?,
                    (east - utm_origin.0, north - utm_origin.1),
                );
            }
            "way" => {
                ways.insert(id_of(element, "id")?, element);
            }
            _ => {}
        }
    }
    let way_points = |way: Node| -> Result<Vec<(f64, f64)>> {
        way.children()
            .filter(|c| c.has_tag_name("nd"))
            .map(|nd| {
                let r = id_of(nd, "ref")?;
                nodes
                    .get(&r)
                    .copied()
                    .ok_or_else(|| error(nd, format!("node {r} is not in the map")))
            })
            .collect()
    };

    let mut lanelets = Vec::new();
    for relation in root.children().filter(|c| c.has_tag_name("relation")) {
        let is_lanelet = relation.children().any(|t| {
            t.has_tag_name("tag")
                && t.attribute("k") == Some("type")
                && t.attribute("v") == Some("lanelet")
        });
        if !is_lanelet {
            continue;
        }
        let bound = |role: &str| -> Result<Vec<(f64, f64)>> {
            let member = relation
                .children()
                .find(|m| m.has_tag_name("member") && m.attribute("role") == Some(role))
                .ok_or_else(|| error(relation, format!("lanelet has no `{role}` member")))?;
            let r = id_of(member, "ref")?;
            let way = ways
                .get(&r)
                .ok_or_else(|| error(member, format!("way {r} is not in the map")))?;
            let points = way_points(*way)?;
            if points.len() < 2 {
                return Err(error(
                    *way,
                    "a lanelet bound needs at least two nodes".to_string(),
                ));
            }
            Ok(points)
        };
        let (mut left, mut right) = (bound("left")?, bound("right")?);
        orient(&mut left, &mut right);
        lanelets.push(MapLanelet {
            id: id_of(relation, "id")?,
            left,
            right,
        });
    }
    if lanelets.is_empty() {
        return Err(DataError::Inconsistent {
            path: path.to_path_buf(),
            message: "the map has no `type=lanelet` relations".to_string(),
        });
    }
    Ok(lanelets)
}

/// Ways may be stored either way round: make the right bound start next to the left
/// bound's start, then make both run so that the right bound is on the right.
fn orient(left: &mut [(f64, f64)], right: &mut [(f64, f64)]) {
    let dist = |a: (f64, f64), b: (f64, f64)| (a.0 - b.0).hypot(a.1 - b.1);
    let (l0, ln) = (left[0], left[left.len() - 1]);
    let (r0, rn) = (right[0], right[right.len() - 1]);
    if dist(l0, r0) + dist(ln, rn) > dist(l0, rn) + dist(ln, r0) {
        right.reverse();
    }
    let (t, across) = (
        (ln.0 - l0.0, ln.1 - l0.1),
        (
            right[0].0 - l0.0 + right[right.len() - 1].0 - ln.0,
            right[0].1 - l0.1 + right[right.len() - 1].1 - ln.1,
        ),
    );
    // y up: a right-hand bound has a negative cross product with the direction of travel.
    if t.0 * across.1 - t.1 * across.0 > 0.0 {
        left.reverse();
        right.reverse();
    }
}
