//! How a reader's image frame (the model's recording frame: highD axes, metres, box centre)
//! maps back to the input file's own coordinates, which `mmntp predict` writes beside its
//! road-frame output.

/// How a box centre in a reader's image frame (the model's recording frame, highD axes, metres)
/// maps back to the input file's own coordinates, which `mmntp predict` writes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FileFrame {
    /// highD and the simulator: the image frame is the file's (box centre `x, y`, metres;
    /// the file writes the upper-left corner, centre = corner + (width, height) / 2).
    Highd,
    /// exiD: the reader's Frenet image frame (`x = s` along its reference line, `y = y0 - d`,
    /// metres), not the file's `xCenter, yCenter`.
    Exid,
    /// NGSIM: `Local_X, Local_Y` in feet, the vehicle's front centre as in the file
    /// (the reader has `x = Local_Y - length`, `y = Local_X - width / 2` in metres).
    Ngsim,
    /// CommonRoad: the scenario's own `x, y` (vehicle centre, metres) and orientation.
    CommonRoad {
        travel_heading: f64,
        road_origin: (f64, f64),
    },
}

/// Metres per foot (NGSIM).
const FOOT: f64 = 0.3048;

impl FileFrame {
    /// One sentence for `--help` and the output file: what the written coordinates are.
    pub fn description(&self) -> &'static str {
        match self {
            FileFrame::Highd => {
                "highD image coordinates: box centre x, y in metres (the file's x, y plus half \
                 the box), x along the road, y down"
            }
            FileFrame::Exid => {
                "the exiD reader's Frenet frame: x = s along the reference line, y = y0 - d \
                 (metres, box centre), not the file's xCenter, yCenter"
            }
            FileFrame::Ngsim => {
                "NGSIM Local_X, Local_Y in feet: the vehicle's front centre, as in the file"
            }
            FileFrame::CommonRoad { .. } => {
                "the CommonRoad scenario's x, y in metres (vehicle centre) and orientation in \
                 radians, as in the XML states"
            }
        }
    }

    /// The unit of the written coordinates.
    pub fn unit(&self) -> &'static str {
        match self {
            FileFrame::Ngsim => "ft",
            _ => "m",
        }
    }

    /// A box centre `(x, y)` of the image frame of a vehicle `length` metres long, in the file's
    /// coordinates.
    pub fn point(&self, x: f64, y: f64, length: f64) -> [f64; 2] {
        match *self {
            FileFrame::Highd | FileFrame::Exid => [x, y],
            // The front centre is half a length ahead of the box centre, along +x.
            FileFrame::Ngsim => [y / FOOT, (x + length / 2.0) / FOOT],
            FileFrame::CommonRoad {
                travel_heading,
                road_origin,
            } => {
                let (along, left) = (x + road_origin.0, -y + road_origin.1);
                let (s, c) = travel_heading.sin_cos();
                [along * c - left * s, along * s + left * c]
            }
        }
    }

    /// The derivative of [`FileFrame::point`] by `(x, y)`: maps image covariances to the file's.
    pub fn jacobian(&self) -> [[f64; 2]; 2] {
        match *self {
            FileFrame::Highd | FileFrame::Exid => [[1.0, 0.0], [0.0, 1.0]],
            FileFrame::Ngsim => [[0.0, 1.0 / FOOT], [1.0 / FOOT, 0.0]],
            FileFrame::CommonRoad { travel_heading, .. } => {
                let (s, c) = travel_heading.sin_cos();
                [[c, s], [s, -c]]
            }
        }
    }

    /// The direction of an image-frame vector (a velocity or a displacement) as the file writes
    /// orientations, in `(-pi, pi]`; `None` for formats without one.
    pub fn orientation(&self, dx: f64, dy: f64) -> Option<f64> {
        match self {
            FileFrame::CommonRoad { .. } => {
                let [[a, b], [c, d]] = self.jacobian();
                Some((c * dx + d * dy).atan2(a * dx + b * dy))
            }
            _ => None,
        }
    }

    /// `J C J^T` for an image covariance `C`.
    pub fn covariance(&self, c: [[f64; 2]; 2]) -> [[f64; 2]; 2] {
        let j = self.jacobian();
        let mut jc = [[0.0; 2]; 2];
        let mut out = [[0.0; 2]; 2];
        for r in 0..2 {
            for k in 0..2 {
                jc[r][k] = j[r][0] * c[0][k] + j[r][1] * c[1][k];
            }
        }
        for r in 0..2 {
            for k in 0..2 {
                out[r][k] = jc[r][0] * j[k][0] + jc[r][1] * j[k][1];
            }
        }
        out
    }
}
