//! A minimal SVG writer for the plots.
//!
//! Why not `plotters`: its text drawing needs a font backend to measure glyphs (system fonts
//! via font-kit, or an embedded TTF through ab_glyph), and this tool must run on machines
//! without fonts. An SVG viewer lays out `<text>` itself, so plain elements are enough here.

use std::fmt::Write;

/// An SVG document being built.
#[derive(Debug)]
pub struct Svg {
    width: f64,
    height: f64,
    body: String,
}

/// Escapes text for XML content and attribute values.
pub fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

impl Svg {
    pub fn new(width: f64, height: f64) -> Self {
        Self {
            width,
            height,
            body: String::new(),
        }
    }

    pub fn rect(&mut self, x: f64, y: f64, w: f64, h: f64, style: &str) {
        let _ = writeln!(
            self.body,
            r#"<rect x="{x:.2}" y="{y:.2}" width="{w:.2}" height="{h:.2}" style="{style}"/>"#
        );
    }

    pub fn line(&mut self, x1: f64, y1: f64, x2: f64, y2: f64, style: &str) {
        let _ = writeln!(
            self.body,
            r#"<line x1="{x1:.2}" y1="{y1:.2}" x2="{x2:.2}" y2="{y2:.2}" style="{style}"/>"#
        );
    }

    /// A polyline through finite points (non-finite ones are skipped).
    pub fn polyline(&mut self, points: &[(f64, f64)], style: &str) {
        self.polyline_with(None, points, style);
    }

