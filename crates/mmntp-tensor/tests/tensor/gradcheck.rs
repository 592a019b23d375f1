//! Central-difference gradient checks for every op, driven by proptest over shapes and values.

use crate::common;

use common::{away_from_zero, check_grad, check_grad_tol, tensor, values, Input};
use mmntp_tensor::{AttentionSpec, Reduction, Tensor};
use proptest::prelude::*;

/// Two shapes that broadcast: `b` is `a` with some dims set to 1 and maybe leading dims
/// dropped; `swap` puts the smaller one first.
fn broadcast_pair() -> impl Strategy<Value = (Vec<usize>, Vec<usize>)> {
    (
        common::shape(1..=3, 3),
        prop::collection::vec(any::<bool>(), 3),
        0usize..3,
        any::<bool>(),
    )
        .prop_map(|(a, ones, drop, swap)| {
            let mut b: Vec<usize> = a
                .iter()
                .zip(&ones)
                .map(|(&d, &one)| if one { 1 } else { d })
                .collect();
            let drop = drop.min(b.len() - 1);
            b.drain(..drop);
            if swap {
                (b, a)
            } else {
                (a, b)
            }
        })
}

fn pair_values(lo: f32, hi: f32) -> impl Strategy<Value = (Input, Input)> {
    broadcast_pair().prop_flat_map(move |(sa, sb)| {
        (
            (values(&sa, lo, hi), Just(sa)),
            (values(&sb, lo, hi), Just(sb)),
        )
    })
}

