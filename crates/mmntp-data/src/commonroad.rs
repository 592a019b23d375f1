//! CommonRoad scenario XML (2018b `obstacle`/`role=dynamic`, 2020a `dynamicObstacle`) into
//! the highD model.
//!
//! Conventions (also in the crate README):
//! - The scenario is one carriageway. Its direction of travel is the mean of the lanelets'
//!   centre-line directions (CommonRoad bounds run in the driving direction). The frame is
//!   rotated so travel is `+x` on the [`DrivingDirection::Lower`] carriageway, then `y` is
//!   flipped (CommonRoad is y-up, highD image y points down), so "left of travel" is `-y`.
//!   The origin moves to the smallest longitudinal lanelet coordinate and the leftmost
//!   marking, so road coordinates are non-negative.
//! - Lanes: lanelets joined by one-to-one successor/predecessor links form one lane; lanes
//!   are ordered by the mean lateral position of their centre lines, leftmost first, and get
//!   highD ids 2, 3, ... (no upper carriageway). Markings are the median lateral positions
//!   of the lanes' bounds (a shared marking is the mean of the two lanes' medians), so they
//!   are exact for straight roads and approximate where the road bends.
//! - A state's lane is the lane of the lanelet containing its centre (point in the polygon
//!   of the left bound followed by the reversed right bound; the previous state's lanelet
//!   wins ties). A centre inside no lanelet takes the nearest lanelet's lane and is counted
//!   in [`CommonRoadReading::states_outside_lanelets`].
//! - Positions are the box centre, so the corner is `centre - (length, width) / 2`, the box
//!   kept axis-aligned as in highD. Velocities come from speed and orientation relative to
//!   the direction of travel; accelerations are central differences of those velocities
//!   (2020a's scalar `acceleration` is not used). Track ids are the obstacle ids.
//! - Neighbours are derived geometrically ([`fill_neighbours`]). Obstacle `type` is kept
//!   as written (every NGSIM-derived obstacle is typed `car`, trucks included).

use std::collections::{HashMap, HashSet};
use std::path::Path;

use roxmltree::{Document, Node};

use crate::error::{DataError, Result};
use crate::geometry::{distance_to_polygon, median, point_in_polygon};
use crate::neighbours::fill_neighbours;
use crate::recording::{DrivingDirection, Recording, SourceFormat, Track, VehicleClass};

/// A converted CommonRoad scenario.
#[derive(Debug, Clone)]
pub struct CommonRoadReading {
    pub recording: Recording,
    /// `commonRoadVersion` (`2018b`, `2020a`, ...).
    pub version: String,
    /// `benchmarkID`.
    pub benchmark_id: String,
    /// States whose centre lies in no lanelet (they took the nearest lanelet's lane).
    pub states_outside_lanelets: usize,
    /// Lanelet ids of each lane, leftmost lane first; lane `k` has highD lane id `k + 2`.
    pub lanes: Vec<Vec<i64>>,
    /// Direction of travel in the scenario frame, radians from its x axis.
    pub travel_heading: f64,
    /// The road frame's origin `(along, left)`: the scenario frame rotated by
    /// `-travel_heading`, then shifted by this, gives image `x = along`, `y = -left`
    /// (see [`CommonRoadReading::to_scenario`]).
    pub road_origin: (f64, f64),
    /// Each track's `orientation` per row as the file writes it (radians, scenario frame),
    /// parallel to `recording.tracks`: the image frame's velocities lose it at standstill.
    pub orientations: Vec<Vec<f64>>,
    /// Every move of a vehicle centre into a lanelet of another lane, in track order.
    pub lane_changes: Vec<LaneletMove>,
}

impl CommonRoadReading {
    /// A point of the recording's image frame (a box centre) back in the scenario's own
    /// frame: the inverse of the reader's rotation, flip and shift.
    pub fn to_scenario(&self, x: f64, y: f64) -> (f64, f64) {
        let (along, left) = (x + self.road_origin.0, -y + self.road_origin.1);
        let (s, c) = self.travel_heading.sin_cos();
        (along * c - left * s, along * s + left * c)
    }
}

