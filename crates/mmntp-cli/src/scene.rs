//! One scene as `mmntp plot scene` draws it: the road, the target's history and ground truth,
//! the surrounding vehicles and every predicted mode, all in the target's road frame (lat, long
//! in metres relative to its last observed centre; lat positive to the driver's left). Built
//! from a prepared test window ([`from_window`]) or from a recording at a frame
//! ([`from_recording`]), drawn by [`render`].

use mmntp_data::{Recording, Track, WindowSet};

use mmntp_cli::svg::{sigma_ellipse, tick_label, ticks, Svg};

/// Colours of the modes, most probable first.
pub(crate) const MODE_COLOURS: [&str; 6] = [
    "#d62728", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2",
];

/// One predicted mode in the target's road frame.
#[derive(Debug, Clone)]
pub struct SceneMode {
    pub probability: f64,
    /// Mean positions `(lat, long)` at every predicted step.
    pub positions: Vec<(f64, f64)>,
    /// Position spread `(sigma_lat, sigma_long, rho)` at every step (empty when unknown).
    pub spreads: Vec<(f64, f64, f64)>,
    /// The manoeuvre vector's types (0 LK, 1 RLC, 2 LLC).
    pub types: Vec<u8>,
    /// Per change period: the change time in seconds after the last observed step, `None`
    /// where the period's two types are equal.
    pub change_times_s: Vec<Option<f64>>,
    /// The manoeuvre of every predicted step.
    pub step_manoeuvres: Vec<u8>,
}

/// A surrounding vehicle: its box at the last observed step and its recorded future centres.
#[derive(Debug, Clone)]
pub struct SceneVehicle {
    /// `(lat, long, length, width)` at the last observed step.
    pub now: Option<(f64, f64, f64, f64)>,
    pub track: Vec<(f64, f64)>,
}

/// Everything one scene draws.
#[derive(Debug, Clone)]
pub struct SceneView {
    pub title: String,
    /// Observed centres `(lat, long)`, oldest first; the last is `(0, 0)`.
    pub history: Vec<(f64, f64)>,
    /// Recorded future centres (may be shorter than the prediction near a track's end).
    pub truth: Vec<(f64, f64)>,
    /// The target's box length and width.
    pub target_size: (f64, f64),
    pub vehicles: Vec<SceneVehicle>,
    /// Lateral positions of the road's outer edges `(right, left)`.
    pub road: (f64, f64),
    /// Lateral positions of the inner lane markings.
    pub markings: Vec<f64>,
    /// Seconds per predicted step.
    pub step_s: f64,
    pub modes: Vec<SceneMode>,
}

/// `LK > RLC > LK` style names of a type sequence, repeated types kept (the vector's own form).
pub fn manoeuvre_vector(types: &[u8]) -> String {
    types
        .iter()
        .map(|&t| mmntp_vocab::Manoeuvre::short_name_of(t))
        .collect::<Vec<_>>()
        .join(" > ")
}

/// The distinct manoeuvres a mode goes through, repeats collapsed: `LK > RLC`.
fn manoeuvre_short(types: &[u8]) -> String {
    let mut out: Vec<u8> = Vec::new();
    for &t in types {
        if out.last() != Some(&t) {
            out.push(t);
        }
    }
    manoeuvre_vector(&out)
}