proptest! {
    #![proptest_config(common::proptest_config())]

    #[test]
    fn add_broadcast((a, b) in pair_values(-2.0, 2.0)) {
        check_grad(&[a, b], |x| x[0].add(&x[1]))?;
    }

    #[test]
    fn sub_broadcast((a, b) in pair_values(-2.0, 2.0)) {
        check_grad(&[a, b], |x| x[0].sub(&x[1]))?;
    }

    #[test]
    fn mul_broadcast((a, b) in pair_values(-2.0, 2.0)) {
        check_grad(&[a, b], |x| x[0].mul(&x[1]))?;
    }

    #[test]
    fn div_broadcast((a, b) in pair_values(-2.0, 2.0)) {
        let b = (away_from_zero(b.0, 0.5), b.1);
        check_grad(&[a, b], |x| x[0].div(&x[1]))?;
    }

    #[test]
    fn scalar_ops(a in tensor(0..=3, 3, -2.0, 2.0), c in -2.0f32..2.0) {
        check_grad(std::slice::from_ref(&a), |x| x[0].add_scalar(c))?;
        check_grad(std::slice::from_ref(&a), |x| x[0].mul_scalar(c))?;
        check_grad(std::slice::from_ref(&a), |x| x[0].rsub_scalar(c))?;
        check_grad(std::slice::from_ref(&a), |x| x[0].sub_scalar(c))?;
        check_grad(std::slice::from_ref(&a), |x| x[0].div_scalar(c.abs() + 0.5))?;
        // Operator forms route to the same ops.
        check_grad(std::slice::from_ref(&a), |x| -(&(&x[0] * 2.0) + 1.0) / 3.0 - 0.5)?;
        check_grad(&[a], |x| x[0].neg())?;
    }

    #[test]
    fn powf_and_square(a in tensor(1..=3, 3, 0.5, 2.0), p in -1.5f32..2.5) {
        check_grad(std::slice::from_ref(&a), |x| x[0].powf(p))?;
        check_grad(&[a], |x| x[0].square())?;
    }

    #[test]
    fn exp(a in tensor(1..=3, 3, -2.0, 2.0)) {
        check_grad(&[a], |x| x[0].exp())?;
    }

    #[test]
    fn log(a in tensor(1..=3, 3, 0.3, 3.0)) {
        check_grad(&[a], |x| x[0].log())?;
    }

    #[test]
    fn tanh_sigmoid(a in tensor(1..=3, 3, -3.0, 3.0)) {
        check_grad(std::slice::from_ref(&a), |x| x[0].tanh())?;
        check_grad(&[a], |x| x[0].sigmoid())?;
    }

    #[test]
    fn relu(a in tensor(1..=3, 3, -2.0, 2.0)) {
        // The kink at 0 is not differentiable: keep values 0.1 away (the step is 0.01).
        let a = (away_from_zero(a.0, 0.1), a.1);
        check_grad(&[a], |x| x[0].relu())?;
    }

    #[test]
    fn sqrt(a in tensor(1..=3, 3, 0.3, 3.0)) {
        check_grad(&[a], |x| x[0].sqrt())?;
    }

    #[test]
    fn sum_mean_axes(a in tensor(1..=4, 3, -2.0, 2.0), mask in prop::collection::vec(any::<bool>(), 4), keep in any::<bool>()) {
        let axes: Vec<usize> = (0..a.1.len()).filter(|&d| mask[d]).collect();
        check_grad(std::slice::from_ref(&a), |x| x[0].sum(&axes, keep))?;
        check_grad(std::slice::from_ref(&a), |x| x[0].mean(&axes, keep))?;
        check_grad(std::slice::from_ref(&a), |x| x[0].sum_all())?;
        check_grad(&[a], |x| x[0].mean_all())?;
    }

    #[test]
    fn matmul_all_layouts(
        batch in prop::collection::vec(1usize..=3, 0..=2),
        m in 1usize..=4, k in 1usize..=4, n in 1usize..=4,
        ta in any::<bool>(), tb in any::<bool>(), sharing in 0usize..3,
        seed in any::<u64>(),
    ) {
        let mat = |rows, cols, batched: bool| {
            let mut s = if batched { batch.clone() } else { vec![] };
            s.extend([rows, cols]);
            s
        };
        // sharing: 0 = both batched, 1 = b is a shared weight, 2 = a is shared.
        let sa = if ta { mat(k, m, sharing != 2) } else { mat(m, k, sharing != 2) };
        let sb = if tb { mat(n, k, sharing != 1) } else { mat(k, n, sharing != 1) };
        let a = Tensor::rand_uniform(&sa, -1.0, 1.0, seed).to_vec();
        let b = Tensor::rand_uniform(&sb, -1.0, 1.0, seed ^ 1).to_vec();
        check_grad(&[(a, sa), (b, sb)], |x| x[0].matmul_ex(&x[1], ta, tb))?;
    }

    #[test]
    fn reshape_permute_transpose(a in tensor(2..=4, 3, -2.0, 2.0), seed in any::<u64>()) {
        let r = a.1.len();
        // A pseudo-random permutation from the seed (Fisher-Yates).
        let mut perm: Vec<usize> = (0..r).collect();
        let mut s = seed;
        for i in (1..r).rev() {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            perm.swap(i, (s >> 33) as usize % (i + 1));
        }
        let n: usize = a.1.iter().product();
        check_grad(std::slice::from_ref(&a), |x| x[0].reshape(&[n]).mul_scalar(2.0))?;
        check_grad(std::slice::from_ref(&a), |x| x[0].permute(&perm))?;
        check_grad(std::slice::from_ref(&a), |x| x[0].transpose(0, r - 1))?;
        check_grad(&[a], |x| x[0].t().unsqueeze(0).squeeze(0))?;
    }

    #[test]
    fn narrow(a in tensor(1..=3, 4, -2.0, 2.0), axis_pick in 0usize..3, start_pick in 0usize..4, len_pick in 1usize..=4) {
        let axis = axis_pick % a.1.len();
        let size = a.1[axis];
        let start = start_pick % size;
        let len = 1 + (len_pick - 1) % (size - start);
        check_grad(&[a], |x| x[0].narrow(axis, start, len))?;
    }

    #[test]
    fn cat_and_stack(s in common::shape(1..=3, 3), axis_pick in 0usize..3, extra in 1usize..3, seed in any::<u64>()) {
        let axis = axis_pick % s.len();
        let mut s2 = s.clone();
        s2[axis] = extra;
        let a = (Tensor::rand_uniform(&s, -1.0, 1.0, seed).to_vec(), s.clone());
        let b = (Tensor::rand_uniform(&s2, -1.0, 1.0, seed ^ 3).to_vec(), s2);
        let c = (Tensor::rand_uniform(&s, -1.0, 1.0, seed ^ 5).to_vec(), s.clone());
        check_grad(&[a.clone(), b, c.clone()], |x| Tensor::cat(&[&x[0], &x[1], &x[2]], axis))?;
        let st_axis = axis_pick % (s.len() + 1);
        check_grad(&[a, c], |x| Tensor::stack(&[&x[0], &x[1]], st_axis))?;
    }

    #[test]
    fn index_select_with_repeats(a in tensor(1..=3, 3, -2.0, 2.0), axis_pick in 0usize..3, picks in prop::collection::vec(0usize..8, 1..5)) {
        let axis = axis_pick % a.1.len();
        let idx: Vec<usize> = picks.iter().map(|p| p % a.1[axis]).collect();
        check_grad(&[a], |x| x[0].index_select(axis, &idx))?;
    }

    #[test]
    fn gather_per_position(a in tensor(1..=4, 3, -2.0, 2.0), axis_pick in 0usize..4, k in 1usize..3, picks in prop::collection::vec(0usize..8, 64)) {
        let axis = axis_pick % a.1.len();
        let outer: usize = a.1[..axis].iter().product();
        let idx: Vec<usize> = (0..outer * k).map(|i| picks[i % 64] % a.1[axis]).collect();
        check_grad(&[a], |x| x[0].gather(axis, &idx))?;
    }

    #[test]
    fn masked_fill(a in tensor(2..=3, 3, -2.0, 2.0), bits in prop::collection::vec(any::<bool>(), 9)) {
        // Mask over the last dim only (broadcast over the rest).
        let c = *a.1.last().unwrap();
        let mask = Tensor::new((0..c).map(|i| bits[i] as u8 as f32).collect(), &[c]);
        check_grad(&[a], |x| x[0].masked_fill(&mask, -7.0))?;
    }

    #[test]
    fn dropout_fixed_seed(a in tensor(1..=3, 4, -2.0, 2.0), seed in any::<u64>(), p in 0.1f32..0.7) {
        check_grad(&[a], |x| x[0].dropout(p, seed))?;
    }

    #[test]
    fn softmax_and_log_softmax(a in tensor(1..=3, 4, -3.0, 3.0)) {
        check_grad(std::slice::from_ref(&a), |x| x[0].softmax())?;
        check_grad(&[a], |x| x[0].log_softmax())?;
    }

    #[test]
    fn softmax_masked_causal(b in 1usize..3, t in 1usize..5, seed in any::<u64>()) {
        let s = vec![b, t, t];
        let a = (Tensor::rand_uniform(&s, -2.0, 2.0, seed).to_vec(), s);
        let causal: Vec<f32> = (0..t * t)
            .map(|i| if i % t > i / t { f32::NEG_INFINITY } else { 0.0 })
            .collect();
        let mask = Tensor::new(causal, &[t, t]);
        check_grad(&[a], |x| x[0].softmax_masked(&mask))?;
    }

    #[test]
    fn cross_entropy_reductions(rows in 1usize..6, c in 2usize..5, seed in any::<u64>(), weighted in any::<bool>()) {
        let logits = (Tensor::rand_uniform(&[rows, c], -2.0, 2.0, seed).to_vec(), vec![rows, c]);
        let targets: Vec<usize> = (0..rows).map(|i| (seed as usize / 7 + i * 3) % c).collect();
        let w: Vec<f32> = (0..rows).map(|i| (i % 3) as f32 * 0.5 + 0.25).collect();
        let weights = if weighted { Some(w.as_slice()) } else { None };
        for red in [Reduction::None, Reduction::Sum, Reduction::Mean] {
            check_grad(std::slice::from_ref(&logits), |x| x[0].cross_entropy(&targets, weights, red))?;
        }
        // Rank-3 logits: targets per (b, t).
        let l3 = (Tensor::rand_uniform(&[2, rows, c], -2.0, 2.0, seed ^ 9).to_vec(), vec![2, rows, c]);
        let t3: Vec<usize> = (0..2 * rows).map(|i| (i * 5 + 1) % c).collect();
        check_grad(&[l3], |x| x[0].cross_entropy(&t3, None, Reduction::Mean))?;
    }

    #[test]
    fn layer_norm_all_inputs(rows in 1usize..4, d in 2usize..6, seed in any::<u64>()) {
        let x = (Tensor::rand_uniform(&[rows, d], -2.0, 2.0, seed).to_vec(), vec![rows, d]);
        let g = (Tensor::rand_uniform(&[d], 0.5, 1.5, seed ^ 1).to_vec(), vec![d]);
        let b = (Tensor::rand_uniform(&[d], -0.5, 0.5, seed ^ 2).to_vec(), vec![d]);
        // eps = 0.1 keeps rows that happen to be nearly constant well conditioned for the
        // finite difference; the formula does not depend on eps.
        check_grad_tol(&[x, g, b], 2e-3, 2e-2, |t| t[0].layer_norm(&t[1], &t[2], 0.1))?;
    }

    #[test]
    fn bivariate_nll_params(n in 1usize..6, seed in any::<u64>()) {
        check_bivariate_nll(n, seed)?;
    }

    #[test]
    fn attention_self_packed_causal(b in 1usize..3, t in 1usize..5, heads in 1usize..3, hd in 1usize..3, seed in any::<u64>(), drop in any::<bool>()) {
        // One packed [B, T, 3d] input passed as q, k and v: the three gradients share a buffer.
        let d = heads * hd;
        let qkv = (Tensor::rand_uniform(&[b, t, 3 * d], -1.5, 1.5, seed).to_vec(), vec![b, t, 3 * d]);
        let causal: Vec<f32> = (0..t * t)
            .map(|i| if i % t > i / t { f32::NEG_INFINITY } else { 0.0 })
            .collect();
        let mask = Tensor::new(causal, &[t, t]);
        let spec = AttentionSpec { d, heads, mask: Some(&mask), dropout: drop.then_some((0.3, seed ^ 7)) };
        check_grad(&[qkv], |x| Tensor::attention((&x[0], 0), (&x[0], d), (&x[0], 2 * d), &spec))?;
    }

    #[test]
    fn matmul_t_rows_block(b in 1usize..3, m in 1usize..4, k in 1usize..4, rows in 1usize..5, start_pick in 0usize..5, len_pick in 1usize..5, seed in any::<u64>()) {
        let start = start_pick % rows;
        let len = 1 + (len_pick - 1) % (rows - start);
        let x = (Tensor::rand_uniform(&[b, m, k], -2.0, 2.0, seed).to_vec(), vec![b, m, k]);
        let w = (Tensor::rand_uniform(&[rows, k], -2.0, 2.0, seed ^ 1).to_vec(), vec![rows, k]);
        check_grad(&[x, w], |t| t[0].matmul_t_rows(&t[1], start, len))?;
    }

    #[test]
    fn linear_and_linear_rows(b in 1usize..3, m in 1usize..4, k in 1usize..4, rows in 1usize..5, start_pick in 0usize..5, len_pick in 1usize..5, seed in any::<u64>()) {
        let start = start_pick % rows;
        let len = 1 + (len_pick - 1) % (rows - start);
        let x = (Tensor::rand_uniform(&[b, m, k], -2.0, 2.0, seed).to_vec(), vec![b, m, k]);
        let w = (Tensor::rand_uniform(&[rows, k], -2.0, 2.0, seed ^ 1).to_vec(), vec![rows, k]);
        let c = (Tensor::rand_uniform(&[rows], -2.0, 2.0, seed ^ 2).to_vec(), vec![rows]);
        check_grad(&[x.clone(), w.clone(), c.clone()], |t| t[0].linear(&t[1], &t[2]))?;
        check_grad(&[x, w, c], |t| t[0].linear_rows(&t[1], &t[2], start, len))?;
    }

    #[test]
    fn attention_cross_separate(b in 1usize..3, t in 1usize..4, extra in 1usize..4, heads in 1usize..3, hd in 1usize..3, seed in any::<u64>(), drop in any::<bool>()) {
        // The decoder's training path: q on its own, k and v packed side by side in one
        // [B, S, 2d + 1] input (a spare column first, so the offsets are not multiples of d),
        // S != T, with or without dropout on the attention weights.
        let d = heads * hd;
        let s = t + extra;
        let q = (Tensor::rand_uniform(&[b, t, d], -1.5, 1.5, seed).to_vec(), vec![b, t, d]);
        let kv = (Tensor::rand_uniform(&[b, s, 2 * d + 1], -1.5, 1.5, seed ^ 1).to_vec(), vec![b, s, 2 * d + 1]);
        let spec = AttentionSpec { d, heads, mask: None, dropout: drop.then_some((0.3, seed ^ 7)) };
        check_grad(&[q, kv], |x| Tensor::attention((&x[0], 0), (&x[1], 1), (&x[1], 1 + d), &spec))?;
    }
}

