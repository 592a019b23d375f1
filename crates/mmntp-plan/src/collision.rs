//! The collision model: ScePT's ellipse keep-out around the other vehicle, linearised at a
//! point and tightened by the other vehicle's position covariance at chance level `eps`.

/// Semi-axes `(alpha_s, alpha_d)` of the keep-out ellipse around the other vehicle's centre:
/// it circumscribes the Minkowski sum of the two boxes, plus margins.
pub fn ellipse_axes(ego_lw: [f64; 2], other_lw: [f64; 2], margin: [f64; 2]) -> [f64; 2] {
    let r2 = std::f64::consts::SQRT_2;
    [
        (ego_lw[0] + other_lw[0]) / r2 + margin[0],
        (ego_lw[1] + other_lw[1]) / r2 + margin[1],
    ]
}

/// `h(p) = ((s - mu_s)/alpha_s)^2 + ((d - mu_d)/alpha_d)^2`; the keep-out is `h < 1`.
pub fn ellipse_value(p: [f64; 2], mu: [f64; 2], alpha: [f64; 2]) -> f64 {
    let a = (p[0] - mu[0]) / alpha[0];
    let b = (p[1] - mu[1]) / alpha[1];
    a * a + b * b
}

/// Unit outward normal of the ellipse level set through `p_bar`. At the centre itself the
/// gradient vanishes and `fallback_sign` picks ahead (`+1`, along `+s`) or behind (`-1`).
pub fn outward_normal(
    p_bar: [f64; 2],
    mu: [f64; 2],
    alpha: [f64; 2],
    fallback_sign: f64,
) -> [f64; 2] {
    let g = [
        (p_bar[0] - mu[0]) / (alpha[0] * alpha[0]),
        (p_bar[1] - mu[1]) / (alpha[1] * alpha[1]),
    ];
    let n = (g[0] * g[0] + g[1] * g[1]).sqrt();
    if n < 1e-12 {
        [fallback_sign.signum(), 0.0]
    } else {
        [g[0] / n, g[1] / n]
    }
}

/// Support of the ellipse in direction `n`: `r(n) = sqrt(alpha_s^2 n_s^2 + alpha_d^2 n_d^2)`.
pub fn support(n: [f64; 2], alpha: [f64; 2]) -> f64 {
    (alpha[0] * alpha[0] * n[0] * n[0] + alpha[1] * alpha[1] * n[1] * n[1]).sqrt()
}

/// The chance tightening `z_{1-eps} * sqrt(n' S n)`, capped at `cap` metres. For a Gaussian
/// other-vehicle position with covariance `S`, the half-plane `n'p >= n'mu + r + tightening`
/// is crossed with probability `eps` (exactly, below the cap).
pub fn tightening(n: [f64; 2], cov: &[[f64; 2]; 2], eps: f64, cap: f64) -> f64 {
    let var = n[0] * n[0] * cov[0][0] + 2.0 * n[0] * n[1] * cov[0][1] + n[1] * n[1] * cov[1][1];
    (normal_quantile(1.0 - eps) * var.max(0.0).sqrt()).clamp(0.0, cap.max(0.0))
}

/// The half-plane row `n' p >= offset` (before the slack) for one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HalfPlane {
    pub normal: [f64; 2],
    pub offset: f64,
}

/// Linearises the chance-tightened ellipse keep-out at `p_bar`.
pub fn half_plane(
    p_bar: [f64; 2],
    mu: [f64; 2],
    cov: &[[f64; 2]; 2],
    alpha: [f64; 2],
    eps: f64,
    cap: f64,
    fallback_sign: f64,
) -> HalfPlane {
    let n = outward_normal(p_bar, mu, alpha, fallback_sign);
    let offset = n[0] * mu[0] + n[1] * mu[1] + support(n, alpha) + tightening(n, cov, eps, cap);
    HalfPlane { normal: n, offset }
}

/// Inverse of the standard normal CDF (Acklam's rational approximation, relative error
/// below 1.2e-9 over (0, 1)).
pub fn normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969683028665376e1,
        2.209460984245205e2,
        -2.759285104469687e2,
        1.38357751867269e2,
        -3.066479806614716e1,
        2.506628277459239,
    ];
    const B: [f64; 5] = [
        -5.447609879822406e1,
        1.615858368580409e2,
        -1.556989798598866e2,
        6.680131188771972e1,
        -1.328068155288572e1,
    ];
    const C: [f64; 6] = [
        -7.784894002430293e-3,
        -3.223964580411365e-1,
        -2.400758277161838,
        -2.549732539343734,
        4.374664141464968,
        2.938163982698783,
    ];
    const D: [f64; 4] = [
        7.784695709041462e-3,
        3.224671290700398e-1,
        2.445134137142996,
        3.754408661907416,
    ];
    if p <= 0.0 {
        return f64::NEG_INFINITY;
    }
    if p >= 1.0 {
        return f64::INFINITY;
    }
    let p_low = 0.02425;
    if p < p_low {
        let q = (-2.0 * p.ln()).sqrt();
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    } else if p <= 1.0 - p_low {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    } else {
        -normal_quantile(1.0 - p)
    }
}
