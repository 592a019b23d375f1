//! The embedded projection's dropped-feature products (training with input dropout): the
//! forward correction and the backward dots and weight gradient, on `BLOCK`-wide panels.
//!
//! The arithmetic is written on fixed-size arrays (`[f32; BLOCK]`, an 8 x 8 sum tree) that
//! every level vectorises the same way: the rounding is the same on every instruction set.

use crate::embedded::{panel_count, ByFeature, Dims, Dropped, BLOCK};

/// Runs [`Subtract`] at the dispatched level.
pub(crate) fn dispatch_subtract(op: Subtract<'_>) {
    super::dispatch(op)
}

/// Runs [`Backward`] at the dispatched level.
pub(crate) fn dispatch_backward(op: Backward<'_>) {
    super::dispatch(op)
}

/// `y_t = (y_t - sum_{j in D_t} z_tj W^T[j]) / (1 - p) + b` for every token. A kernel
/// rather than a closure for [`super::vectorised`]: a closure this large is not inlined into
/// the dispatcher and would run the baseline SSE2 code.
pub(crate) struct Subtract<'a> {
    pub(crate) y: &'a mut [f32],
    pub(crate) dropped: &'a Dropped,
    pub(crate) bias: &'a [f32],
    pub(crate) dims: Dims,
}

impl pulp::WithSimd for Subtract<'_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        let Subtract {
            y,
            dropped,
            bias,
            dims,
        } = self;
        let Dims { tokens, d, n, .. } = dims;
        for b in 0..panel_count(n) {
            let (c0, width) = (b * BLOCK, BLOCK.min(n - b * BLOCK));
            let panel = &dropped.panels[b * d * BLOCK..(b + 1) * d * BLOCK];
            let bias = &bias[c0..c0 + width];
            for i in 0..tokens {
                let row = &mut y[i * n + c0..i * n + c0 + width];
                let mut acc = [0.0f32; BLOCK];
                acc[..width].copy_from_slice(row);
                for e in dropped.start[i]..dropped.start[i + 1] {
                    let (j, z) = (dropped.feature[e] as usize, dropped.value[e]);
                    let w: &[f32; BLOCK] = panel[j * BLOCK..(j + 1) * BLOCK]
                        .try_into()
                        .expect("panel row");
                    for c in 0..BLOCK {
                        acc[c] -= z * w[c];
                    }
                }
                for ((o, &a), &bc) in row.iter_mut().zip(&acc).zip(bias) {
                    *o = a * dropped.scale + bc;
                }
            }
        }
    }
}

/// Per dropped entry `(t, j)` (in [`ByFeature`] order) `W^T[j] . dy_t` when `dots` is
/// given; `dW[:, j] -= scale sum_t z_tj dy_t` when `dw` is given. See [`Subtract`].
pub(crate) struct Backward<'a> {
    pub(crate) g: &'a [f32],
    pub(crate) dropped: &'a Dropped,
    pub(crate) groups: &'a ByFeature,
    pub(crate) dims: Dims,
    pub(crate) dots: Option<&'a mut [f32]>,
    pub(crate) dw: Option<&'a mut [f32]>,
}

impl pulp::WithSimd for Backward<'_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        let Backward {
            g,
            dropped,
            groups,
            dims,
            mut dots,
            mut dw,
        } = self;
        let Dims { tokens, d, n, .. } = dims;
        // One panel of dy, and of sum_t z_tj dy_t per feature, contiguous.
        let mut g_panel = vec![0.0f32; tokens * BLOCK];
        let mut q_panel = vec![0.0f32; d * BLOCK];
        for b in 0..panel_count(n) {
            let (c0, width) = (b * BLOCK, BLOCK.min(n - b * BLOCK));
            let panel = &dropped.panels[b * d * BLOCK..(b + 1) * d * BLOCK];
            for (i, dst) in g_panel.chunks_exact_mut(BLOCK).enumerate() {
                dst[..width].copy_from_slice(&g[i * n + c0..i * n + c0 + width]);
                // The padding multiplies the zero padding of `W^T`: keep it finite.
                dst[width..].fill(0.0);
            }
            for j in 0..d {
                let w: &[f32; BLOCK] = panel[j * BLOCK..(j + 1) * BLOCK]
                    .try_into()
                    .expect("panel row");
                let mut q = [0.0f32; BLOCK];
                for e in groups.start[j]..groups.start[j + 1] {
                    let i = groups.token[e] as usize;
                    let gi: &[f32; BLOCK] = g_panel[i * BLOCK..(i + 1) * BLOCK]
                        .try_into()
                        .expect("panel row");
                    if dw.is_some() {
                        let z = groups.value[e];
                        for c in 0..BLOCK {
                            q[c] += z * gi[c];
                        }
                    }
                    if let Some(dots) = dots.as_deref_mut() {
                        dots[e] += dot(w, gi);
                    }
                }
                q_panel[j * BLOCK..(j + 1) * BLOCK].copy_from_slice(&q);
            }
            if let Some(dw) = dw.as_deref_mut() {
                // dW rows c0.. take the panel's columns: eight features at a time, so each
                // dW row gets a contiguous run and each q row is reread from L1.
                for j0 in (0..d).step_by(8) {
                    let j1 = (j0 + 8).min(d);
                    for c in 0..width {
                        let row = &mut dw[(c0 + c) * d + j0..(c0 + c) * d + j1];
                        for (jj, o) in row.iter_mut().enumerate() {
                            *o -= dropped.scale * q_panel[(j0 + jj) * BLOCK + c];
                        }
                    }
                }
            }
        }
    }
}

/// `w . g` as eight products of eight lanes summed in a fixed tree: vector instructions
/// without a loop-carried chain, and the same rounding on every instruction set.
#[inline(always)]
fn dot(w: &[f32; BLOCK], g: &[f32; BLOCK]) -> f32 {
    let mut p = [[0.0f32; 8]; 8];
    for v in 0..8 {
        for l in 0..8 {
            p[v][l] = w[v * 8 + l] * g[v * 8 + l];
        }
    }
    let mut s = [0.0f32; 8];
    for l in 0..8 {
        s[l] = ((p[0][l] + p[1][l]) + (p[2][l] + p[3][l]))
            + ((p[4][l] + p[5][l]) + (p[6][l] + p[7][l]));
    }
    ((s[0] + s[1]) + (s[2] + s[3])) + ((s[4] + s[5]) + (s[6] + s[7]))
}
