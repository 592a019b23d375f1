use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use std::time::Instant;
fn main() {
    let (rows, n_in, n_out) = (6usize, 512usize, 1536usize);
    let x: Vec<f32> = (0..rows * n_in).map(|i| (i % 7) as f32 * 0.1).collect();
    let w: Vec<f32> = (0..n_out * n_in).map(|i| (i % 13) as f32 * 0.01).collect();
    let mut out = vec![0.0f32; rows * n_out];
    for (name, variant) in [("xWt", 0), ("Wxt", 1), ("Wxt-par2", 2), ("xWt-par2", 3)] {
        let par = if variant >= 2 {
            Par::rayon(2)
        } else {
            Par::Seq
        };
        let t = Instant::now();
        let reps = 2000;
        for _ in 0..reps {
            if variant == 0 || variant == 3 {
                let lhs = MatRef::from_row_major_slice(&x, rows, n_in);
                let rhs = MatRef::from_row_major_slice(&w, n_out, n_in).transpose();
                matmul(
                    MatMut::from_row_major_slice_mut(&mut out, rows, n_out),
                    Accum::Replace,
                    lhs,
                    rhs,
                    1.0f32,
                    par,
                );
            } else {
                let lhs = MatRef::from_row_major_slice(&w, n_out, n_in);
                let rhs = MatRef::from_row_major_slice(&x, rows, n_in).transpose();
                matmul(
                    MatMut::from_row_major_slice_mut(&mut out, rows, n_out).transpose_mut(),
                    Accum::Replace,
                    lhs,
                    rhs,
                    1.0f32,
                    par,
                );
            }
        }
        let us = t.elapsed().as_secs_f64() * 1e6 / reps as f64;
        println!(
            "{name}: {us:.1} us  {:.1} GFLOP/s  out0 {}",
            2.0 * (rows * n_in * n_out) as f64 / us / 1e3,
            out[7]
        );
    }
}
