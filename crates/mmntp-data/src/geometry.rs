//! Small geometric estimates shared by the readers whose sources lack highD columns.

/// Per-second derivative of a uniformly sampled series: central difference inside,
/// one-sided at both ends, 0 for a single sample (no motion can be observed).
pub fn central_difference(values: &[f64], dt: f64) -> Vec<f64> {
    let n = values.len();
    let mut out = vec![0.0; n];
    if n < 2 {
        return out;
    }
    out[0] = (values[1] - values[0]) / dt;
    out[n - 1] = (values[n - 1] - values[n - 2]) / dt;
    for i in 1..n - 1 {
        out[i] = (values[i + 1] - values[i - 1]) / (2.0 * dt);
    }
    out
}

/// Lane markings from lane centres given in increasing order: halfway between adjacent
/// centres, and half a lane width beyond the outer centres (the outer lane's width being the
/// spacing to its neighbour, or `single_lane_width` when there is one lane).
pub fn markings_from_centres(centres: &[f64], single_lane_width: f64) -> Vec<f64> {
    match centres.len() {
        0 => Vec::new(),
        1 => vec![
            centres[0] - single_lane_width / 2.0,
            centres[0] + single_lane_width / 2.0,
        ],
        n => {
            let mut out = Vec::with_capacity(n + 1);
            out.push(centres[0] - (centres[1] - centres[0]) / 2.0);
            out.extend(centres.windows(2).map(|w| (w[0] + w[1]) / 2.0));
            out.push(centres[n - 1] + (centres[n - 1] - centres[n - 2]) / 2.0);
            out
        }
    }
}

/// Median of a non-empty slice (sorts it in place).
pub(crate) fn median(values: &mut [f64]) -> f64 {
    values.sort_unstable_by(f64::total_cmp);
    let n = values.len();
    if n % 2 == 1 {
        values[n / 2]
    } else {
        (values[n / 2 - 1] + values[n / 2]) / 2.0
    }
}

/// Even-odd point-in-polygon test; the polygon is implicitly closed.
pub fn point_in_polygon(point: (f64, f64), polygon: &[(f64, f64)]) -> bool {
    let (px, py) = point;
    let mut inside = false;
    let mut j = polygon.len().wrapping_sub(1);
    for i in 0..polygon.len() {
        let (xi, yi) = polygon[i];
        let (xj, yj) = polygon[j];
        if (yi > py) != (yj > py) && px < (xj - xi) * (py - yi) / (yj - yi) + xi {
            inside = !inside;
        }
        j = i;
    }
    inside
}

/// Distance from a point to a closed polygon's boundary.
pub fn distance_to_polygon(point: (f64, f64), polygon: &[(f64, f64)]) -> f64 {
    let mut best = f64::INFINITY;
    for i in 0..polygon.len() {
        let a = polygon[i];
        let b = polygon[(i + 1) % polygon.len()];
        best = best.min(distance_to_segment(point, a, b));
    }
    best
}

