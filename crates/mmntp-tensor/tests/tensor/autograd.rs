//! Graph mechanics: accumulation, deep chains, no_grad, gradient stores across threads.

use crate::common;

use approx::assert_abs_diff_eq;
use common::check_grad;
use mmntp_tensor::{no_grad, AttentionSpec, NoGradGuard, Reduction, Tensor};
use proptest::prelude::*;

#[test]
fn reused_tensor_accumulates() {
    // y = x*x + 3x + x  =>  dy/dx = 2x + 4; at x = [1, -2]: [6, 0]
    let x = Tensor::param(vec![1.0, -2.0], &[2]);
    let y = x.mul(&x).add(&x.mul_scalar(3.0)).add(&x).sum_all();
    let g = y.backward();
    assert_eq!(g.get(&x).unwrap().to_vec(), vec![6.0, 0.0]);
    // Only the leaf is kept: intermediates are freed once consumed.
    assert_eq!(g.len(), 1);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 16, ..ProptestConfig::default() })]

    /// A composed graph reusing `x` in several places (matmul with itself, a residual, a
    /// normalisation and a softmax), checked against the central difference.
    #[test]
    fn composed_graph_with_reuse(n in 2usize..4, seed in any::<u64>()) {
        let x = (Tensor::rand_uniform(&[n, n], -1.0, 1.0, seed).to_vec(), vec![n, n]);
        let w = (Tensor::rand_uniform(&[n], 0.5, 1.5, seed ^ 1).to_vec(), vec![n]);
        check_grad(&[x, w], |t| {
            let (x, w) = (&t[0], &t[1]);
            let h = x.matmul(x).add(x).tanh();
            let z = h.layer_norm(w, &Tensor::zeros(&[n]), 0.1).mul(x);
            z.softmax().mul(&x.exp()).sum(&[1], false)
        })?;
    }
}

#[test]
fn deep_chain_backward_and_drop() {
    // y = x * c^100000  =>  dy/dx = c^100000, with c the f32 nearest 1.00001
    // (1.0000100136): exp(1e5 * ln c) = 2.72191, computed here in f64.
    let x = Tensor::param(vec![1.0], &[1]);
    let mut y = x.clone();
    for _ in 0..100_000 {
        y = y.mul_scalar(1.000_01);
    }
    assert_eq!(y.graph_len(), 100_000);
    let g = y.backward();
    let expected = (1.000_01f32 as f64).powi(100_000) as f32;
    assert_abs_diff_eq!(g.get(&x).unwrap().item(), expected, epsilon = 2e-3);
    drop(g);
    // Dropping the chain must not recurse 10^5 deep.
    drop(y);
    // A chain through two-input ops, dropped without a backward pass.
    let mut z = x.clone();
    for _ in 0..100_000 {
        z = z.add(&x);
    }
    drop(z);
}

#[test]
fn no_grad_records_nothing() {
    let w = Tensor::param(vec![0.5; 6], &[2, 3]);
    let x = Tensor::ones(&[4, 2]);
    let y = no_grad(|| x.matmul(&w).tanh().softmax());
    assert!(!y.requires_grad());
    assert!(!y.has_op());
    assert_eq!(y.graph_len(), 0);
    assert!(y.sum_all().backward().is_empty());
    {
        let _guard = NoGradGuard::new();
        let z = w.exp().cross_entropy(&[0, 1], None, Reduction::Mean);
        assert!(!z.has_op());
    }
    // Recording is back on after the scope, and constants alone never record.
    let r = x.matmul(&w);
    assert!(r.has_op());
    assert_eq!(r.graph_len(), 1);
    assert!(!x.exp().add(&x).has_op());
}

#[test]
fn grad_stores_from_two_threads_sum_to_the_full_batch() {
    let w = Tensor::param(Tensor::randn(&[3, 2], 0.0, 1.0, 9).to_vec(), &[3, 2]);
    let x = Tensor::randn(&[8, 3], 0.0, 1.0, 10);
    let targets = [0usize, 1, 1, 0, 1, 0, 0, 1];
    let loss = |rows: std::ops::Range<usize>| {
        let xs = x.narrow(0, rows.start, rows.len());
        xs.matmul(&w)
            .cross_entropy(&targets[rows], None, Reduction::Sum)
            .backward()
    };
    let full = loss(0..8);
    let (mut a, b) = rayon::join(|| loss(0..4), || loss(4..8));
    a.accumulate(b);
    let (ga, gf) = (a.get(&w).unwrap().to_vec(), full.get(&w).unwrap().to_vec());
    assert_eq!(ga.len(), gf.len());
    for (p, q) in ga.iter().zip(&gf) {
        assert_abs_diff_eq!(p, q, epsilon = 1e-5);
    }
}

#[test]
fn update_data_keeps_identity() {
    let mut w = Tensor::param(vec![1.0, 2.0], &[2]);
    let id = w.id();
    let snapshot = w.clone();
    w.update_data(|d| d.iter_mut().for_each(|v| *v -= 0.5));
    assert_eq!(w.id(), id);
    assert!(w.requires_grad());
    assert_eq!(w.to_vec(), vec![0.5, 1.5]);
    // The shared clone kept the old values (copy-on-write).
    assert_eq!(snapshot.to_vec(), vec![1.0, 2.0]);
    let g = w.mul(&w).sum_all().backward();
    assert_eq!(g.get(&snapshot).unwrap().to_vec(), vec![1.0, 3.0]);
}

