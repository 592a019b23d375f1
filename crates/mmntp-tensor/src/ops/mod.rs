//! Forward passes of the elementwise, reduction, shape and indexing ops.
//!
//! Every op checks its shapes first and panics naming itself and the shapes (`#[track_caller]`
//! points at the caller). The graph is recorded through `Tensor::from_op`, only when an input
//! needs a gradient and grad mode is on.

use crate::op::Op;
use crate::shape::{broadcast_shapes, for_each2, is_suffix, Shape};
use crate::tensor::Tensor;
use rayon::prelude::*;

mod index;
mod layout;
mod products;

pub(crate) use index::DROPOUT_CHUNK;
pub(crate) use layout::permute_data;

/// Elementwise work above this many values is split across rayon threads.
pub(crate) const PAR_MIN_ELEMS: usize = 1 << 15;

/// Whether elementwise work over `n` values is split across rayon threads.
#[inline]
pub(crate) fn split_elems(n: usize) -> bool {
    n >= PAR_MIN_ELEMS && crate::tensor::parallel_allowed()
}

#[inline]
pub(crate) fn map(x: &[f32], f: impl Fn(f32) -> f32 + Sync + Send) -> Vec<f32> {
    if x.len() < crate::pool::MIN_POOLED {
        return x.iter().map(|&v| f(v)).collect();
    }
    let mut out = crate::pool::take(x.len());
    if split_elems(x.len()) {
        out.par_iter_mut()
            .zip(x.par_iter())
            .with_min_len(4096)
            .for_each(|(o, &v)| *o = f(v));
    } else {
        out.iter_mut().zip(x).for_each(|(o, &v)| *o = f(v));
    }
    out
}

#[inline]
pub(crate) fn zip_map(x: &[f32], y: &[f32], f: impl Fn(f32, f32) -> f32 + Sync + Send) -> Vec<f32> {
    if x.len() < crate::pool::MIN_POOLED {
        return x.iter().zip(y).map(|(&a, &b)| f(a, b)).collect();
    }
    let mut out = crate::pool::take(x.len());
    if split_elems(x.len()) {
        out.par_iter_mut()
            .zip(x.par_iter().zip(y.par_iter()))
            .with_min_len(4096)
            .for_each(|(o, (&a, &b))| *o = f(a, b));
    } else {
        out.iter_mut()
            .zip(x.iter().zip(y))
            .for_each(|(o, (&a, &b))| *o = f(a, b));
    }
    out
}

/// `f(x, y)` with NumPy broadcasting; fast paths for equal shapes, scalars and trailing-row
/// operands (biases, masks).
#[track_caller]
pub(crate) fn broadcast_zip(
    name: &str,
    x: &[f32],
    sx: &Shape,
    y: &[f32],
    sy: &Shape,
    f: impl Fn(f32, f32) -> f32 + Sync + Send,
) -> (Vec<f32>, Shape) {
    if sx == sy {
        return (zip_map(x, y, f), *sx);
    }
    let out = match broadcast_shapes(sx, sy) {
        Some(s) => s,
        None => panic!("{name}: shapes {sx} and {sy} do not broadcast"),
    };
    if out.numel() == 0 {
        return (Vec::new(), out);
    }
    if out == *sx && y.len() == 1 {
        let c = y[0];
        return (map(x, |a| f(a, c)), out);
    }
    if out == *sy && x.len() == 1 {
        let c = x[0];
        return (map(y, |b| f(c, b)), out);
    }
    // A trailing-row operand (a bias, positional encodings, a mask): row by row into a
    // reused buffer, every value written.
    if out == *sx && is_suffix(sy, sx) {
        let mut v = crate::pool::take(x.len());
        for (o, chunk) in v.chunks_exact_mut(y.len()).zip(x.chunks_exact(y.len())) {
            o.iter_mut()
                .zip(chunk.iter().zip(y))
                .for_each(|(o, (&a, &b))| *o = f(a, b));
        }
        return (v, out);
    }
    if out == *sy && is_suffix(sx, sy) {
        let mut v = crate::pool::take(y.len());
        for (o, chunk) in v.chunks_exact_mut(x.len()).zip(y.chunks_exact(x.len())) {
            o.iter_mut()
                .zip(x.iter().zip(chunk))
                .for_each(|(o, (&a, &b))| *o = f(a, b));
        }
        return (v, out);
    }
    let stx = crate::shape::broadcast_strides(sx, &out);
    let sty = crate::shape::broadcast_strides(sy, &out);
    let mut v = vec![0.0f32; out.numel()];
    for_each2(&out, &stx, &sty, |o, i, j| v[o] = f(x[i], y[j]));
    (v, out)
}

