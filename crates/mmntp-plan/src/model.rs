//! The ego model: a triple integrator per road axis (jerk in), exact zero-order hold.

/// State `[s, v, a, d, vd, ad]`: position, speed and acceleration along the road, then the same across it.
pub type State = [f64; 6];
/// Input `[js, jd]`: longitudinal and lateral jerk.
pub type Input = [f64; 2];

/// Index of each state component.
pub mod ix {
    pub const S: usize = 0;
    pub const V: usize = 1;
    pub const A: usize = 2;
    pub const D: usize = 3;
    pub const VD: usize = 4;
    pub const AD: usize = 5;
}

/// One axis: `A1 = [[1, h, h^2/2], [0, 1, h], [0, 0, 1]]`.
pub fn axis_a(h: f64) -> [[f64; 3]; 3] {
    [[1.0, h, h * h / 2.0], [0.0, 1.0, h], [0.0, 0.0, 1.0]]
}

/// One axis: `B1 = [h^3/6, h^2/2, h]`.
pub fn axis_b(h: f64) -> [f64; 3] {
    [h * h * h / 6.0, h * h / 2.0, h]
}

/// `x_{k+1} = A x_k + B u_k` with `A = blkdiag(A1, A1)`, `B = blkdiag(B1, B1)`.
pub fn step(x: &State, u: &Input, h: f64) -> State {
    let a = axis_a(h);
    let b = axis_b(h);
    let mut out = [0.0; 6];
    for (axis, &ua) in u.iter().enumerate() {
        let o = 3 * axis;
        for r in 0..3 {
            let mut acc = b[r] * ua;
            for c in 0..3 {
                acc += a[r][c] * x[o + c];
            }
            out[o + r] = acc;
        }
    }
    out
}

/// States `x_1..x_H` from `x_0` and `u_0..u_{H-1}`.
pub fn rollout(x0: &State, inputs: &[Input], h: f64) -> Vec<State> {
    let mut x = *x0;
    inputs
        .iter()
        .map(|u| {
            x = step(&x, u, h);
            x
        })
        .collect()
}
