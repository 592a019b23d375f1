//! The one in-memory recording model every reader produces.
//!
//! It is the highD model (SPEC section 1.1): image axes with `y` pointing down, metres,
//! seconds, and the box's upper-left corner as the reference point. Readers of other formats
//! (NGSIM, CommonRoad, exiD) convert into it; the sample pipeline reads only this.
//!
//! Tracks are stored column-wise (one `Vec` per quantity, one entry per frame) because the
//! pipeline walks whole columns (decimation, slopes, features) far more often than single rows.

use serde::{Deserialize, Serialize};

/// Which carriageway a vehicle drives on (highD's `drivingDirection`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum DrivingDirection {
    /// highD `1`: the upper half of the image, moving towards `-x`.
    Upper,
    /// highD `2`: the lower half of the image, moving towards `+x`.
    Lower,
}

impl DrivingDirection {
    /// The highD code (`1` or `2`).
    pub fn code(self) -> u8 {
        match self {
            DrivingDirection::Upper => 1,
            DrivingDirection::Lower => 2,
        }
    }

    /// From the highD code; `None` for anything but `1` and `2`.
    pub fn from_code(code: i64) -> Option<Self> {
        match code {
            1 => Some(DrivingDirection::Upper),
            2 => Some(DrivingDirection::Lower),
            _ => None,
        }
    }
}

/// Vehicle class as far as the pipeline cares.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum VehicleClass {
    Car,
    Truck,
    Motorcycle,
    Other,
}

impl VehicleClass {
    /// Parses highD/exiD/CommonRoad class names, case-insensitively.
    pub fn parse(name: &str) -> Self {
        match name.trim().to_ascii_lowercase().as_str() {
            "car" | "van" | "passengercar" => VehicleClass::Car,
            "truck" | "bus" | "trailer" | "truck_bus" => VehicleClass::Truck,
            "motorcycle" | "motorbike" => VehicleClass::Motorcycle,
            _ => VehicleClass::Other,
        }
    }

    /// The highD spelling (`Car`, `Truck`, ...).
    pub fn highd_name(self) -> &'static str {
        match self {
            VehicleClass::Car => "Car",
            VehicleClass::Truck => "Truck",
            VehicleClass::Motorcycle => "Motorcycle",
            VehicleClass::Other => "Other",
        }
    }
}

/// Index of each neighbour column in [`Track::neighbours`], in highD's column order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Neighbour {
    Preceding = 0,
    Following = 1,
    LeftPreceding = 2,
    LeftAlongside = 3,
    LeftFollowing = 4,
    RightPreceding = 5,
    RightAlongside = 6,
    RightFollowing = 7,
}

impl Neighbour {
    /// All eight, in highD's column order.
    pub const ALL: [Neighbour; 8] = [
        Neighbour::Preceding,
        Neighbour::Following,
        Neighbour::LeftPreceding,
        Neighbour::LeftAlongside,
        Neighbour::LeftFollowing,
        Neighbour::RightPreceding,
        Neighbour::RightAlongside,
        Neighbour::RightFollowing,
    ];

    /// The highD column name (`precedingId`, ...).
    pub fn highd_column(self) -> &'static str {
        match self {
            Neighbour::Preceding => "precedingId",
            Neighbour::Following => "followingId",
            Neighbour::LeftPreceding => "leftPrecedingId",
            Neighbour::LeftAlongside => "leftAlongsideId",
            Neighbour::LeftFollowing => "leftFollowingId",
            Neighbour::RightPreceding => "rightPrecedingId",
            Neighbour::RightAlongside => "rightAlongsideId",
            Neighbour::RightFollowing => "rightFollowingId",
        }
    }
}

/// One vehicle's trajectory, column-wise, one entry per frame, frames strictly increasing
/// by one (readers reject or, when asked, repair gaps).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Track {
    /// Track id, unique within the recording, never 0 (0 means "no vehicle" in neighbour
    /// columns).
    pub id: u32,
    /// Bounding-box extent along the road (highD `width`), metres.
    pub length: f64,
    /// Bounding-box extent across the road (highD `height`), metres.
    pub width: f64,
    pub class: VehicleClass,
    pub direction: DrivingDirection,
    /// Frame numbers in the recording's own numbering.
    pub frame: Vec<i64>,
    /// Upper-left corner of the box, image axes (x right, y down), metres.
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    /// Along image x / image y, m/s (so negative `x_velocity` for [`DrivingDirection::Upper`]).
    pub x_velocity: Vec<f64>,
    pub y_velocity: Vec<f64>,
    /// m/s^2, same axes.
    pub x_acceleration: Vec<f64>,
    pub y_acceleration: Vec<f64>,
    /// highD lane id: lane markings counted from the top of the image, the first lane being 2
    /// for the upper carriageway (see [`Recording::lane_index`]).
    pub lane_id: Vec<i32>,
    /// Neighbour track ids per frame, indexed by [`Neighbour`]; 0 = none.
    pub neighbours: Vec<[u32; 8]>,
}