fn distance_to_segment(p: (f64, f64), a: (f64, f64), b: (f64, f64)) -> f64 {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 {
        (((p.0 - a.0) * dx + (p.1 - a.1) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let (cx, cy) = (a.0 + t * dx, a.1 + t * dy);
    ((p.0 - cx).powi(2) + (p.1 - cy).powi(2)).sqrt()
}

/// A polyline with arc length, for Frenet coordinates: `s` along it, `d` positive to its
/// left (counter-clockwise from the tangent, in a y-up frame). Beyond the ends the first and
/// last segments are extended straight, so every point has coordinates.
#[derive(Debug, Clone)]
pub struct ReferenceLine {
    points: Vec<(f64, f64)>,
    /// Arc length at each point.
    arc: Vec<f64>,
    /// Unit tangent at each point (mean of the adjacent segments' directions).
    vertex_tangent: Vec<(f64, f64)>,
}

impl ReferenceLine {
    /// `None` when fewer than two distinct points remain after dropping repeated ones.
    pub fn new(points: &[(f64, f64)]) -> Option<Self> {
        let mut kept: Vec<(f64, f64)> = Vec::with_capacity(points.len());
        for &p in points {
            if kept
                .last()
                .is_none_or(|q: &(f64, f64)| (p.0 - q.0).hypot(p.1 - q.1) > 1e-6)
            {
                kept.push(p);
            }
        }
        if kept.len() < 2 {
            return None;
        }
        let mut arc = vec![0.0; kept.len()];
        for i in 1..kept.len() {
            arc[i] = arc[i - 1] + (kept[i].0 - kept[i - 1].0).hypot(kept[i].1 - kept[i - 1].1);
        }
        let direction = |i: usize| {
            let (a, b) = (kept[i], kept[i + 1]);
            let len = (b.0 - a.0).hypot(b.1 - a.1);
            ((b.0 - a.0) / len, (b.1 - a.1) / len)
        };
        let segments = kept.len() - 1;
        let vertex_tangent = (0..kept.len())
            .map(|i| {
                let (before, after) = (
                    direction(i.saturating_sub(1)),
                    direction(i.min(segments - 1)),
                );
                let (x, y) = (before.0 + after.0, before.1 + after.1);
                let len = x.hypot(y);
                // A reversal leaves no mean direction: keep the outgoing one.
                if len < 1e-9 {
                    after
                } else {
                    (x / len, y / len)
                }
            })
            .collect();
        Some(ReferenceLine {
            points: kept,
            arc,
            vertex_tangent,
        })
    }

    pub fn length(&self) -> f64 {
        *self.arc.last().unwrap_or(&0.0)
    }

    /// `(s, d)` of a point: the nearest segment wins (ties to the first).
    pub fn frenet(&self, p: (f64, f64)) -> (f64, f64) {
        let (s, d, _) = self.frenet_with_tangent(p);
        (s, d)
    }

    /// `(s, d)` and the unit tangent at the projection, interpolated between the vertex
    /// tangents so that it turns smoothly along a sampled curve instead of jumping at
    /// every vertex.
    pub fn frenet_with_tangent(&self, p: (f64, f64)) -> (f64, f64, (f64, f64)) {
        let last = self.points.len() - 2;
        let mut best = (f64::INFINITY, 0.0, 0.0, (1.0, 0.0));
        for i in 0..=last {
            let a = self.points[i];
            let b = self.points[i + 1];
            let (dx, dy) = (b.0 - a.0, b.1 - a.1);
            let len = dx.hypot(dy);
            let (tx, ty) = (dx / len, dy / len);
            let mut along = (p.0 - a.0) * tx + (p.1 - a.1) * ty;
            // Only the end segments extend beyond their end points.
            if i > 0 {
                along = along.max(0.0);
            }
            if i < last {
                along = along.min(len);
            }
            let (cx, cy) = (a.0 + along * tx, a.1 + along * ty);
            let dist = (p.0 - cx).hypot(p.1 - cy);
            if dist < best.0 - 1e-12 {
                let side = tx * (p.1 - a.1) - ty * (p.0 - a.0);
                let u = (along / len).clamp(0.0, 1.0);
                let (a_t, b_t) = (self.vertex_tangent[i], self.vertex_tangent[i + 1]);
                let (mx, my) = ((1.0 - u) * a_t.0 + u * b_t.0, (1.0 - u) * a_t.1 + u * b_t.1);
                let m = mx.hypot(my);
                let tangent = if m < 1e-9 { (tx, ty) } else { (mx / m, my / m) };
                best = (dist, self.arc[i] + along, side, tangent);
            }
        }
        (best.1, best.2, best.3)
    }
}

/// Unit vector of the principal axis (largest variance) of a point cloud, or `None` when the
/// points do not span a direction.
pub fn principal_direction(points: &[(f64, f64)]) -> Option<(f64, f64)> {
    let n = points.len() as f64;
    if points.len() < 2 {
        return None;
    }
    let (mx, my) = points
        .iter()
        .fold((0.0, 0.0), |(sx, sy), p| (sx + p.0, sy + p.1));
    let (mx, my) = (mx / n, my / n);
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for p in points {
        let (dx, dy) = (p.0 - mx, p.1 - my);
        sxx += dx * dx;
        sxy += dx * dy;
        syy += dy * dy;
    }
    if sxx + syy <= 0.0 {
        return None;
    }
    let angle = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    Some((angle.cos(), angle.sin()))
}

/// Unit vector of the axis that carries most of the vectors' energy (eigenvector of the
/// uncentred second moment `sum v v^T`), so `v` and `-v` pull the same way; `None` for all
/// zero vectors.
pub fn dominant_axis(vectors: &[(f64, f64)]) -> Option<(f64, f64)> {
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for v in vectors {
        sxx += v.0 * v.0;
        sxy += v.0 * v.1;
        syy += v.1 * v.1;
    }
    if sxx + syy <= 0.0 || (sxx + syy).is_nan() {
        return None;
    }
    let angle = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    Some((angle.cos(), angle.sin()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn central_difference_of_a_parabola_is_exact_inside() {
        // x = t^2 sampled at dt = 0.5: x' = 2t, central differences are exact for parabolas.
        let xs: Vec<f64> = (0..5).map(|i| (i as f64 * 0.5).powi(2)).collect();
        let v = central_difference(&xs, 0.5);
        for (i, vi) in v.iter().enumerate().take(4).skip(1) {
            assert!((vi - 2.0 * i as f64 * 0.5).abs() < 1e-12);
        }
        // Forward difference at the start: (0.25 - 0) / 0.5.
        assert!((v[0] - 0.5).abs() < 1e-12);
        assert_eq!(central_difference(&[3.0], 0.1), vec![0.0]);
    }

    #[test]
    fn markings_halfway_and_half_a_lane_out() {
        assert_eq!(
            markings_from_centres(&[1.5, 5.0, 8.0], 3.5),
            // Outer: 1.5 - 3.5/2 and 8 + 3/2; inner: halfway.
            vec![-0.25, 3.25, 6.5, 9.5]
        );
        assert_eq!(markings_from_centres(&[2.0], 4.0), vec![0.0, 4.0]);
    }

    #[test]
    fn frenet_on_an_l_shaped_line() {
        let line = ReferenceLine::new(&[(0.0, 0.0), (10.0, 0.0), (10.0, 10.0)]).unwrap();
        // Above the first segment: left of a line heading +x.
        let (s, d) = line.frenet((4.0, 1.0));
        assert!((s - 4.0).abs() < 1e-12 && (d - 1.0).abs() < 1e-12);
        // Right of the second segment (heading +y, its right is +x): s = 10 + 5.
        let (s, d) = line.frenet((11.0, 5.0));
        assert!((s - 15.0).abs() < 1e-12 && (d + 1.0).abs() < 1e-12);
        // Before the start: the first segment extends backwards.
        let (s, d) = line.frenet((-3.0, -2.0));
        assert!((s + 3.0).abs() < 1e-12 && (d + 2.0).abs() < 1e-12);
    }

    #[test]
    fn tangent_turns_smoothly_on_a_sampled_circle() {
        // Unit-radius circle sampled every 10 degrees; at a point a quarter of the way into
        // a chord (true angle 2.5 degrees past a vertex) the chord direction is 2.5 degrees
        // off the true tangent, the interpolated tangent well under a degree.
        let pts: Vec<(f64, f64)> = (0..=9)
            .map(|k| (10.0 * k as f64).to_radians())
            .map(|a| (a.cos(), a.sin()))
            .collect();
        let line = ReferenceLine::new(&pts).unwrap();
        let a = 32.5f64.to_radians();
        let (_, _, (tx, ty)) = line.frenet_with_tangent((a.cos(), a.sin()));
        let error = (ty.atan2(tx) - (a + std::f64::consts::FRAC_PI_2))
            .abs()
            .to_degrees();
        assert!(error < 0.5, "{error}");
    }

    #[test]
    fn polygon_tests() {
        let square = [(0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0)];
        assert!(point_in_polygon((1.0, 1.0), &square));
        assert!(!point_in_polygon((3.0, 1.0), &square));
        assert!((distance_to_polygon((3.0, 1.0), &square) - 1.0).abs() < 1e-12);
        let dir = principal_direction(&[(0.0, 0.0), (1.0, 1.0), (2.0, 2.0)]).unwrap();
        assert!((dir.0.abs() - 0.5f64.sqrt()).abs() < 1e-12);
        // Opposite motions along 30 degrees, plus a small sideways one.
        let (c, s) = (30f64.to_radians().cos(), 30f64.to_radians().sin());
        let axis =
            dominant_axis(&[(25.0 * c, 25.0 * s), (-20.0 * c, -20.0 * s), (0.1, -0.2)]).unwrap();
        let angle = axis.1.atan2(axis.0).to_degrees().rem_euclid(180.0);
        assert!((angle - 30.0).abs() < 0.1, "{angle}");
        assert_eq!(dominant_axis(&[(0.0, 0.0)]), None);
    }
}