/// The scene of test window `w`: road bounds and the markings from the window's own lane
/// features, the surrounding vehicles' boxes from the window.
pub fn from_window(
    windows: &WindowSet,
    w: usize,
    modes: Vec<SceneMode>,
    title: String,
) -> SceneView {
    let truth: Vec<(f64, f64)> = {
        let (mut lat, mut long) = (0.0, 0.0);
        windows
            .target(w)
            .chunks_exact(2)
            .map(|d| {
                lat += d[0] as f64;
                long += d[1] as f64;
                (lat, long)
            })
            .collect()
    };
    let history = {
        let h = windows.history(w);
        let n = h.len() / 2;
        let mut pos = vec![(0.0, 0.0); n];
        for k in (1..n).rev() {
            pos[k - 1] = (pos[k].0 - h[2 * k] as f64, pos[k].1 - h[2 * k + 1] as f64);
        }
        pos
    };
    let [right, left] = windows.road_bounds(w);
    let (right, left) = (right as f64, left as f64);
    // Inner markings from the TV's own lane (features 2 = lane width, 6 = distance to its
    // left marking at the last observed step), repeated across the road: exact for the
    // equal-width lanes of highD and the simulator.
    let input = windows.input(w);
    let last = &input[(windows.observed - 1) * mmntp_data::FEATURES..];
    let (lane_width, to_left) = (last[2] as f64, last[6] as f64);
    let mut markings = Vec::new();
    if lane_width > 0.5 {
        let mut m = to_left;
        while m < left - 0.3 {
            m += lane_width;
        }
        m -= lane_width;
        while m > right + 0.3 {
            markings.push(m);
            m -= lane_width;
        }
    }
    let vehicles = (0..windows.sv_ids(w).len())
        .map(|slot| SceneVehicle {
            now: windows
                .sv_box(w, 0, slot)
                .filter(|b| b[0].is_finite() && b[1].is_finite())
                .map(|b| (b[0] as f64, b[1] as f64, b[2] as f64, b[3] as f64)),
            track: (0..windows.predicted)
                .filter_map(|t| windows.sv_box(w, t, slot))
                .filter(|b| b[0].is_finite() && b[1].is_finite())
                .map(|b| (b[0] as f64, b[1] as f64))
                .collect(),
        })
        .collect();
    SceneView {
        title,
        history,
        truth,
        target_size: (windows.tv_length[w] as f64, windows.tv_width[w] as f64),
        vehicles,
        road: (right, left),
        markings,
        step_s: mmntp_cli::glue::STEP_S,
        modes,
    }
}

/// The scene of `target` at its row `row` (its last observed step) in `recording`: the
/// road from the recording's lane markings of the target's carriageway (when the reader has
/// them), the other vehicles of that carriageway present at the frame, and the target's
/// recorded future every `decimation` frames for `predicted` steps.
pub fn from_recording(
    recording: &Recording,
    target: &Track,
    rows: &[usize],
    decimation: i64,
    predicted: usize,
    modes: Vec<SceneMode>,
    title: String,
) -> SceneView {
    let row = *rows.last().expect("a window observes at least one step");
    let (ox, oy) = target.centre(row);
    let sign = mmntp_data::features::direction_sign(target.direction);
    let road = |(x, y): (f64, f64)| (sign * (y - oy), -sign * (x - ox));
    let frame = target.frame[row];
    let future = |track: &Track| -> Vec<(f64, f64)> {
        (1..=predicted as i64)
            .map_while(|k| track.row_of(frame + k * decimation))
            .map(|r| road(track.centre(r)))
            .collect()
    };
    let history = rows.iter().map(|&r| road(target.centre(r))).collect();
    let truth = future(target);
    let vehicles: Vec<SceneVehicle> = recording
        .tracks
        .iter()
        .filter(|t| t.id != target.id && t.direction == target.direction)
        .filter_map(|t| {
            let r = t.row_of(frame)?;
            let (lat, long) = road(t.centre(r));
            // Only what is near enough to matter (the paper's 8 neighbours lie within ~100 m).
            (long.abs() < 150.0).then(|| SceneVehicle {
                now: Some((lat, long, t.length, t.width)),
                track: std::iter::once((lat, long)).chain(future(t)).collect(),
            })
        })
        .collect();
    let mut lats: Vec<f64> = recording
        .markings(target.direction)
        .iter()
        .map(|&m| sign * (m - oy))
        .filter(|v| v.is_finite())
        .collect();
    lats.sort_by(f64::total_cmp);
    let (road_bounds, markings) = if lats.len() >= 2 {
        let inner = lats[1..lats.len() - 1].to_vec();
        ((lats[0], lats[lats.len() - 1]), inner)
    } else {
        // No markings from the reader: a band around everything drawn.
        let all = vehicles
            .iter()
            .filter_map(|v| v.now.map(|n| n.0))
            .chain([0.0]);
        let (lo, hi) = all.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
        ((lo - 3.0, hi + 3.0), Vec::new())
    };
    SceneView {
        title,
        history,
        truth,
        target_size: (target.length, target.width),
        vehicles,
        road: road_bounds,
        markings,
        step_s: decimation as f64 / recording.frame_rate,
        modes,
    }
}