/// A vehicle centre entering a lanelet of another lane (a change of the track's lane id).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LaneletMove {
    pub track: u32,
    /// First time step in the new lanelet.
    pub frame: i64,
    /// The last lanelet that contained the centre before, and the new one.
    pub from_lanelet: i64,
    pub to_lanelet: i64,
    pub from_lane_id: i32,
    pub to_lane_id: i32,
    /// Whether the scenario names the new lanelet as the old one's `adjacentLeft` or
    /// `adjacentRight` (same driving direction); `None` for moves between lanelets that the
    /// map does not link, such as into a converging ramp lanelet.
    pub adjacency: Option<Side>,
}

/// The driver's side.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Side {
    Left,
    Right,
}

/// Deepest element nesting accepted; a CommonRoad scenario nests about 6 deep. roxmltree
/// parses recursively, so a document nested 100,000 deep would overflow the stack: the
/// depth is bounded on the raw text before it is parsed.
pub const MAX_XML_DEPTH: usize = 256;

/// Refuses `text` when its elements nest deeper than [`MAX_XML_DEPTH`] (a conservative scan:
/// open tags count up, closing and self-closing tags down; comments, CDATA, declarations
/// and processing instructions are skipped).
pub(crate) fn check_depth(path: &Path, text: &str) -> Result<()> {
    let bytes = text.as_bytes();
    let mut depth = 0usize;
    let mut i = 0;
    let mut line = 1;
    while let Some(off) = bytes[i..].iter().position(|&b| b == b'<') {
        line += bytes[i..i + off].iter().filter(|&&b| b == b'\n').count();
        i += off;
        let rest = &bytes[i..];
        let skip_to = |end: &[u8]| {
            rest.windows(end.len())
                .position(|w| w == end)
                .map_or(rest.len(), |p| p + end.len())
        };
        let len = if rest.starts_with(b"<!--") {
            skip_to(b"-->")
        } else if rest.starts_with(b"<![CDATA[") {
            skip_to(b"]]>")
        } else if rest.starts_with(b"<?") {
            skip_to(b"?>")
        } else if rest.starts_with(b"<!") {
            skip_to(b">")
        } else {
            let end = skip_to(b">");
            if rest.starts_with(b"</") {
                depth = depth.saturating_sub(1);
            } else if !rest[..end].ends_with(b"/>") {
                depth += 1;
                if depth > MAX_XML_DEPTH {
                    return Err(DataError::Xml {
                        path: path.to_path_buf(),
                        line: line as u32,
                        column: 1,
                        message: format!(
                            "elements nest deeper than {MAX_XML_DEPTH} levels; a scenario \
                             nests a few"
                        ),
                    });
                }
            }
            end
        };
        line += rest[..len].iter().filter(|&&b| b == b'\n').count();
        i += len;
    }
    Ok(())
}

/// Reads one scenario file.
pub fn read_commonroad(path: impl AsRef<Path>) -> Result<CommonRoadReading> {
    let path = path.as_ref();
    let text = crate::cells::read_text(path)?;
    check_depth(path, &text)?;
    let doc = Document::parse(&text).map_err(|e| {
        let pos = e.pos();
        DataError::Xml {
            path: path.to_path_buf(),
            line: pos.row,
            column: pos.col,
            message: e.to_string(),
        }
    })?;
    Scenario { path, doc: &doc }.convert()
}

struct Lanelet {
    id: i64,
    left: Vec<(f64, f64)>,
    right: Vec<(f64, f64)>,
    polygon: Vec<(f64, f64)>,
    successors: Vec<i64>,
    predecessors: Vec<i64>,
    /// Same-direction neighbours only.
    adjacent_left: Option<i64>,
    adjacent_right: Option<i64>,
}

struct State {
    time: i64,
    position: (f64, f64),
    orientation: f64,
    speed: f64,
    /// Byte offset of the element; turned into a line only for errors, since
    /// `text_pos_at` scans the text from the start.
    offset: usize,
}

struct Obstacle {
    id: u32,
    class: VehicleClass,
    length: f64,
    width: f64,
    states: Vec<State>,
}

struct Scenario<'a, 'input> {
    path: &'a Path,
    doc: &'a Document<'input>,
}