/// Gradient of the bivariate NLL w.r.t. its five parameters per row: mu in [-1, 1], sigma in
/// [0.4, 2], rho in [-0.8, 0.8], targets in [-1.5, 1.5] (all from `seed`).
fn check_bivariate_nll(n: usize, seed: u64) -> Result<(), TestCaseError> {
    let mu = Tensor::rand_uniform(&[n, 2], -1.0, 1.0, seed).to_vec();
    let sig = Tensor::rand_uniform(&[n, 2], 0.4, 2.0, seed ^ 1).to_vec();
    let rho = Tensor::rand_uniform(&[n, 1], -0.8, 0.8, seed ^ 2).to_vec();
    let mut p = Vec::with_capacity(n * 5);
    for i in 0..n {
        p.extend_from_slice(&mu[2 * i..2 * i + 2]);
        p.extend_from_slice(&sig[2 * i..2 * i + 2]);
        p.push(rho[i]);
    }
    let targets = Tensor::rand_uniform(&[n, 2], -1.5, 1.5, seed ^ 3);
    check_grad(&[(p, vec![n, 5])], |x| x[0].bivariate_nll(&targets))
}

/// CI found this case: rho = 0.78 with small sigmas, where a plain central difference is off by
/// 5 % (its O(h^2) truncation error); the Richardson-extrapolated difference is not.
#[test]
fn bivariate_nll_strong_curvature_regression() {
    check_bivariate_nll(3, 12847906049960496033).unwrap();
}