/// The fused attention op against the same computation composed from primitives (as
/// `nn.MultiheadAttention` is usually written): values and gradients agree to rounding, with
/// the same dropout mask on the weights.
#[test]
fn fused_attention_equals_composed_primitives() {
    let (b, t, heads, hd) = (2, 5, 2, 3);
    let d = heads * hd;
    let qkv = Tensor::param(
        Tensor::rand_uniform(&[b, t, 3 * d], -1.0, 1.0, 11).to_vec(),
        &[b, t, 3 * d],
    );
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
    let (p, seed) = (0.25, 99);
    let split = |x: &Tensor| x.reshape(&[b, t, heads, hd]).permute(&[0, 2, 1, 3]);
    let composed = {
        let (q, k, v) = (
            qkv.narrow(2, 0, d),
            qkv.narrow(2, d, d),
            qkv.narrow(2, 2 * d, d),
        );
        let scores = split(&q)
            .matmul_t(&split(&k))
            .mul_scalar(1.0 / (hd as f32).sqrt());
        scores
            .softmax_masked(&mask)
            .dropout(p, seed)
            .matmul(&split(&v))
            .permute(&[0, 2, 1, 3])
            .reshape(&[b, t, d])
    };
    let spec = AttentionSpec {
        d,
        heads,
        mask: Some(&mask),
        dropout: Some((p, seed)),
    };
    let fused = Tensor::attention((&qkv, 0), (&qkv, d), (&qkv, 2 * d), &spec);
    assert_eq!(fused.shape(), composed.shape());
    assert_eq!(fused.data().len(), composed.data().len());
    for (a, c) in fused.data().iter().zip(composed.data()) {
        assert!((a - c).abs() <= 1e-6, "forward {a} vs {c}");
    }
    let w = Tensor::rand_uniform(&[b, t, d], -1.0, 1.0, 5);
    let gf = fused.mul(&w).sum_all().backward();
    let gc = composed.mul(&w).sum_all().backward();
    let (gf, gc) = (gf.get(&qkv).unwrap(), gc.get(&qkv).unwrap());
    assert_eq!(gf.data().len(), gc.data().len());
    for (a, c) in gf.data().iter().zip(gc.data()) {
        assert!((a - c).abs() <= 1e-5, "gradient {a} vs {c}");
    }
    // One graph node instead of a dozen.
    assert_eq!(fused.graph_len(), 1);
}

/// A product with a row block of a weight equals the product with the copied block, and
/// its weight gradient is the copied block's gradient placed back at those rows.
#[test]
fn matmul_t_rows_equals_narrowed_weight() {
    let x = Tensor::param(
        Tensor::rand_uniform(&[2, 3, 4], -1.0, 1.0, 1).to_vec(),
        &[2, 3, 4],
    );
    let w = Tensor::param(
        Tensor::rand_uniform(&[6, 4], -1.0, 1.0, 2).to_vec(),
        &[6, 4],
    );
    let fused = x.matmul_t_rows(&w, 2, 3);
    let copied = x.matmul_t(&w.narrow(0, 2, 3));
    assert_eq!(fused.shape(), &[2, 3, 3]);
    assert_eq!(fused.to_vec(), copied.to_vec());
    let r = Tensor::rand_uniform(&[2, 3, 3], -1.0, 1.0, 3);
    let gf = fused.mul(&r).sum_all().backward();
    let gc = copied.mul(&r).sum_all().backward();
    assert_eq!(gf.get(&w).unwrap().to_vec(), gc.get(&w).unwrap().to_vec());
    assert_eq!(gf.get(&x).unwrap().to_vec(), gc.get(&x).unwrap().to_vec());
    // Rows outside the block get exactly zero.
    assert!(gf.get(&w).unwrap().data()[..8].iter().all(|&v| v == 0.0));
    assert!(gf.get(&w).unwrap().data()[20..].iter().all(|&v| v == 0.0));
}

/// The fused linear op equals `matmul_t` + bias add, values and all three gradients; the row
/// block form equals the same on narrowed weight and bias.
#[test]
fn linear_equals_matmul_plus_bias() {
    let x = Tensor::param(
        Tensor::rand_uniform(&[2, 3, 4], -1.0, 1.0, 1).to_vec(),
        &[2, 3, 4],
    );
    let w = Tensor::param(
        Tensor::rand_uniform(&[6, 4], -1.0, 1.0, 2).to_vec(),
        &[6, 4],
    );
    let c = Tensor::param(Tensor::rand_uniform(&[6], -1.0, 1.0, 3).to_vec(), &[6]);
    let cases = [
        (x.linear(&w, &c), x.matmul_t(&w).add(&c)),
        (
            x.linear_rows(&w, &c, 1, 4),
            x.matmul_t(&w.narrow(0, 1, 4)).add(&c.narrow(0, 1, 4)),
        ),
    ];
    for (fused, composed) in cases {
        assert_eq!(fused.to_vec(), composed.to_vec());
        let r = Tensor::rand_uniform(fused.shape(), -1.0, 1.0, 4);
        let gf = fused.mul(&r).sum_all().backward();
        let gc = composed.mul(&r).sum_all().backward();
        for p in [&x, &w, &c] {
            let (a, b) = (gf.get(p).unwrap().to_vec(), gc.get(p).unwrap().to_vec());
            assert_eq!(a.len(), b.len());
            for (u, v) in a.iter().zip(&b) {
                assert!((u - v).abs() <= 1e-6, "{u} vs {v}");
            }
        }
    }
}