/// The input shape with the reduced `axes` set to 1.
#[track_caller]
fn keep_shape(name: &str, s: &Shape, axes: &[usize]) -> Shape {
    let mut k = *s;
    for &a in axes {
        assert!(a < s.rank(), "{name}: axis {a} out of range for shape {s}");
        k = k.with_dim(a, 1);
    }
    k
}

fn drop_axes(s: &Shape, axes: &[usize]) -> Shape {
    let dims: Vec<usize> = (0..s.rank())
        .filter(|d| !axes.contains(d))
        .map(|d| s[d])
        .collect();
    Shape::of(&dims)
}

/// Which reduction a loss applies to its per-sample values.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reduction {
    /// Per-sample values, shape of the inputs without the class/channel axis.
    None,
    /// `sum_i w_i l_i` (weights default to 1).
    Sum,
    /// `sum_i w_i l_i / sum_i w_i`, or the plain mean without weights; 0 when all weights are 0.
    Mean,
}

impl Tensor {
    // ---------------------------------------------------------------- binary, broadcasting

    /// `self + rhs` with broadcasting.
    #[track_caller]
    pub fn add(&self, rhs: &Tensor) -> Tensor {
        let (v, s) = broadcast_zip(
            "add",
            self.data(),
            self.shp(),
            rhs.data(),
            rhs.shp(),
            |a, b| a + b,
        );
        Tensor::from_op(v, s, self.requires_grad() || rhs.requires_grad(), || {
            Op::Add(self.clone(), rhs.clone())
        })
    }

    /// `self - rhs` with broadcasting.
    #[track_caller]
    pub fn sub(&self, rhs: &Tensor) -> Tensor {
        let (v, s) = broadcast_zip(
            "sub",
            self.data(),
            self.shp(),
            rhs.data(),
            rhs.shp(),
            |a, b| a - b,
        );
        Tensor::from_op(v, s, self.requires_grad() || rhs.requires_grad(), || {
            Op::Sub(self.clone(), rhs.clone())
        })
    }

    /// `self * rhs` elementwise with broadcasting.
    #[track_caller]
    pub fn mul(&self, rhs: &Tensor) -> Tensor {
        let (v, s) = broadcast_zip(
            "mul",
            self.data(),
            self.shp(),
            rhs.data(),
            rhs.shp(),
            |a, b| a * b,
        );
        Tensor::from_op(v, s, self.requires_grad() || rhs.requires_grad(), || {
            Op::Mul(self.clone(), rhs.clone())
        })
    }

    /// `self / rhs` elementwise with broadcasting.
    #[track_caller]
    pub fn div(&self, rhs: &Tensor) -> Tensor {
        let (v, s) = broadcast_zip(
            "div",
            self.data(),
            self.shp(),
            rhs.data(),
            rhs.shp(),
            |a, b| a / b,
        );
        Tensor::from_op(v, s, self.requires_grad() || rhs.requires_grad(), || {
            Op::Div(self.clone(), rhs.clone())
        })
    }

    // ---------------------------------------------------------------- scalar and unary

    pub fn add_scalar(&self, c: f32) -> Tensor {
        Tensor::from_op(
            map(self.data(), |x| x + c),
            *self.shp(),
            self.requires_grad(),
            || Op::AddScalar(self.clone()),
        )
    }

    pub fn sub_scalar(&self, c: f32) -> Tensor {
        self.add_scalar(-c)
    }

    pub fn mul_scalar(&self, c: f32) -> Tensor {
        Tensor::from_op(
            map(self.data(), |x| x * c),
            *self.shp(),
            self.requires_grad(),
            || Op::MulScalar(self.clone(), c),
        )
    }

    pub fn div_scalar(&self, c: f32) -> Tensor {
        self.mul_scalar(1.0 / c)
    }

    /// `c - self`.
    pub fn rsub_scalar(&self, c: f32) -> Tensor {
        self.neg().add_scalar(c)
    }

    /// `self^p` elementwise (keep `self > 0` for non-integer `p`).
    pub fn powf(&self, p: f32) -> Tensor {
        Tensor::from_op(
            map(self.data(), |x| x.powf(p)),
            *self.shp(),
            self.requires_grad(),
            || Op::Powf(self.clone(), p),
        )
    }

    /// `self * self`.
    pub fn square(&self) -> Tensor {
        Tensor::from_op(
            map(self.data(), |x| x * x),
            *self.shp(),
            self.requires_grad(),
            || Op::Powf(self.clone(), 2.0),
        )
    }

    #[allow(clippy::should_implement_trait)]
    pub fn neg(&self) -> Tensor {
        Tensor::from_op(
            map(self.data(), |x| -x),
            *self.shp(),
            self.requires_grad(),
            || Op::Neg(self.clone()),
        )
    }

    pub fn exp(&self) -> Tensor {
        Tensor::from_op(
            map(self.data(), f32::exp),
            *self.shp(),
            self.requires_grad(),
            || Op::Exp(self.clone()),
        )
    }