impl Track {
    /// Number of frames.
    pub fn len(&self) -> usize {
        self.frame.len()
    }

    pub fn is_empty(&self) -> bool {
        self.frame.is_empty()
    }

    /// Centre of the box at row `i`, image axes.
    pub fn centre(&self, i: usize) -> (f64, f64) {
        (self.x[i] + self.length / 2.0, self.y[i] + self.width / 2.0)
    }

    /// Row index of `frame`, if the track covers it.
    pub fn row_of(&self, frame: i64) -> Option<usize> {
        let first = *self.frame.first()?;
        let i = usize::try_from(frame - first).ok()?;
        (self.frame.get(i) == Some(&frame)).then_some(i)
    }

    /// An empty track with the given static attributes, for readers and the simulator.
    pub fn new(
        id: u32,
        length: f64,
        width: f64,
        class: VehicleClass,
        direction: DrivingDirection,
    ) -> Self {
        Track {
            id,
            length,
            width,
            class,
            direction,
            frame: Vec::new(),
            x: Vec::new(),
            y: Vec::new(),
            x_velocity: Vec::new(),
            y_velocity: Vec::new(),
            x_acceleration: Vec::new(),
            y_acceleration: Vec::new(),
            lane_id: Vec::new(),
            neighbours: Vec::new(),
        }
    }
}

/// Where a recording came from (kept for reports and error messages).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum SourceFormat {
    HighD,
    Ngsim,
    CommonRoad,
    ExiD,
    Synthetic,
}

impl SourceFormat {
    /// Whether the format records each vehicle's velocity (highD `xVelocity`/`yVelocity`,
    /// CommonRoad velocity and orientation, exiD, the simulator's state). NGSIM has none
    /// that the reader uses: it derives velocities from positions by central differences.
    pub fn records_velocity(self) -> bool {
        !matches!(self, SourceFormat::Ngsim)
    }
}

/// One recording: every track plus the road geometry, in the highD model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Recording {
    /// A short name unique within a dataset (`"01"`, a file stem, a scenario id).
    pub name: String,
    pub source: SourceFormat,
    /// Frames per second of `Track::frame` (25 for highD and exiD, 10 for NGSIM).
    pub frame_rate: f64,
    /// Lane-marking y values of the upper carriageway ([`DrivingDirection::Upper`]), top to
    /// bottom, metres. Empty when that carriageway is unused.
    pub upper_lane_markings: Vec<f64>,
    /// Lane-marking y values of the lower carriageway, top to bottom.
    pub lower_lane_markings: Vec<f64>,
    /// The image-y extent `[top, bottom]` of the drivable road of the lower carriageway where
    /// it reaches beyond the outermost markings: lanes a reader keeps outside them (NGSIM's
    /// auxiliary lanes and ramps). `None`: the outermost markings. Only the off-road check
    /// ([`crate::WindowSet::road_bounds`]) reads it.
    #[serde(default)]
    pub lower_road_edges: Option<[f64; 2]>,
    pub tracks: Vec<Track>,
}

impl Recording {
    /// The lane markings of a direction's carriageway, top to bottom.
    pub fn markings(&self, direction: DrivingDirection) -> &[f64] {
        match direction {
            DrivingDirection::Upper => &self.upper_lane_markings,
            DrivingDirection::Lower => &self.lower_lane_markings,
        }
    }

    /// Zero-based index of a highD `lane_id` within its carriageway's markings, counted from
    /// the top of the image (SPEC: `laneId - 2` upwards, `laneId - len(upper) - 2` downwards).
    /// Lane `i` lies between markings `i` and `i + 1`. `None` when outside the markings.
    pub fn lane_index(&self, direction: DrivingDirection, lane_id: i32) -> Option<usize> {
        let offset = match direction {
            DrivingDirection::Upper => 2,
            DrivingDirection::Lower => self.upper_lane_markings.len() as i32 + 2,
        };
        let lanes = self.markings(direction).len().saturating_sub(1);
        let i = usize::try_from(lane_id - offset).ok()?;
        (i < lanes).then_some(i)
    }

    /// The drivable road's image-y extent `[top, bottom]` of a direction's carriageway: the
    /// outermost markings, widened by [`Recording::lower_road_edges`] where it is set.
    /// `None` without two markings.
    pub fn road_edges(&self, direction: DrivingDirection) -> Option<[f64; 2]> {
        let markings = self.markings(direction);
        if markings.len() < 2 {
            return None;
        }
        let (top, bottom) = markings
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &m| {
                (a.min(m), b.max(m))
            });
        Some(match (direction, self.lower_road_edges) {
            (DrivingDirection::Lower, Some([t, b])) => [top.min(t), bottom.max(b)],
            _ => [top, bottom],
        })
    }

    /// Total number of rows over all tracks.
    pub fn rows(&self) -> usize {
        self.tracks.iter().map(Track::len).sum()
    }
}