/// One gradient check at sizes where the backward code takes its parallel and pooled paths,
/// run in an explicit 4-thread pool so a 2-core machine splits the work too:
/// - elementwise ops (mul, div, exp) and row ops (softmax, layer norm) on 65,536 values,
///   above the rayon split at 32,768 (`ops::PAR_MIN_ELEMS`), with pooled buffers (1,024 and
///   more);
/// - a shared-weight product folded to one 256 x 256 x 256 GEMM, faer with rayon from 256^3
///   multiply-adds (`matmul::PAR_MIN_FLOPS`);
/// - attention with 4 * B * T * S * d = 1,048,576 above its batch split at 2^18
///   (`attention::PAR_MIN_WORK`).
///
/// Every gradient equals, bit for bit, the same graph computed under
/// `mmntp_tensor::sequential` (no op split: the paths the small proptest checks above
/// cover), and a central difference at four probed coordinates of every input.
#[test]
fn gradients_at_sizes_that_take_the_parallel_and_pooled_paths() {
    const B: usize = 8;
    const T: usize = 32;
    const D: usize = 256;
    const HEADS: usize = 4;
    const DA: usize = 32;
    let inputs: Vec<Input> = vec![
        (
            Tensor::rand_uniform(&[B, T, D], -2.0, 2.0, 11).to_vec(),
            vec![B, T, D],
        ),
        (Tensor::rand_uniform(&[D], 0.5, 1.5, 12).to_vec(), vec![D]),
        (Tensor::rand_uniform(&[D], -0.5, 0.5, 13).to_vec(), vec![D]),
        (
            Tensor::rand_uniform(&[D, D], -0.1, 0.1, 14).to_vec(),
            vec![D, D],
        ),
    ];
    let graph = |x: &[Tensor]| -> Tensor {
        let h = x[0].layer_norm(&x[1], &x[2], 1e-5);
        let y = h.matmul(&x[3]);
        let spec = AttentionSpec {
            d: DA,
            heads: HEADS,
            mask: None,
            dropout: None,
        };
        let a = Tensor::attention((&y, 0), (&y, DA), (&y, 2 * DA), &spec);
        let s = y.mul(&h).softmax();
        let e = y.mul_scalar(0.5).exp().add_scalar(1.0);
        let q = s.mul_scalar(D as f32).div(&e);
        Tensor::cat(&[&q, &a], 2)
    };
    let params: Vec<Tensor> = inputs
        .iter()
        .map(|(d, s)| Tensor::param(d.clone(), s))
        .collect();
    let weights = Tensor::rand_uniform(&[B, T, D + DA], -1.0, 1.0, 0xC0FFEE);
    let gradients = |f: &dyn Fn() -> Tensor| -> Vec<Vec<f32>> {
        let grads = f().backward_with(&weights);
        params
            .iter()
            .map(|p| grads.get(p).expect("every input has a gradient").to_vec())
            .collect()
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(4)
        .build()
        .unwrap();
    let parallel = pool.install(|| gradients(&|| graph(&params)));
    let sequential = mmntp_tensor::sequential(|| gradients(&|| graph(&params)));
    assert_eq!(parallel.len(), inputs.len());
    for (i, (p, s)) in parallel.iter().zip(&sequential).enumerate() {
        assert_eq!(p.len(), inputs[i].0.len(), "input {i}");
        assert_eq!(s.len(), p.len(), "input {i}");
        // Bit for bit: no op's arithmetic depends on how its work is split.
        for (j, (a, b)) in p.iter().zip(s).enumerate() {
            assert!(
                a.to_bits() == b.to_bits(),
                "input {i} element {j}: parallel {a} vs sequential {b}"
            );
        }
    }
    // Central differences (Richardson, in f64 over the f32 forward) at probed coordinates.
    let r = weights.to_vec();
    let loss = |xs: &[Tensor]| -> f64 {
        let out = pool.install(|| graph(xs)).to_vec();
        assert_eq!(out.len(), r.len());
        out.iter().zip(&r).map(|(&o, &w)| o as f64 * w as f64).sum()
    };
    let mut checked = 0;
    for (i, (data, shape)) in inputs.iter().enumerate() {
        let n = data.len();
        for j in [1, n / 3 + 5, n / 2 + 17, n - 2] {
            let central = |h: f32| -> f64 {
                let with = |delta: f32| -> Vec<Tensor> {
                    let mut xs: Vec<Tensor> = params.clone();
                    let mut d = data.clone();
                    d[j] += delta;
                    xs[i] = Tensor::new(d, shape);
                    xs
                };
                let step = (data[j] + h) as f64 - (data[j] - h) as f64;
                (loss(&with(h)) - loss(&with(-h))) / step
            };
            let h = 2e-2 * data[j].abs().max(1.0);
            let numeric = (4.0 * central(h / 2.0) - central(h)) / 3.0;
            let a = parallel[i][j] as f64;
            // The probes are 0.12 to 72: none compares zero with zero.
            assert!(numeric.abs() > 0.05, "input {i} element {j}: {numeric}");
            assert!(
                (a - numeric).abs() <= 2e-3 + 2e-2 * numeric.abs(),
                "input {i} element {j}: analytic {a} vs numeric {numeric}"
            );
            checked += 1;
        }
    }
    assert_eq!(checked, 16);
}