/// Approximate width of `text` at `size` px in a sans-serif font (0.6 em a character), for
/// placing labels apart without a font.
fn text_width(text: &str, size: f64) -> f64 {
    text.chars().count() as f64 * size * 0.6
}

/// Axis-aligned label boxes `(x, y, w, h)` overlap.
fn overlap(a: (f64, f64, f64, f64), b: (f64, f64, f64, f64)) -> bool {
    a.0 < b.0 + b.2 && b.0 < a.0 + a.2 && a.1 < b.1 + b.3 && b.1 < a.1 + a.3
}

/// Places a `w x h` box as near `(x, y)` (its top-left corner) as possible, moving it down
/// and up in steps of its height until it overlaps none of `placed`, inside `[top, bottom]`.
fn place(
    placed: &[(f64, f64, f64, f64)],
    x: f64,
    y: f64,
    w: f64,
    h: f64,
    top: f64,
    bottom: f64,
) -> (f64, f64, f64, f64) {
    let step = h + 2.0;
    for k in 0..200 {
        let offset = if k % 2 == 0 {
            (k / 2) as f64
        } else {
            -((k / 2 + 1) as f64)
        } * step;
        let b = (x, (y + offset).clamp(top, (bottom - h).max(top)), w, h);
        if placed.iter().all(|&p| !overlap(p, b)) {
            return b;
        }
    }
    // Crowded beyond the band: stack to the right of everything placed.
    let right = placed.iter().map(|p| p.0 + p.2).fold(x, f64::max);
    (right + 2.0, y, w, h)
}

