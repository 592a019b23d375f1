//! Every hand-written SIMD kernel of the workspace, and the one dispatcher they run through.
//!
//! One idiom: a kernel is a [`pulp::WithSimd`] whose body is generic over [`pulp::Simd`], run
//! by [`dispatch`] for the best instruction set of the CPU ([`Level`]: AVX-512 as pulp's
//! `V4`, AVX2 + FMA as `V3`, or portable scalar code). The same generic body is compiled for
//! every level, so the level this machine tests is the code every machine runs; the kernel
//! tests force each level the CPU has ([`with_level`]) against an f64 or scalar reference.
//!
//! `MMNTP_SIMD=scalar|v3|v4` caps the level (to measure the AVX2 path on an AVX-512 machine,
//! or to rule SIMD out of a numerical difference). faer's matrix products choose their own
//! kernels ([`faer_instruction_set`]): the cap does not reach them.
//!
//! - [`few_rows`]: products of 1-16 rows with a weight read in place (the decoder's steps);
//! - [`norm`]: the inference path's fused residual add and layer norm;
//! - [`attention`]: the inference path's scaled dot-product attention, and [`dot`];
//! - `softmax`, `dropped` (crate-private): the training path's attention softmax and the
//!   embedded projection's dropped-feature products.

pub mod attention;
pub(crate) mod dropped;
pub mod few_rows;
pub mod norm;
pub(crate) mod softmax;

pub use attention::{attention, dot, AttentionInputs};
pub use few_rows::{linear_few_rows, rows_times_kn, rows_times_nk, NkOperands, FEW_ROWS};
pub use norm::add_layer_norm;

use std::cell::Cell;
use std::sync::OnceLock;

use pulp::WithSimd;

/// An instruction set the kernels are compiled for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Level {
    /// Portable code, one lane (pulp's `Scalar`).
    Scalar,
    /// x86-64-v3: AVX2 and FMA, 8 `f32` lanes (pulp's `V3`).
    V3,
    /// x86-64-v4: AVX-512 F/BW/CD/DQ/VL, 16 `f32` lanes (pulp's `V4`).
    V4,
}