impl<'input> Scenario<'_, 'input> {
    fn line(&self, node: Node) -> u32 {
        self.doc.text_pos_at(node.range().start).row
    }

    fn content_error(&self, node: Node, message: impl Into<String>) -> DataError {
        DataError::XmlContent {
            path: self.path.to_path_buf(),
            line: self.line(node),
            element: node.tag_name().name().to_string(),
            message: message.into(),
        }
    }

    fn child<'b>(&self, node: Node<'b, 'input>, name: &str) -> Result<Node<'b, 'input>> {
        node.children()
            .find(|c| c.has_tag_name(name))
            .ok_or_else(|| self.content_error(node, format!("missing <{name}>")))
    }

    /// The text of a nested element path, parsed as a finite number.
    fn number(&self, node: Node, names: &[&str]) -> Result<f64> {
        let mut at = node;
        for name in names {
            at = self.child(at, name)?;
        }
        let text = at.text().unwrap_or("").trim();
        text.parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| self.content_error(at, format!("`{text}` is not a finite number")))
    }

    fn id(&self, node: Node) -> Result<i64> {
        let raw = node
            .attribute("id")
            .ok_or_else(|| self.content_error(node, "missing attribute `id`"))?;
        raw.trim()
            .parse()
            .map_err(|_| self.content_error(node, format!("id `{raw}` is not an integer")))
    }

    fn reference(&self, node: Node) -> Result<i64> {
        let raw = node
            .attribute("ref")
            .ok_or_else(|| self.content_error(node, "missing attribute `ref`"))?;
        raw.trim()
            .parse()
            .map_err(|_| self.content_error(node, format!("ref `{raw}` is not an integer")))
    }

    fn points(&self, bound: Node) -> Result<Vec<(f64, f64)>> {
        let points = bound
            .children()
            .filter(|c| c.has_tag_name("point"))
            .map(|p| Ok((self.number(p, &["x"])?, self.number(p, &["y"])?)))
            .collect::<Result<Vec<_>>>()?;
        if points.len() < 2 {
            return Err(self.content_error(bound, "a bound needs at least two points"));
        }
        Ok(points)
    }

    fn lanelet(&self, node: Node) -> Result<Lanelet> {
        let left = self.points(self.child(node, "leftBound")?)?;
        let right = self.points(self.child(node, "rightBound")?)?;
        let refs = |name: &str| -> Result<Vec<i64>> {
            node.children()
                .filter(|c| c.has_tag_name(name))
                .map(|c| self.reference(c))
                .collect()
        };
        let polygon = left.iter().chain(right.iter().rev()).copied().collect();
        let adjacent = |name: &str| -> Result<Option<i64>> {
            match node.children().find(|c| c.has_tag_name(name)) {
                Some(a) if a.attribute("drivingDir").map(str::trim) == Some("same") => {
                    Ok(Some(self.reference(a)?))
                }
                _ => Ok(None),
            }
        };
        Ok(Lanelet {
            adjacent_left: adjacent("adjacentLeft")?,
            adjacent_right: adjacent("adjacentRight")?,
            id: self.id(node)?,
            successors: refs("successor")?,
            predecessors: refs("predecessor")?,
            left,
            right,
            polygon,
        })
    }

    fn state(&self, node: Node) -> Result<State> {
        let time_node = self.child(node, "time")?;
        let time = self.number(time_node, &["exact"])?;
        if time.fract() != 0.0 {
            return Err(
                self.content_error(time_node, format!("time {time} is not an integer step"))
            );
        }
        Ok(State {
            time: time as i64,
            position: (
                self.number(node, &["position", "point", "x"])?,
                self.number(node, &["position", "point", "y"])?,
            ),
            orientation: self.number(node, &["orientation", "exact"])?,
            speed: self.number(node, &["velocity", "exact"])?,
            offset: node.range().start,
        })
    }

    fn obstacle(&self, node: Node) -> Result<Obstacle> {
        let raw_id = self.id(node)?;
        let id = u32::try_from(raw_id)
            .ok()
            .filter(|&i| i != 0)
            .ok_or_else(|| {
                self.content_error(node, format!("obstacle id {raw_id} is not in 1..2^32 (0 means \"none\" in the highD model)"))
            })?;
        let class = node
            .children()
            .find(|c| c.has_tag_name("type"))
            .and_then(|t| t.text())
            .map_or(VehicleClass::Other, VehicleClass::parse);
        let rectangle = self.child(self.child(node, "shape")?, "rectangle")?;
        let length = self.number(rectangle, &["length"])?;
        let width = self.number(rectangle, &["width"])?;
        if length <= 0.0 || width <= 0.0 {
            return Err(self.content_error(rectangle, "length and width must be positive"));
        }
        let mut states = vec![self.state(self.child(node, "initialState")?)?];
        if let Some(trajectory) = node.children().find(|c| c.has_tag_name("trajectory")) {
            for s in trajectory.children().filter(|c| c.has_tag_name("state")) {
                states.push(self.state(s)?);
            }
        }
        states.sort_by_key(|s| s.time);
        for w in states.windows(2) {
            if w[1].time == w[0].time {
                return Err(DataError::DuplicateFrame {
                    path: self.path.to_path_buf(),
                    row: self.doc.text_pos_at(w[1].offset).row as usize,
                    column: "time".to_string(),
                    vehicle: raw_id,
                    frame: w[1].time,
                    first_row: self.doc.text_pos_at(w[0].offset).row as usize,
                });
            }
            if w[1].time != w[0].time + 1 {
                return Err(self.content_error(
                    node,
                    format!(
                        "time steps jump from {} to {} (line {})",
                        w[0].time,
                        w[1].time,
                        self.doc.text_pos_at(w[1].offset).row
                    ),
                ));
            }
        }
        Ok(Obstacle {
            id,
            class,
            length,
            width,
            states,
        })
    }

    fn convert(&self) -> Result<CommonRoadReading> {
        let root = self.doc.root_element();
        if !root.has_tag_name("commonRoad") {
            return Err(self.content_error(root, "the root element must be <commonRoad>"));
        }
        let step = root
            .attribute("timeStepSize")
            .ok_or_else(|| self.content_error(root, "missing attribute `timeStepSize`"))?;
        let step: f64 = step
            .trim()
            .parse()
            .ok()
            .filter(|s: &f64| s.is_finite() && *s > 0.0)
            .ok_or_else(|| {
                self.content_error(
                    root,
                    format!("timeStepSize `{step}` is not a positive number"),
                )
            })?;

        let lanelets = root
            .children()
            .filter(|c| c.has_tag_name("lanelet"))
            .map(|n| self.lanelet(n))
            .collect::<Result<Vec<_>>>()?;
        if lanelets.is_empty() {
            return Err(DataError::Inconsistent {
                path: self.path.to_path_buf(),
                message: "the scenario has no lanelets, so no lanes".to_string(),
            });
        }
        let obstacles = root
            .children()
            .filter(|c| {
                c.has_tag_name("dynamicObstacle")
                    || (c.has_tag_name("obstacle")
                        && c.children().any(|r| {
                            r.has_tag_name("role") && r.text().map(str::trim) == Some("dynamic")
                        }))
            })
            .map(|n| self.obstacle(n))
            .collect::<Result<Vec<_>>>()?;
        let mut seen = HashSet::new();
        for o in &obstacles {
            if !seen.insert(o.id) {
                return Err(DataError::Inconsistent {
                    path: self.path.to_path_buf(),
                    message: format!("obstacle id {} is used twice", o.id),
                });
            }
        }

        let road = Road::new(self.path, &lanelets)?;
        let mut outside = 0;
        let mut lane_changes = Vec::new();
        let mut tracks = Vec::with_capacity(obstacles.len());
        let orientations = obstacles
            .iter()
            .map(|o| o.states.iter().map(|s| s.orientation).collect())
            .collect();
        for o in &obstacles {
            let mut track = Track::new(o.id, o.length, o.width, o.class, DrivingDirection::Lower);
            let mut previous: Option<usize> = None;
            let mut last_inside: Option<usize> = None;
            for s in &o.states {
                let (lanelet, inside) = road.locate(s.position, previous);
                if !inside {
                    outside += 1;
                }
                let lane = road.lane_of_lanelet[lanelet];
                if let Some(p) = previous.filter(|&p| road.lane_of_lanelet[p] != lane) {
                    let from = last_inside.unwrap_or(p);
                    let (a, b) = (&lanelets[from], &lanelets[lanelet]);
                    lane_changes.push(LaneletMove {
                        track: o.id,
                        frame: s.time,
                        from_lanelet: a.id,
                        to_lanelet: b.id,
                        from_lane_id: road.lane_of_lanelet[p] as i32 + 2,
                        to_lane_id: lane as i32 + 2,
                        adjacency: if a.adjacent_left == Some(b.id) {
                            Some(Side::Left)
                        } else if a.adjacent_right == Some(b.id) {
                            Some(Side::Right)
                        } else {
                            None
                        },
                    });
                }
                if inside {
                    last_inside = Some(lanelet);
                }
                previous = Some(lanelet);
                let (along, left) = road.to_road(s.position);
                let relative = s.orientation - road.heading;
                track.frame.push(s.time);
                track.x.push(along - o.length / 2.0);
                track.y.push(-left - o.width / 2.0);
                track.x_velocity.push(s.speed * relative.cos());
                track.y_velocity.push(-s.speed * relative.sin());
                track.lane_id.push(road.lane_of_lanelet[lanelet] as i32 + 2);
            }
            track.x_acceleration = crate::geometry::central_difference(&track.x_velocity, step);
            track.y_acceleration = crate::geometry::central_difference(&track.y_velocity, step);
            tracks.push(track);
        }
        fill_neighbours(&mut tracks);
        let name = root
            .attribute("benchmarkID")
            .map(str::to_string)
            .or_else(|| {
                self.path
                    .file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
            })
            .unwrap_or_default();
        Ok(CommonRoadReading {
            recording: Recording {
                name: name.clone(),
                source: SourceFormat::CommonRoad,
                frame_rate: 1.0 / step,
                upper_lane_markings: Vec::new(),
                lower_lane_markings: road.markings.clone(),
                lower_road_edges: None,
                tracks,
            },
            version: root
                .attribute("commonRoadVersion")
                .unwrap_or("")
                .to_string(),
            benchmark_id: name,
            states_outside_lanelets: outside,
            lanes: road
                .lanes
                .iter()
                .map(|l| l.iter().map(|&k| lanelets[k].id).collect())
                .collect(),
            travel_heading: road.heading,
            road_origin: road.origin,
            orientations,
            lane_changes,
        })
    }
}