/// The scene as SVG; modes below `min_probability` are left out (the legend counts them).
pub fn render(scene: &SceneView, min_probability: f64) -> String {
    let shown: Vec<(usize, &SceneMode)> = scene
        .modes
        .iter()
        .enumerate()
        .filter(|(_, m)| m.probability >= min_probability)
        .collect();
    let hidden = scene.modes.len() - shown.len();
    let (right, left) = scene.road;
    // Longitudinal extent: everything drawn, with a margin.
    let mut lo = scene.history.first().map_or(0.0, |p| p.1).min(0.0) - 15.0;
    let mut hi = scene.truth.last().map_or(0.0, |p| p.1) + 15.0;
    for (_, m) in &shown {
        for p in &m.positions {
            lo = lo.min(p.1 - 10.0);
            hi = hi.max(p.1 + 10.0);
        }
    }
    for v in &scene.vehicles {
        for &(_, long) in v.track.iter().take(1).chain(v.track.last()) {
            lo = lo.min(long - 5.0);
            hi = hi.max(long + 5.0);
        }
    }
    let lo = lo.max(-150.0);
    let hi = hi.min(250.0).max(lo + 20.0);
    // Lateral is stretched 3x: a highway scene is ~200 m long and ~12 m wide.
    let (sx, sy) = (1000.0 / (hi - lo), 3.0 * 1000.0 / (hi - lo));
    let (margin, top) = (70.0, 60.0);
    let road_h = (left - right) * sy;
    let width = 1000.0 + margin + 150.0;
    let legend_top = top + road_h + 50.0;
    let legend_rows = shown.len() + 1 + usize::from(hidden > 0);
    let height = legend_top + 18.0 * legend_rows as f64 + 16.0;
    let x = |long: f64| margin + (long - lo) * sx;
    // Image up = the driver's left, as in the paper's figures.
    let y = |lat: f64| top + (left - lat) * sy;
    let mut svg = Svg::new(width, height);
    svg.text(width / 2.0, 20.0, 14.0, "middle", &scene.title);
    svg.text(
        width / 2.0,
        38.0,
        11.0,
        "middle",
        "road frame of the target vehicle, travel to the right; lateral axis stretched 3x",
    );
    svg.rect(
        x(lo),
        y(left),
        x(hi) - x(lo),
        road_h,
        "fill:#f2f2f2;stroke:none",
    );
    for edge in [left, right] {
        svg.line(x(lo), y(edge), x(hi), y(edge), "stroke:#333;stroke-width:2");
    }
    for &m in &scene.markings {
        svg.line(
            x(lo),
            y(m),
            x(hi),
            y(m),
            "stroke:#888;stroke-width:1;stroke-dasharray:8,8",
        );
    }
    // Axes: longitudinal metres under the road, lateral metres left of it.
    let long_ticks = ticks(lo, hi, 8);
    for &t in &long_ticks {
        svg.line(
            x(t),
            y(right),
            x(t),
            y(right) + 4.0,
            "stroke:#333;stroke-width:1",
        );
        svg.text(
            x(t),
            y(right) + 16.0,
            10.0,
            "middle",
            &tick_label(t, &long_ticks),
        );
    }
    svg.text(x(hi), y(right) + 30.0, 10.0, "end", "longitudinal (m)");
    svg.line(
        x(lo) - 6.0,
        y(left),
        x(lo) - 6.0,
        y(right),
        "stroke:#333;stroke-width:1",
    );
    let lat_ticks = ticks(right, left, 4);
    for &t in &lat_ticks {
        svg.line(
            x(lo) - 10.0,
            y(t),
            x(lo) - 6.0,
            y(t),
            "stroke:#333;stroke-width:1",
        );
        svg.text(
            x(lo) - 12.0,
            y(t) + 3.5,
            10.0,
            "end",
            &tick_label(t, &lat_ticks),
        );
    }
    svg.text(
        12.0,
        y((left + right) / 2.0) - 6.0,
        10.0,
        "start",
        "lateral",
    );
    svg.text(12.0, y((left + right) / 2.0) + 6.0, 10.0, "start", "(m)");
    let draw_box = |svg: &mut Svg, lat: f64, long: f64, len: f64, wid: f64, style: &str| {
        svg.rect(
            x(long - len / 2.0),
            y(lat + wid / 2.0),
            len * sx,
            wid * sy,
            style,
        );
    };
    for v in &scene.vehicles {
        let track: Vec<(f64, f64)> = v.track.iter().map(|p| (x(p.1), y(p.0))).collect();
        svg.polyline(&track, "stroke:#1f77b4;stroke-width:1;stroke-opacity:0.4");
        if let Some((lat, long, len, wid)) = v.now {
            draw_box(
                &mut svg,
                lat,
                long,
                len,
                wid,
                "fill:#aec7e8;stroke:#1f77b4;stroke-width:1",
            );
        }
    }
    let (len, wid) = scene.target_size;
    draw_box(
        &mut svg,
        0.0,
        0.0,
        len,
        wid,
        "fill:#ffbb78;stroke:#333;stroke-width:1.5",
    );
    let hist: Vec<(f64, f64)> = scene.history.iter().map(|p| (x(p.1), y(p.0))).collect();
    svg.polyline(&hist, "stroke:#333;stroke-width:2");
    // Modes and truth are clipped to the road band (a wild mode would cover the legend).
    svg.raw(&format!(
        r#"<defs><clipPath id="road-band"><rect x="{:.2}" y="{:.2}" width="{:.2}" height="{:.2}"/></clipPath></defs><g clip-path="url(#road-band)">"#,
        x(lo),
        top - 20.0,
        x(hi) - x(lo),
        road_h + 40.0
    ));
    // Ellipses first (all modes), then the mean paths, so no mode's spread hides a path.
    let per_second = (1.0 / scene.step_s).round().max(1.0) as usize;
    for &(rank, m) in &shown {
        let colour = MODE_COLOURS[rank % MODE_COLOURS.len()];
        for t in (per_second - 1..m.spreads.len().min(m.positions.len())).step_by(per_second) {
            let (s_lat, s_long, rho) = m.spreads[t];
            let (a, b, angle) = sigma_ellipse(s_long * sx, s_lat * sy, -rho);
            let (cx, cy) = (x(m.positions[t].1), y(m.positions[t].0));
            svg.ellipse_class(
                "sigma2",
                cx,
                cy,
                2.0 * a,
                2.0 * b,
                angle.to_degrees(),
                &format!(
                    "fill:{colour};fill-opacity:0.06;stroke:{colour};stroke-opacity:0.6;stroke-width:1.5;stroke-dasharray:4,3"
                ),
            );
            svg.ellipse_class(
                "sigma1",
                cx,
                cy,
                a,
                b,
                angle.to_degrees(),
                &format!("fill:{colour};fill-opacity:0.18;stroke:{colour};stroke-width:1.8"),
            );
        }
    }
    let mut ends = Vec::new();
    for &(rank, m) in &shown {
        let colour = MODE_COLOURS[rank % MODE_COLOURS.len()];
        let pts: Vec<(f64, f64)> = std::iter::once((0.0, 0.0))
            .chain(m.positions.iter().copied())
            .map(|p| (x(p.1), y(p.0)))
            .collect();
        let stroke = 1.5 + 2.5 * m.probability;
        svg.polyline_class(
            "mode",
            &pts,
            &format!("stroke:{colour};stroke-width:{stroke:.2}"),
        );
        // Where the per-step manoeuvre changes: a marker on the path.
        for k in 1..m.step_manoeuvres.len().min(m.positions.len()) {
            if m.step_manoeuvres[k] != m.step_manoeuvres[k - 1] {
                svg.circle(
                    x(m.positions[k - 1].1),
                    y(m.positions[k - 1].0),
                    4.0,
                    &format!("fill:white;stroke:{colour};stroke-width:2"),
                );
            }
        }
        // The label sits at the last point inside the band.
        let band = (top - 20.0, top + road_h + 20.0);
        let inside = pts
            .iter()
            .rev()
            .find(|p| p.1 >= band.0 && p.1 <= band.1 && p.0 >= x(lo) && p.0 <= x(hi));
        if let Some(&end) = inside.or(pts.first()) {
            ends.push((rank, m, end));
        }
    }
    // The ground truth on top of every mode: a white casing under a black dashed line.
    let gt: Vec<(f64, f64)> = std::iter::once((0.0, 0.0))
        .chain(scene.truth.iter().copied())
        .map(|p| (x(p.1), y(p.0)))
        .collect();
    svg.polyline(&gt, "stroke:white;stroke-width:5;stroke-opacity:0.8");
    svg.polyline_class(
        "truth",
        &gt,
        "stroke:#000;stroke-width:2.5;stroke-dasharray:6,4",
    );
    svg.raw("</g>");
    // Probability labels at the path ends, moved apart so none prints over another.
    let mut placed: Vec<(f64, f64, f64, f64)> = Vec::new();
    let size = 11.0;
    for (rank, m, (ex, ey)) in ends {
        let colour = MODE_COLOURS[rank % MODE_COLOURS.len()];
        let label = format!(
            "#{} {:.0}% {}",
            rank + 1,
            100.0 * m.probability,
            manoeuvre_short(&m.types)
        );
        let (w, h) = (text_width(&label, size) + 6.0, size + 4.0);
        let b = place(
            &placed,
            ex + 6.0,
            ey - h / 2.0,
            w,
            h,
            top - 20.0,
            top + road_h + 20.0,
        );
        placed.push(b);
        if (b.1 + h / 2.0 - ey).abs() > 1.0 || (b.0 - ex - 6.0).abs() > 1.0 {
            svg.line(
                ex,
                ey,
                b.0,
                b.1 + h / 2.0,
                &format!("stroke:{colour};stroke-width:1"),
            );
        }
        svg.rect_class(
            "label-box",
            b.0,
            b.1,
            b.2,
            b.3,
            &format!("fill:white;fill-opacity:0.85;stroke:{colour};stroke-width:1"),
        );
        svg.text(b.0 + 3.0, b.1 + h - 4.0, size, "start", &label);
    }
    // Legend: the line styles, then one row per mode.
    let mut ly = legend_top;
    let lx = margin;
    svg.line(lx, ly, lx + 30.0, ly, "stroke:#333;stroke-width:2");
    svg.text(lx + 35.0, ly + 4.0, 11.0, "start", "observed 3 s");
    svg.line(
        lx + 130.0,
        ly,
        lx + 160.0,
        ly,
        "stroke:#000;stroke-width:2.5;stroke-dasharray:6,4",
    );
    svg.text(lx + 165.0, ly + 4.0, 11.0, "start", "ground truth");
    svg.text(
        lx + 260.0,
        ly + 4.0,
        11.0,
        "start",
        "modes: mean path, 1-sigma (solid) and 2-sigma (dashed) ellipses every 1 s, o = manoeuvre change",
    );
    for &(rank, m) in &shown {
        ly += 18.0;
        let colour = MODE_COLOURS[rank % MODE_COLOURS.len()];
        svg.line(
            lx,
            ly,
            lx + 30.0,
            ly,
            &format!("stroke:{colour};stroke-width:3"),
        );
        let changes: Vec<String> = m
            .change_times_s
            .iter()
            .map(|c| c.map_or("none".to_string(), |s| format!("{s:.1} s")))
            .collect();
        let text = format!(
            "mode {}: p = {:.1}%, manoeuvre vector [{}], change times [{}]",
            rank + 1,
            100.0 * m.probability,
            manoeuvre_vector(&m.types),
            changes.join(", ")
        );
        svg.text_class("legend-mode", lx + 35.0, ly + 4.0, 11.0, "start", &text);
    }
    if hidden > 0 {
        ly += 18.0;
        svg.text(
            lx + 35.0,
            ly + 4.0,
            11.0,
            "start",
            &format!(
                "{hidden} mode(s) below p = {:.1}% hidden",
                100.0 * min_probability
            ),
        );
    }
    svg.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mode(probability: f64, lat_end: f64) -> SceneMode {
        let positions: Vec<(f64, f64)> = (1..=25)
            .map(|t| (lat_end * t as f64 / 25.0, 1.2 * t as f64))
            .collect();
        SceneMode {
            probability,
            spreads: vec![(0.3, 1.0, 0.1); positions.len()],
            positions,
            types: vec![0, 1, 1, 1],
            change_times_s: vec![Some(1.4), None, None],
            step_manoeuvres: (0..25).map(|t| u8::from(t >= 6)).collect(),
        }
    }

    fn view(modes: Vec<SceneMode>) -> SceneView {
        SceneView {
            title: "t".into(),
            history: (0..15).map(|k| (0.0, -1.2 * (14 - k) as f64)).collect(),
            truth: (1..=25).map(|t| (0.0, 1.2 * t as f64)).collect(),
            target_size: (4.5, 1.8),
            vehicles: vec![],
            road: (-6.0, 6.0),
            markings: vec![-2.0, 2.0],
            step_s: mmntp_cli::glue::STEP_S,
            modes,
        }
    }

    /// `(x, y, w, h)` of every `label-box` rect in `svg`.
    fn boxes(svg: &str) -> Vec<(f64, f64, f64, f64)> {
        svg.lines()
            .filter(|l| l.contains(r#"class="label-box""#))
            .map(|l| {
                let attr = |name: &str| -> f64 {
                    let key = format!(" {name}=\"");
                    let start = l.find(&key).unwrap() + key.len();
                    l[start..].split('"').next().unwrap().parse().unwrap()
                };
                (attr("x"), attr("y"), attr("width"), attr("height"))
            })
            .collect()
    }

    #[test]
    fn labels_of_modes_ending_at_one_point_do_not_overlap() {
        // Six modes with the same end point: every label wants the same place.
        let modes = (0..6).map(|_| mode(1.0 / 6.0, 0.5)).collect();
        let b = boxes(&render(&view(modes), 0.0));
        assert_eq!(b.len(), 6);
        for (i, a) in b.iter().enumerate() {
            for c in &b[i + 1..] {
                assert!(!overlap(*a, *c), "{a:?} overlaps {c:?}");
            }
        }
    }

    #[test]
    fn modes_below_the_threshold_are_hidden_and_counted() {
        let svg = render(
            &view(vec![mode(0.7, 3.5), mode(0.2, 0.0), mode(0.1, -3.5)]),
            0.15,
        );
        assert_eq!(svg.matches(r#"class="mode""#).count(), 2);
        assert!(svg.contains("1 mode(s) below p = 15.0% hidden"));
        assert!(svg.contains("p = 70.0%, manoeuvre vector [LK &gt; RLC &gt; RLC &gt; RLC], change times [1.4 s, none, none]"));
    }

    #[test]
    fn a_manoeuvre_vector_reads_as_names() {
        assert_eq!(manoeuvre_vector(&[0, 2, 2, 0]), "LK > LLC > LLC > LK");
        assert_eq!(manoeuvre_short(&[0, 2, 2, 0]), "LK > LLC > LK");
    }
}