    fn polyline_with(&mut self, class: Option<&str>, points: &[(f64, f64)], style: &str) {
        let pts: Vec<String> = points
            .iter()
            .filter(|(x, y)| x.is_finite() && y.is_finite())
            .map(|(x, y)| format!("{x:.2},{y:.2}"))
            .collect();
        let class = class.map_or(String::new(), |c| format!(r#"class="{c}" "#));
        if pts.len() >= 2 {
            let _ = writeln!(
                self.body,
                r#"<polyline {class}points="{}" style="fill:none;{style}"/>"#,
                pts.join(" ")
            );
        }
    }

    pub fn circle(&mut self, x: f64, y: f64, r: f64, style: &str) {
        let _ = writeln!(
            self.body,
            r#"<circle cx="{x:.2}" cy="{y:.2}" r="{r:.2}" style="{style}"/>"#
        );
    }

    /// An ellipse with semi-axes `rx`, `ry` rotated by `angle_deg` about its centre.
    pub fn ellipse(&mut self, x: f64, y: f64, rx: f64, ry: f64, angle_deg: f64, style: &str) {
        let _ = writeln!(
            self.body,
            r#"<ellipse cx="{x:.2}" cy="{y:.2}" rx="{rx:.2}" ry="{ry:.2}" transform="rotate({angle_deg:.2} {x:.2} {y:.2})" style="{style}"/>"#
        );
    }

    /// Text; `anchor` is `start`, `middle` or `end`.
    pub fn text(&mut self, x: f64, y: f64, size: f64, anchor: &str, text: &str) {
        let _ = writeln!(
            self.body,
            r#"<text x="{x:.2}" y="{y:.2}" font-family="sans-serif" font-size="{size}" text-anchor="{anchor}">{}</text>"#,
            escape(text)
        );
    }

    /// [`Svg::rect`] with a `class` attribute (what tests and stylesheets select on).
    pub fn rect_class(&mut self, class: &str, x: f64, y: f64, w: f64, h: f64, style: &str) {
        let _ = writeln!(
            self.body,
            r#"<rect class="{class}" x="{x:.2}" y="{y:.2}" width="{w:.2}" height="{h:.2}" style="{style}"/>"#
        );
    }

    /// [`Svg::polyline`] with a `class` attribute.
    pub fn polyline_class(&mut self, class: &str, points: &[(f64, f64)], style: &str) {
        self.polyline_with(Some(class), points, style);
    }

    /// [`Svg::ellipse`] with a `class` attribute.
    #[allow(clippy::too_many_arguments)]
    pub fn ellipse_class(
        &mut self,
        class: &str,
        x: f64,
        y: f64,
        rx: f64,
        ry: f64,
        angle_deg: f64,
        style: &str,
    ) {
        let _ = writeln!(
            self.body,
            r#"<ellipse class="{class}" cx="{x:.2}" cy="{y:.2}" rx="{rx:.2}" ry="{ry:.2}" transform="rotate({angle_deg:.2} {x:.2} {y:.2})" style="{style}"/>"#
        );
    }

    /// [`Svg::text`] with a `class` attribute.
    pub fn text_class(&mut self, class: &str, x: f64, y: f64, size: f64, anchor: &str, text: &str) {
        let _ = writeln!(
            self.body,
            r#"<text class="{class}" x="{x:.2}" y="{y:.2}" font-family="sans-serif" font-size="{size}" text-anchor="{anchor}">{}</text>"#,
            escape(text)
        );
    }

    /// Raw markup (groups, clip paths), written as given.
    pub fn raw(&mut self, markup: &str) {
        let _ = writeln!(self.body, "{markup}");
    }

    pub fn finish(self) -> String {
        format!(
            "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" viewBox=\"0 0 {w} {h}\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n{}</svg>\n",
            self.body,
            w = self.width,
            h = self.height
        )
    }
}

/// "Nice" tick values covering `[lo, hi]` (1, 2, 5 times a power of ten).
pub fn ticks(lo: f64, hi: f64, target: usize) -> Vec<f64> {
    if !(lo.is_finite() && hi.is_finite()) || hi <= lo {
        return vec![lo];
    }
    let raw = (hi - lo) / target.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    // Multiples of the step, each rounded to the step's decimals, so no tick drifts to
    // 1.5999999999999999 by repeated addition.
    let decimals = step_decimals(step) as i32;
    let round = |v: f64| (v * 10f64.powi(decimals)).round() / 10f64.powi(decimals);
    let first = (lo / step - 1e-9).ceil() as i64;
    let last = (hi / step + 1e-9).floor() as i64;
    (first..=last)
        .map(|k| {
            let t = round(k as f64 * step);
            if t == 0.0 {
                0.0
            } else {
                t
            }
        })
        .collect()
}

/// Decimals that show a multiple of `step` exactly (0 for 1, 2, 5, 10; 1 for 0.2; ...).
fn step_decimals(step: f64) -> usize {
    (-(step.log10() - 1e-9).floor()).max(0.0) as usize
}

/// The label of tick `t` among `ticks`: as many decimals as their spacing needs.
pub fn tick_label(t: f64, ticks: &[f64]) -> String {
    match ticks {
        [a, b, ..] => {
            let decimals = step_decimals((b - a).abs());
            format!("{t:.decimals$}")
        }
        _ => format!("{t}"),
    }
}

/// 1-sigma ellipse of a 2-D Gaussian with standard deviations `sx`, `sy` and correlation
/// `rho`: semi-axes and the angle (radians) of the first axis from +x.
pub fn sigma_ellipse(sx: f64, sy: f64, rho: f64) -> (f64, f64, f64) {
    let (a, b, c) = (sx * sx, rho * sx * sy, sy * sy);
    let mean = (a + c) / 2.0;
    let diff = ((a - c) / 2.0).hypot(b);
    let (l1, l2) = (mean + diff, (mean - diff).max(0.0));
    let angle = 0.5 * (2.0 * b).atan2(a - c);
    (l1.sqrt(), l2.sqrt(), angle)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ellipse_of_uncorrelated_gaussian_is_axis_aligned() {
        let (r1, r2, angle) = sigma_ellipse(3.0, 1.0, 0.0);
        assert!((r1 - 3.0).abs() < 1e-12 && (r2 - 1.0).abs() < 1e-12 && angle.abs() < 1e-12);
    }

    #[test]
    fn ellipse_of_correlated_equal_sigmas_lies_on_the_diagonal() {
        // cov = [[1, .5], [.5, 1]]: eigenvalues 1.5 (along (1,1)) and 0.5.
        let (r1, r2, angle) = sigma_ellipse(1.0, 1.0, 0.5);
        assert!((r1 - 1.5f64.sqrt()).abs() < 1e-12);
        assert!((r2 - 0.5f64.sqrt()).abs() < 1e-12);
        assert!((angle - std::f64::consts::FRAC_PI_4).abs() < 1e-12);
    }

    #[test]
    fn ticks_are_round_numbers() {
        assert_eq!(ticks(0.0, 10.0, 5), vec![0.0, 2.0, 4.0, 6.0, 8.0, 10.0]);
        assert_eq!(ticks(-3.0, 3.0, 3), vec![-2.0, 0.0, 2.0]);
        // Steps of 0.2 from 1: no 1.5999999999999999 (what repeated addition gave).
        let t = ticks(1.0, 2.0, 6);
        assert_eq!(t, vec![1.0, 1.2, 1.4, 1.6, 1.8, 2.0]);
        let labels: Vec<String> = t.iter().map(|&v| tick_label(v, &t)).collect();
        assert_eq!(labels, ["1.0", "1.2", "1.4", "1.6", "1.8", "2.0"]);
        let t = ticks(0.0, 100.0, 4);
        assert_eq!(
            t.iter().map(|&v| tick_label(v, &t)).collect::<Vec<_>>(),
            ["0", "50", "100"]
        );
        assert_eq!(tick_label(3.0, &[3.0]), "3");
    }

    #[test]
    fn text_is_escaped() {
        let mut s = Svg::new(10.0, 10.0);
        s.text(0.0, 0.0, 10.0, "start", "a<b & \"c\"");
        assert!(s.finish().contains("a&lt;b &amp; &quot;c&quot;"));
    }
}