    pub fn log(&self) -> Tensor {
        Tensor::from_op(
            map(self.data(), f32::ln),
            *self.shp(),
            self.requires_grad(),
            || Op::Log(self.clone()),
        )
    }

    pub fn tanh(&self) -> Tensor {
        Tensor::from_op(
            map(self.data(), f32::tanh),
            *self.shp(),
            self.requires_grad(),
            || Op::Tanh(self.clone()),
        )
    }

    pub fn sigmoid(&self) -> Tensor {
        let f = |x: f32| {
            if x >= 0.0 {
                1.0 / (1.0 + (-x).exp())
            } else {
                let e = x.exp();
                e / (1.0 + e)
            }
        };
        Tensor::from_op(
            map(self.data(), f),
            *self.shp(),
            self.requires_grad(),
            || Op::Sigmoid(self.clone()),
        )
    }

    /// `max(x, 0)`; the gradient at exactly 0 is taken as 0.
    pub fn relu(&self) -> Tensor {
        Tensor::from_op(
            map(self.data(), |x| x.max(0.0)),
            *self.shp(),
            self.requires_grad(),
            || Op::Relu(self.clone()),
        )
    }

    pub fn sqrt(&self) -> Tensor {
        Tensor::from_op(
            map(self.data(), f32::sqrt),
            *self.shp(),
            self.requires_grad(),
            || Op::Sqrt(self.clone()),
        )
    }

    // ---------------------------------------------------------------- reductions

    /// Sum over `axes`; `keepdim` keeps them as size-1 dims.
    #[track_caller]
    pub fn sum(&self, axes: &[usize], keepdim: bool) -> Tensor {
        self.reduce("sum", axes, keepdim, 1.0)
    }

    /// Mean over `axes`; `keepdim` keeps them as size-1 dims.
    #[track_caller]
    pub fn mean(&self, axes: &[usize], keepdim: bool) -> Tensor {
        let keep = keep_shape("mean", self.shp(), axes);
        let count = self.numel() / keep.numel().max(1);
        self.reduce("mean", axes, keepdim, 1.0 / count.max(1) as f32)
    }

    /// Sum of all values, a scalar `[]`.
    pub fn sum_all(&self) -> Tensor {
        let axes: Vec<usize> = (0..self.rank()).collect();
        self.reduce("sum_all", &axes, false, 1.0)
    }

    /// Mean of all values, a scalar `[]`.
    pub fn mean_all(&self) -> Tensor {
        let axes: Vec<usize> = (0..self.rank()).collect();
        self.reduce("mean_all", &axes, false, 1.0 / self.numel().max(1) as f32)
    }

    #[track_caller]
    fn reduce(&self, name: &str, axes: &[usize], keepdim: bool, scale: f32) -> Tensor {
        let keep = keep_shape(name, self.shp(), axes);
        let mut v = crate::shape::reduce_sum(self.data(), self.shp(), &keep);
        if scale != 1.0 {
            v.iter_mut().for_each(|x| *x *= scale);
        }
        let out = if keepdim {
            keep
        } else {
            drop_axes(self.shp(), axes)
        };
        Tensor::from_op(v, out, self.requires_grad(), || Op::Sum {
            input: self.clone(),
            keep,
            scale,
        })
    }
}

macro_rules! bin_operator {
    ($trait:ident, $method:ident, $scalar:expr) => {
        impl std::ops::$trait<&Tensor> for &Tensor {
            type Output = Tensor;
            #[track_caller]
            fn $method(self, rhs: &Tensor) -> Tensor {
                Tensor::$method(self, rhs)
            }
        }
        impl std::ops::$trait<Tensor> for Tensor {
            type Output = Tensor;
            #[track_caller]
            fn $method(self, rhs: Tensor) -> Tensor {
                Tensor::$method(&self, &rhs)
            }
        }
        impl std::ops::$trait<f32> for &Tensor {
            type Output = Tensor;
            fn $method(self, rhs: f32) -> Tensor {
                $scalar(self, rhs)
            }
        }
        impl std::ops::$trait<f32> for Tensor {
            type Output = Tensor;
            fn $method(self, rhs: f32) -> Tensor {
                $scalar(&self, rhs)
            }
        }
    };
}

bin_operator!(Add, add, Tensor::add_scalar);
bin_operator!(Sub, sub, Tensor::sub_scalar);
bin_operator!(Mul, mul, Tensor::mul_scalar);
bin_operator!(Div, div, Tensor::div_scalar);

impl std::ops::Neg for &Tensor {
    type Output = Tensor;
    fn neg(self) -> Tensor {
        Tensor::neg(self)
    }
}

impl std::ops::Neg for Tensor {
    type Output = Tensor;
    fn neg(self) -> Tensor {
        Tensor::neg(&self)
    }
}