/// The lanelet network in road terms.
struct Road<'l> {
    lanelets: &'l [Lanelet],
    heading: f64,
    /// Road-frame origin (along, left) subtracted from every position.
    origin: (f64, f64),
    /// Lanelet indices per lane, leftmost lane first.
    lanes: Vec<Vec<usize>>,
    lane_of_lanelet: Vec<usize>,
    /// Image-y markings, top (left of travel) to bottom.
    markings: Vec<f64>,
}

impl<'l> Road<'l> {
    fn new(path: &Path, lanelets: &'l [Lanelet]) -> Result<Self> {
        let index: HashMap<i64, usize> = lanelets
            .iter()
            .enumerate()
            .map(|(k, l)| (l.id, k))
            .collect();
        if index.len() != lanelets.len() {
            return Err(DataError::Inconsistent {
                path: path.to_path_buf(),
                message: "two lanelets share an id".to_string(),
            });
        }
        // Direction of travel: the sum of the centre lines' start-to-end vectors.
        let (mut dx, mut dy) = (0.0, 0.0);
        for l in lanelets {
            let start = midpoint(l.left[0], l.right[0]);
            let end = midpoint(
                *l.left.last().unwrap_or(&l.left[0]),
                *l.right.last().unwrap_or(&l.right[0]),
            );
            dx += end.0 - start.0;
            dy += end.1 - start.1;
        }
        if dx.hypot(dy) < 1e-9 {
            return Err(DataError::Inconsistent {
                path: path.to_path_buf(),
                message: "the lanelets' centre lines define no direction of travel".to_string(),
            });
        }
        let heading = dy.atan2(dx);

        // Lanes: union of one-to-one successor links.
        let mut lane_root: Vec<usize> = (0..lanelets.len()).collect();
        fn find(roots: &mut [usize], mut k: usize) -> usize {
            while roots[k] != k {
                roots[k] = roots[roots[k]];
                k = roots[k];
            }
            k
        }
        for (k, l) in lanelets.iter().enumerate() {
            if let [next] = l.successors[..] {
                if let Some(&n) = index.get(&next) {
                    let back = &lanelets[n].predecessors;
                    if back.len() <= 1 {
                        let (a, b) = (find(&mut lane_root, k), find(&mut lane_root, n));
                        lane_root[a] = b;
                    }
                }
            }
        }
        let mut road = Road {
            lanelets,
            heading,
            origin: (0.0, 0.0),
            lanes: Vec::new(),
            lane_of_lanelet: vec![0; lanelets.len()],
            markings: Vec::new(),
        };
        let mut groups: HashMap<usize, Vec<usize>> = HashMap::new();
        for k in 0..lanelets.len() {
            groups.entry(find(&mut lane_root, k)).or_default().push(k);
        }
        let mut lanes: Vec<(f64, Vec<usize>)> = groups
            .into_values()
            .map(|mut members| {
                members.sort_unstable();
                let laterals: Vec<f64> = members
                    .iter()
                    .flat_map(|&k| lanelets[k].left.iter().chain(&lanelets[k].right))
                    .map(|&p| road.rotate(p).1)
                    .collect();
                let mean = laterals.iter().sum::<f64>() / laterals.len() as f64;
                (mean, members)
            })
            .collect();
        lanes.sort_by(|a, b| b.0.total_cmp(&a.0));
        road.lanes = lanes.into_iter().map(|(_, m)| m).collect();
        for (lane, members) in road.lanes.iter().enumerate() {
            for &k in members {
                road.lane_of_lanelet[k] = lane;
            }
        }

        // Markings (lateral, left positive) from the bounds' median lateral positions.
        let bound_median = |members: &[usize], left: bool| -> f64 {
            let mut v: Vec<f64> = members
                .iter()
                .flat_map(|&k| {
                    if left {
                        &lanelets[k].left
                    } else {
                        &lanelets[k].right
                    }
                })
                .map(|&p| road.rotate(p).1)
                .collect();
            median(&mut v)
        };
        let n = road.lanes.len();
        let mut lateral = Vec::with_capacity(n + 1);
        lateral.push(bound_median(&road.lanes[0], true));
        for k in 1..n {
            lateral.push(
                (bound_median(&road.lanes[k - 1], false) + bound_median(&road.lanes[k], true))
                    / 2.0,
            );
        }
        lateral.push(bound_median(&road.lanes[n - 1], false));
        let min_along = lanelets
            .iter()
            .flat_map(|l| l.left.iter().chain(&l.right))
            .map(|&p| road.rotate(p).0)
            .fold(f64::INFINITY, f64::min);
        road.origin = (min_along, lateral[0]);
        road.markings = lateral.iter().map(|v| road.origin.1 - v).collect();
        Ok(road)
    }

