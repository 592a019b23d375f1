//! Matmul throughput next to a direct faer call on the same buffers, and per-op overhead.
//!
//! Prints human-readable lines, then as its last line one JSON object (read by
//! `cargo xtask bench tensor`). Each figure is the best of several timed repetitions, which
//! is the least noisy estimate on a shared machine.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use mmntp_tensor::{NoGradGuard, Tensor};
use std::hint::black_box;
use std::time::Instant;

/// Best seconds per call of `f` over `reps` timed batches of `iters` calls.
fn best_seconds(reps: usize, iters: usize, mut f: impl FnMut()) -> f64 {
    f();
    let mut best = f64::INFINITY;
    for _ in 0..reps {
        let t = Instant::now();
        for _ in 0..iters {
            f();
        }
        best = best.min(t.elapsed().as_secs_f64() / iters as f64);
    }
    best
}

/// Best seconds per call of `a` and of `b`, timed in alternation so that both see the same
/// machine load.
fn race(reps: usize, iters: usize, mut a: impl FnMut(), mut b: impl FnMut()) -> (f64, f64) {
    a();
    b();
    let (mut best_a, mut best_b) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..reps {
        best_a = best_a.min(best_seconds(1, iters, &mut a));
        best_b = best_b.min(best_seconds(1, iters, &mut b));
    }
    (best_a, best_b)
}

fn par_for(m: usize, n: usize, k: usize) -> Par {
    // Same rule as the library: sequential below 256^3 multiply-adds.
    if m * n * k >= 256 * 256 * 256 {
        Par::rayon(0)
    } else {
        Par::Seq
    }
}

struct MatmulResult {
    name: &'static str,
    lib_gflops: f64,
    faer_gflops: f64,
}

fn plain(
    name: &'static str,
    m: usize,
    k: usize,
    n: usize,
    reps: usize,
    iters: usize,
) -> MatmulResult {
    let a = Tensor::rand_uniform(&[m, k], -1.0, 1.0, 1);
    let b = Tensor::rand_uniform(&[k, n], -1.0, 1.0, 2);
    let flops = 2.0 * (m * n * k) as f64;
    let _guard = NoGradGuard::new();
    let mut dst = vec![0.0f32; m * n];
    let (lib, direct) = race(
        reps,
        iters,
        || {
            black_box(a.matmul(&b));
        },
        || {
            let out = MatMut::from_row_major_slice_mut(&mut dst, m, n);
            matmul(
                out,
                Accum::Replace,
                MatRef::from_row_major_slice(a.data(), m, k),
                MatRef::from_row_major_slice(b.data(), k, n),
                1.0f32,
                par_for(m, n, k),
            );
            black_box(&dst);
        },
    );
    MatmulResult {
        name,
        lib_gflops: flops / lib / 1e9,
        faer_gflops: flops / direct / 1e9,
    }
}

fn attention(reps: usize, iters: usize) -> MatmulResult {
    let (bsz, t, d) = (8, 15, 64);
    let q = Tensor::rand_uniform(&[bsz, t, d], -1.0, 1.0, 3);
    let kt = Tensor::rand_uniform(&[bsz, t, d], -1.0, 1.0, 4);
    let flops = 2.0 * (bsz * t * t * d) as f64;
    let _guard = NoGradGuard::new();
    let mut dst = vec![0.0f32; bsz * t * t];
    let (lib, direct) = race(
        reps,
        iters,
        || {
            black_box(q.matmul_t(&kt));
        },
        || {
            for bi in 0..bsz {
                let out =
                    MatMut::from_row_major_slice_mut(&mut dst[bi * t * t..(bi + 1) * t * t], t, t);
                let qs = &q.data()[bi * t * d..(bi + 1) * t * d];
                let ks = &kt.data()[bi * t * d..(bi + 1) * t * d];
                matmul(
                    out,
                    Accum::Replace,
                    MatRef::from_row_major_slice(qs, t, d),
                    MatRef::from_row_major_slice(ks, t, d).transpose(),
                    1.0f32,
                    Par::Seq,
                );
            }
            black_box(&dst);
        },
    );
    MatmulResult {
        name: "attn_8x15x64",
        lib_gflops: flops / lib / 1e9,
        faer_gflops: flops / direct / 1e9,
    }
}

fn main() {
    let results = [
        plain("mm_512x512x512", 512, 512, 512, 7, 4),
        plain("mm_2048x512x512", 2048, 512, 512, 5, 2),
        attention(7, 2000),
    ];
    let x = Tensor::rand_uniform(&[4, 4], -1.0, 1.0, 5);
    let y = Tensor::rand_uniform(&[4, 4], -1.0, 1.0, 6);
    let add_ns = best_seconds(7, 100_000, || {
        black_box(x.add(&y));
    }) * 1e9;
    let (xp, yp) = (x.to_param(), y.to_param());
    let add_grad_ns = best_seconds(7, 100_000, || {
        black_box(xp.add(&yp));
    }) * 1e9;
    // Forward + backward of one recorded add, reduced to a scalar.
    let add_backward_ns = best_seconds(5, 20_000, || {
        black_box(xp.add(&yp).sum_all().backward());
    }) * 1e9;

    let mut fields = Vec::new();
    for r in &results {
        println!(
            "{:<18} lib {:>7.2} GFLOP/s   faer {:>7.2} GFLOP/s   ratio {:.3}",
            r.name,
            r.lib_gflops,
            r.faer_gflops,
            r.lib_gflops / r.faer_gflops
        );
        fields.push(format!(
            "\"{}\":{{\"lib_gflops\":{:.3},\"faer_gflops\":{:.3},\"ratio\":{:.4}}}",
            r.name,
            r.lib_gflops,
            r.faer_gflops,
            r.lib_gflops / r.faer_gflops
        ));
    }
    println!("add [4,4] constants      {add_ns:>8.1} ns/op");
    println!("add [4,4] recording      {add_grad_ns:>8.1} ns/op");
    println!("add+sum+backward [4,4]   {add_backward_ns:>8.1} ns");
    fields.push(format!("\"add_4x4_no_grad_ns\":{add_ns:.1}"));
    fields.push(format!("\"add_4x4_grad_ns\":{add_grad_ns:.1}"));
    fields.push(format!("\"add_sum_backward_4x4_ns\":{add_backward_ns:.1}"));
    fields.push(format!("\"threads\":{}", rayon::current_num_threads()));
    println!("{{{}}}", fields.join(","));
}