impl Level {
    /// The name used by `MMNTP_SIMD` and the benchmark reports.
    pub fn name(self) -> &'static str {
        match self {
            Level::Scalar => "scalar",
            Level::V3 => "v3 (avx2+fma)",
            Level::V4 => "v4 (avx512)",
        }
    }

    /// `f32` lanes of one vector.
    pub fn lanes(self) -> usize {
        match self {
            Level::Scalar => 1,
            Level::V3 => 8,
            Level::V4 => 16,
        }
    }

    /// Whether this CPU can run the level.
    pub fn supported(self) -> bool {
        match self {
            Level::Scalar => true,
            #[cfg(target_arch = "x86_64")]
            Level::V3 => pulp::x86::V3::try_new().is_some(),
            #[cfg(target_arch = "x86_64")]
            Level::V4 => pulp::x86::V4::try_new().is_some(),
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    fn parse(s: &str) -> Option<Level> {
        match s.trim().to_ascii_lowercase().as_str() {
            "scalar" | "none" | "off" => Some(Level::Scalar),
            "v3" | "avx2" => Some(Level::V3),
            "v4" | "avx512" => Some(Level::V4),
            _ => None,
        }
    }
}

/// Every level this CPU can run, lowest first (`Scalar` always).
pub fn supported_levels() -> Vec<Level> {
    [Level::Scalar, Level::V3, Level::V4]
        .into_iter()
        .filter(|l| l.supported())
        .collect()
}

/// The best level of the CPU, capped by `MMNTP_SIMD` (read once per process).
pub fn process_level() -> Level {
    static LEVEL: OnceLock<Level> = OnceLock::new();
    *LEVEL.get_or_init(|| {
        let best = supported_levels().last().copied().unwrap_or(Level::Scalar);
        match std::env::var("MMNTP_SIMD") {
            Ok(v) if !v.is_empty() => match Level::parse(&v) {
                Some(cap) => best.min(cap),
                None => {
                    eprintln!(
                        "mmntp: MMNTP_SIMD={v:?} is not one of scalar, v3, v4; using {}",
                        best.name()
                    );
                    best
                }
            },
            _ => best,
        }
    })
}

thread_local! {
    static FORCED: Cell<Option<Level>> = const { Cell::new(None) };
}

/// The level [`dispatch`] uses on this thread.
pub fn level() -> Level {
    FORCED.with(Cell::get).unwrap_or_else(process_level)
}

/// Runs `f` with every kernel on this thread (not on threads it spawns) at `level`; for tests
/// that compare the levels. Panics when the CPU cannot run `level`.
pub fn with_level<R>(level: Level, f: impl FnOnce() -> R) -> R {
    assert!(level.supported(), "this CPU cannot run {}", level.name());
    struct Restore(Option<Level>);
    impl Drop for Restore {
        fn drop(&mut self) {
            FORCED.with(|c| c.set(self.0));
        }
    }
    let _restore = Restore(FORCED.with(|c| c.replace(Some(level))));
    f()
}

/// Runs the kernel `op` compiled for [`level`].
#[inline(always)]
pub fn dispatch<Op: WithSimd>(op: Op) -> Op::Output {
    match level() {
        #[cfg(target_arch = "x86_64")]
        Level::V4 => match pulp::x86::V4::try_new() {
            Some(simd) => pulp::Simd::vectorize(simd, op),
            None => op.with_simd(pulp::Scalar::new()),
        },
        #[cfg(target_arch = "x86_64")]
        Level::V3 => match pulp::x86::V3::try_new() {
            Some(simd) => pulp::Simd::vectorize(simd, op),
            None => op.with_simd(pulp::Scalar::new()),
        },
        _ => op.with_simd(pulp::Scalar::new()),
    }
}

/// Runs `f` compiled for [`level`], so plain loops inlined into it vectorise 8 (AVX2) or 16
/// (AVX-512) `f32` wide instead of the baseline SSE2's four. Arithmetic is unchanged: Rust
/// never fuses a multiply and an add on its own, so results are bit-identical on every path
/// (a loop that sums into one accumulator is not vectorised at all; the kernels here keep
/// fixed-width partial sums).
///
/// Only code inlined into `f` benefits: keep the loop in the closure (or in
/// `#[inline(always)]` helpers), not behind a call. A large body should be a [`WithSimd`]
/// kernel in this module instead.
#[inline(always)]
pub fn vectorised<R>(f: impl FnOnce() -> R) -> R {
    dispatch(f)
}

/// The instruction set faer's f32 products use on this CPU: its large products
/// (`m n k > 4096`) go to `private-gemm-x86`, which picks AVX-512 itself when the CPU has
/// it; the small ones and its matrix-vector paths go through pulp, with AVX-512 when faer's
/// `nightly` feature (on in this workspace) is built. `MMNTP_SIMD` does not reach faer.
pub fn faer_instruction_set() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            return "avx512";
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            return "avx2+fma";
        }
    }
    "portable"
}

#[cfg(test)]
pub(crate) mod testing {
    /// Proptest cases: `PROPTEST_CASES` when set (CI's stress runs), else 64.
    pub(crate) fn cases() -> u32 {
        std::env::var("PROPTEST_CASES")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(64)
    }

    /// Values in [-1, 1) from a xorshift stream.
    pub(crate) fn values(n: usize, seed: u64) -> Vec<f32> {
        let mut state = seed | 1;
        (0..n)
            .map(|_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                ((state >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
            })
            .collect()
    }

    /// The awkward lengths every kernel is tested on: empty, one, around the 8 and 16 lanes
    /// of AVX2 and AVX-512 and their multiples.
    pub(crate) const SIZES: [usize; 14] = [0, 1, 2, 7, 8, 9, 15, 16, 17, 31, 33, 47, 64, 65];
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn forcing_a_level_holds_inside_and_is_undone_after() {
        let outside = level();
        for l in supported_levels() {
            with_level(l, || assert_eq!(level(), l));
            assert_eq!(level(), outside);
        }
        assert!(supported_levels().contains(&Level::Scalar));
    }

    #[test]
    fn the_cap_names_parse() {
        assert_eq!(Level::parse("v3"), Some(Level::V3));
        assert_eq!(Level::parse(" AVX512 "), Some(Level::V4));
        assert_eq!(Level::parse("scalar"), Some(Level::Scalar));
        assert_eq!(Level::parse("sse9"), None);
    }

    /// The dispatched kernel really runs at the forced level: pulp's lane count shows it.
    #[test]
    fn dispatch_runs_the_forced_level() {
        struct Lanes;
        impl WithSimd for Lanes {
            type Output = usize;
            #[inline(always)]
            fn with_simd<S: pulp::Simd>(self, _: S) -> usize {
                S::F32_LANES
            }
        }
        for l in supported_levels() {
            assert_eq!(with_level(l, || dispatch(Lanes)), l.lanes(), "{l:?}");
        }
    }
}