    /// Scenario frame to (along travel, left of travel), before the origin shift.
    fn rotate(&self, (x, y): (f64, f64)) -> (f64, f64) {
        let (s, c) = self.heading.sin_cos();
        (x * c + y * s, -x * s + y * c)
    }

    /// Scenario frame to road coordinates relative to the origin: image x = along,
    /// image y = -left.
    fn to_road(&self, p: (f64, f64)) -> (f64, f64) {
        let (along, left) = self.rotate(p);
        (along - self.origin.0, left - self.origin.1)
    }

    /// The lanelet of a centre and whether the centre is inside it.
    fn locate(&self, p: (f64, f64), previous: Option<usize>) -> (usize, bool) {
        if let Some(k) = previous {
            if point_in_polygon(p, &self.lanelets[k].polygon) {
                return (k, true);
            }
        }
        if let Some(k) = self
            .lanelets
            .iter()
            .position(|l| point_in_polygon(p, &l.polygon))
        {
            return (k, true);
        }
        let nearest = self
            .lanelets
            .iter()
            .enumerate()
            .map(|(k, l)| (distance_to_polygon(p, &l.polygon), k))
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map_or(0, |(_, k)| k);
        (nearest, false)
    }
}

fn midpoint(a: (f64, f64), b: (f64, f64)) -> (f64, f64) {
    ((a.0 + b.0) / 2.0, (a.1 + b.1) / 2.0)
}
