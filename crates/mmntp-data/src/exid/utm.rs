//! Transverse Mercator forward projection (UTM), by the Krüger series in `n` to third
//! order (Karney 2011, eq. 35): sub-millimetre within a UTM zone, which is far below the
//! drone data's own error.

/// WGS84 semi-major axis, metres.
pub const WGS84_A: f64 = 6_378_137.0;
/// WGS84 flattening.
pub const WGS84_F: f64 = 1.0 / 298.257_223_563;

/// UTM easting and northing (metres, northern hemisphere: no false northing) of a WGS84
/// latitude/longitude in degrees, in the given zone (exiD: 32).
pub fn utm_forward(lat_deg: f64, lon_deg: f64, zone: u8) -> (f64, f64) {
    let central_meridian = f64::from(zone) * 6.0 - 183.0;
    transverse_mercator(
        lat_deg,
        lon_deg,
        central_meridian,
        0.9996,
        WGS84_A,
        WGS84_F,
        500_000.0,
    )
}

/// General transverse Mercator on an ellipsoid `(a, f)`: returns (easting, northing) with
/// the false easting added.
pub fn transverse_mercator(
    lat_deg: f64,
    lon_deg: f64,
    central_meridian_deg: f64,
    k0: f64,
    a: f64,
    f: f64,
    false_easting: f64,
) -> (f64, f64) {
    let n = f / (2.0 - f);
    let (n2, n3) = (n * n, n * n * n);
    let rectifying_radius = a / (1.0 + n) * (1.0 + n2 / 4.0 + n2 * n2 / 64.0);
    let alpha = [
        n / 2.0 - 2.0 * n2 / 3.0 + 5.0 * n3 / 16.0,
        13.0 * n2 / 48.0 - 3.0 * n3 / 5.0,
        61.0 * n3 / 240.0,
    ];
    let phi = lat_deg.to_radians();
    let lambda = (lon_deg - central_meridian_deg).to_radians();
    let e_term = 2.0 * n.sqrt() / (1.0 + n);
    // Conformal latitude, as tan: t = sinh(atanh(sin phi) - e atanh(e sin phi)).
    let t = (phi.sin().atanh() - e_term * (e_term * phi.sin()).atanh()).sinh();
    let xi = t.atan2(lambda.cos());
    let eta = (lambda.sin() / (1.0 + t * t).sqrt()).atanh();
    let mut east = eta;
    let mut north = xi;
    for (j, a_j) in alpha.iter().enumerate() {
        let k = 2.0 * (j + 1) as f64;
        east += a_j * (k * xi).cos() * (k * eta).sinh();
        north += a_j * (k * xi).sin() * (k * eta).cosh();
    }
    (
        false_easting + k0 * rectifying_radius * east,
        k0 * rectifying_radius * north,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn snyder_worked_example() {
        // Snyder, "Map Projections: A Working Manual" (USGS PP 1395), p. 269: Clarke 1866
        // (a = 6378206.4, e^2 = 0.00676866), phi = 40.5 N, lambda = 73.5 W, lambda0 = 75 W,
        // k0 = 0.9996: x = 127 106.5 m, y = 4 484 124.4 m.
        let e2: f64 = 0.006_768_66;
        let f = 1.0 - (1.0 - e2).sqrt();
        let (x, y) = transverse_mercator(40.5, -73.5, -75.0, 0.9996, 6_378_206.4, f, 0.0);
        assert!((x - 127_106.5).abs() < 0.1, "x {x}");
        assert!((y - 4_484_124.4).abs() < 0.1, "y {y}");
    }

    #[test]
    fn central_meridian_northing_is_the_scaled_meridian_arc() {
        // On the central meridian (9 E for zone 32) the northing is k0 times the meridian
        // arc, integrated here numerically: M = int a (1 - e^2) / (1 - e^2 sin^2)^1.5.
        let e2 = WGS84_F * (2.0 - WGS84_F);
        let phi_end = 50.0f64.to_radians();
        let steps = 20_000;
        let h = phi_end / steps as f64;
        let m_of = |p: f64| WGS84_A * (1.0 - e2) / (1.0 - e2 * p.sin().powi(2)).powf(1.5);
        // Simpson's rule.
        let mut sum = m_of(0.0) + m_of(phi_end);
        for i in 1..steps {
            sum += m_of(i as f64 * h) * if i % 2 == 1 { 4.0 } else { 2.0 };
        }
        let arc = sum * h / 3.0;
        let (e, n) = utm_forward(50.0, 9.0, 32);
        assert!((e - 500_000.0).abs() < 1e-6);
        assert!((n - 0.9996 * arc).abs() < 1e-3, "{n} vs {}", 0.9996 * arc);
    }
}
