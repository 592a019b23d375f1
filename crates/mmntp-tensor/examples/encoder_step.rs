//! Times forward + backward of one transformer encoder layer at the MMnTP size
//! (B=32, T=15, d=512, 8 heads, ff=128), the shape of the model's hot loop.
//! `cargo run --release -p mmntp-tensor --example encoder_step`

use mmntp_tensor::{Reduction, Tensor};
use std::time::Instant;

fn main() {
    let (b, t, d, h, ff) = (32usize, 15usize, 512usize, 8usize, 128usize);
    let dh = d / h;
    let p = |shape: &[usize], seed: u64| Tensor::randn(shape, 0.0, 0.02, seed).to_param();
    let (wq, wk, wv, wo) = (p(&[d, d], 1), p(&[d, d], 2), p(&[d, d], 3), p(&[d, d], 4));
    let (w1, w2) = (p(&[d, ff], 5), p(&[ff, d], 6));
    let (b1, b2) = (p(&[ff], 7), p(&[d], 8));
    let (g1, be1) = (
        Tensor::ones(&[d]).to_param(),
        Tensor::zeros(&[d]).to_param(),
    );
    let x = Tensor::randn(&[b, t, d], 0.0, 1.0, 9);
    let causal: Vec<f32> = (0..t * t)
        .map(|i| {
            if i % t > i / t {
                f32::NEG_INFINITY
            } else {
                0.0
            }
        })
        .collect();
    let mask = Tensor::new(causal, &[t, t]);
    let targets: Vec<usize> = (0..b * t).map(|i| i % 7).collect();
    let step = || {
        let heads = |w: &Tensor| x.matmul(w).reshape(&[b, t, h, dh]).permute(&[0, 2, 1, 3]);
        let (q, k, v) = (heads(&wq), heads(&wk), heads(&wv));
        let att = q
            .matmul_t(&k)
            .mul_scalar(1.0 / (dh as f32).sqrt())
            .softmax_masked(&mask);
        let ctx = att.matmul(&v).permute(&[0, 2, 1, 3]).reshape(&[b, t, d]);
        let x1 = x
            .add(&ctx.matmul(&wo).dropout(0.1, 3))
            .layer_norm(&g1, &be1, 1e-5);
        let f = x1.matmul(&w1).add(&b1).relu().matmul(&w2).add(&b2);
        let y = x1.add(&f);
        let loss = y
            .narrow(2, 0, 7)
            .cross_entropy(&targets, None, Reduction::Mean);
        let t0 = Instant::now();
        let g = loss.backward();
        let bw = t0.elapsed();
        (g.len(), bw)
    };
    step();
    let mut best = f64::INFINITY;
    let mut best_bw = f64::INFINITY;
    for _ in 0..10 {
        let t0 = Instant::now();
        let (_, bw) = step();
        best = best.min(t0.elapsed().as_secs_f64());
        best_bw = best_bw.min(bw.as_secs_f64());
    }
    println!(
        "encoder layer step: {:.2} ms (backward {:.2} ms)",
        best * 1e3,
        best_bw * 1e3
    );
}
