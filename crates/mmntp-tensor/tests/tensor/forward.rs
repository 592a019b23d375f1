//! Known-value tests of forward results, expectations worked by hand next to each case.

use approx::assert_abs_diff_eq;
use mmntp_tensor::{Reduction, Tensor, NLL_RHO_MAX};

fn close(a: &[f32], b: &[f32], tol: f32) {
    assert_eq!(a.len(), b.len(), "lengths {a:?} vs {b:?}");
    for (x, y) in a.iter().zip(b) {
        assert_abs_diff_eq!(*x, *y, epsilon = tol);
    }
}

#[test]
fn matmul_two_by_two() {
    // [[1,2],[3,4]] x [[5,6],[7,8]] = [[1*5+2*7, 1*6+2*8], [3*5+4*7, 3*6+4*8]] = [[19,22],[43,50]]
    let a = Tensor::new(vec![1., 2., 3., 4.], &[2, 2]);
    let b = Tensor::new(vec![5., 6., 7., 8.], &[2, 2]);
    assert_eq!(a.matmul(&b).to_vec(), vec![19., 22., 43., 50.]);
    // a x b^T = [[1*5+2*6, 1*7+2*8], [3*5+4*6, 3*7+4*8]] = [[17,23],[39,53]]
    assert_eq!(a.matmul_t(&b).to_vec(), vec![17., 23., 39., 53.]);
    // a^T x b = [[1*5+3*7, 1*6+3*8], [2*5+4*7, 2*6+4*8]] = [[26,30],[38,44]]
    assert_eq!(
        a.matmul_ex(&b, true, false).to_vec(),
        vec![26., 30., 38., 44.]
    );
}

#[test]
fn batched_matmul_matches_per_item_products() {
    let a = Tensor::rand_uniform(&[3, 4, 5], -1.0, 1.0, 1);
    let b = Tensor::rand_uniform(&[3, 5, 2], -1.0, 1.0, 2);
    let w = Tensor::rand_uniform(&[5, 2], -1.0, 1.0, 3);
    let c = a.matmul(&b);
    let cw = a.matmul(&w);
    assert_eq!(c.shape(), &[3, 4, 2]);
    for i in 0..3 {
        let ai = a.narrow(0, i, 1).reshape(&[4, 5]);
        let bi = b.narrow(0, i, 1).reshape(&[5, 2]);
        close(&c.narrow(0, i, 1).to_vec(), &ai.matmul(&bi).to_vec(), 1e-5);
        close(&cw.narrow(0, i, 1).to_vec(), &ai.matmul(&w).to_vec(), 1e-5);
    }
}

fn in_four_threads<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    rayon::ThreadPoolBuilder::new()
        .num_threads(4)
        .build()
        .unwrap()
        .install(f)
}

#[test]
fn large_batches_of_small_products_match_per_item_products() {
    // In an explicit 4-thread pool: the split happens on a 1- or 2-core machine too.
    in_four_threads(|| {
        // 64 items of 16x16x16 = 2^18 multiply-adds: the batch is split across threads, in the
        // forward and in both gradients; the per-item products run one by one.
        let a = Tensor::rand_uniform(&[64, 16, 16], -1.0, 1.0, 21).to_param();
        let b = Tensor::rand_uniform(&[64, 16, 16], -1.0, 1.0, 22).to_param();
        let w = Tensor::rand_uniform(&[64, 16, 16], -1.0, 1.0, 23);
        let c = a.matmul_t(&b);
        let g = c.mul(&w).sum_all().backward();
        let mut items = Vec::new();
        for i in 0..64 {
            let ai = a.narrow(0, i, 1).reshape(&[16, 16]);
            let bi = b.narrow(0, i, 1).reshape(&[16, 16]);
            items.push(ai.matmul(&bi.t()).unsqueeze(0));
        }
        let refs: Vec<&Tensor> = items.iter().collect();
        let c_ref = Tensor::cat(&refs, 0);
        close(&c.to_vec(), &c_ref.to_vec(), 1e-5);
        let g_ref = c_ref.mul(&w).sum_all().backward();
        close(
            &g.get(&a).unwrap().to_vec(),
            &g_ref.get(&a).unwrap().to_vec(),
            1e-5,
        );
        close(
            &g.get(&b).unwrap().to_vec(),
            &g_ref.get(&b).unwrap().to_vec(),
            1e-5,
        );
    })
}

#[test]
fn broadcasting_add_and_mul() {
    // [2,3] + [3] adds the row to each row; [2,3] * [2,1] scales each row.
    let a = Tensor::new(vec![1., 2., 3., 4., 5., 6.], &[2, 3]);
    let row = Tensor::new(vec![10., 20., 30.], &[3]);
    let col = Tensor::new(vec![2., -1.], &[2, 1]);
    assert_eq!(a.add(&row).to_vec(), vec![11., 22., 33., 14., 25., 36.]);
    assert_eq!(a.mul(&col).to_vec(), vec![2., 4., 6., -4., -5., -6.]);
    // [2,1] - [1,3] -> [2,3]: out[i][j] = col[i] - r[j]
    let r = Tensor::new(vec![1., 2., 3.], &[1, 3]);
    assert_eq!(col.sub(&r).to_vec(), vec![1., 0., -1., -2., -3., -4.]);
}

#[test]
fn reductions_over_axes() {
    // [[1,2,3],[4,5,6]]: sum axis 0 = [5,7,9]; mean axis 1 = [2,5]; total 21.
    let a = Tensor::new(vec![1., 2., 3., 4., 5., 6.], &[2, 3]);
    assert_eq!(a.sum(&[0], false).to_vec(), vec![5., 7., 9.]);
    assert_eq!(a.mean(&[1], true).shape(), &[2, 1]);
    assert_eq!(a.mean(&[1], true).to_vec(), vec![2., 5.]);
    assert_eq!(a.sum_all().item(), 21.0);
    assert_eq!(a.sum_all().shape(), &[] as &[usize]);
}

#[test]
fn permute_narrow_cat_known() {
    // [[1,2,3],[4,5,6]]^T = [[1,4],[2,5],[3,6]]
    let a = Tensor::new(vec![1., 2., 3., 4., 5., 6.], &[2, 3]);
    assert_eq!(a.t().to_vec(), vec![1., 4., 2., 5., 3., 6.]);
    assert_eq!(a.narrow(1, 1, 2).to_vec(), vec![2., 3., 5., 6.]);
    let b = Tensor::new(vec![7., 8.], &[2, 1]);
    assert_eq!(
        Tensor::cat(&[&a, &b], 1).to_vec(),
        vec![1., 2., 3., 7., 4., 5., 6., 8.]
    );
    let s = Tensor::stack(&[&b, &b], 0);
    assert_eq!(s.shape(), &[2, 2, 1]);
}

#[test]
fn gather_picks_the_head_per_step() {
    // heads [B=1, T=2, 3 heads, 2 channels]; step 0 takes head 2, step 1 takes head 0.
    let heads = Tensor::new((0..12).map(|v| v as f32).collect(), &[1, 2, 3, 2]);
    let picked = heads.gather(2, &[2, 0]);
    assert_eq!(picked.shape(), &[1, 2, 1, 2]);
    // step 0 head 2 = values 4,5; step 1 head 0 = values 6,7
    assert_eq!(picked.to_vec(), vec![4., 5., 6., 7.]);
    // index_select uses the same indices everywhere: heads 0 and 0 again.
    assert_eq!(heads.index_select(2, &[0]).to_vec(), vec![0., 1., 6., 7.]);
}

#[test]
fn masked_fill_causal() {
    let x = Tensor::ones(&[2, 2]);
    let mask = Tensor::new(vec![0., 1., 0., 0.], &[2, 2]);
    assert_eq!(x.masked_fill(&mask, -5.0).to_vec(), vec![1., -5., 1., 1.]);
}

#[test]
fn softmax_matches_hand_computation() {
    // softmax([1,2,3]) = e^i / (e + e^2 + e^3) = [0.0900306, 0.2447285, 0.6652410]
    let x = Tensor::new(vec![1., 2., 3., 1., 2., 3.], &[2, 3]);
    let y = x.softmax();
    close(
        &y.to_vec()[..3],
        &[0.090_030_57, 0.244_728_47, 0.665_240_96],
        1e-6,
    );
    // Rows of any input sum to 1.
    let r = Tensor::rand_uniform(&[5, 7], -10.0, 10.0, 4).softmax();
    for row in r.data().chunks(7) {
        assert_abs_diff_eq!(row.iter().sum::<f32>(), 1.0, epsilon = 1e-5);
    }
    // Shift invariance with large values (no overflow): [1001,1002,1003] gives the same.
    let big = Tensor::new(vec![1001., 1002., 1003.], &[3]).softmax();
    close(&big.to_vec(), &y.to_vec()[..3], 1e-6);
}

#[test]
fn masked_softmax_hides_future_and_survives_full_mask() {
    let ninf = f32::NEG_INFINITY;
    // Causal mask for T = 2: row 0 sees only position 0.
    let mask = Tensor::new(vec![0., ninf, 0., 0.], &[2, 2]);
    let scores = Tensor::new(vec![3., 9., 0., 0., 1., 1., 2., 2.], &[2, 2, 2]);
    let p = scores.softmax_masked(&mask).to_vec();
    close(&p, &[1., 0., 0.5, 0.5, 1., 0., 0.5, 0.5], 1e-6);
    // A fully masked row gives zeros, not NaN.
    let full = Tensor::new(vec![ninf, ninf], &[1, 2]);
    let z = Tensor::new(vec![1., 2.], &[1, 2]).softmax_masked(&full);
    assert_eq!(z.to_vec(), vec![0., 0.]);
}

#[test]
fn log_softmax_and_cross_entropy_agree_with_softmax() {
    let x = Tensor::rand_uniform(&[4, 5], -3.0, 3.0, 11);
    let ls = x.log_softmax().to_vec();
    let sm = x.softmax().to_vec();
    close(&ls, &sm.iter().map(|p| p.ln()).collect::<Vec<_>>(), 1e-5);
    let targets = [0usize, 4, 2, 2];
    let ce = x.cross_entropy(&targets, None, Reduction::None).to_vec();
    for (i, &t) in targets.iter().enumerate() {
        assert_abs_diff_eq!(ce[i], -ls[i * 5 + t], epsilon = 1e-5);
    }
    let mean = x.cross_entropy(&targets, None, Reduction::Mean).item();
    assert_abs_diff_eq!(mean, ce.iter().sum::<f32>() / 4.0, epsilon = 1e-5);
    // Weighted mean: sum(w l) / sum(w); weight 0 masks row 1 out.
    let w = [1.0f32, 0.0, 2.0, 1.0];
    let wm = x.cross_entropy(&targets, Some(&w), Reduction::Mean).item();
    let expect = (ce[0] + 2.0 * ce[2] + ce[3]) / 4.0;
    assert_abs_diff_eq!(wm, expect, epsilon = 1e-5);
    // Two equal logits: CE = log 2.
    let two = Tensor::new(vec![0.3, 0.3], &[1, 2]).cross_entropy(&[1], None, Reduction::Sum);
    assert_abs_diff_eq!(two.item(), std::f32::consts::LN_2, epsilon = 1e-6);
}

#[test]
fn layer_norm_known_and_normalised() {
    // [1,2,3,4]: mean 2.5, var (2.25+0.25+0.25+2.25)/4 = 1.25, std 1.1180340;
    // (x - 2.5)/1.118034 = [-1.3416408, -0.4472136, 0.4472136, 1.3416408]
    let x = Tensor::new(vec![1., 2., 3., 4.], &[1, 4]);
    let y = x.layer_norm(&Tensor::ones(&[4]), &Tensor::zeros(&[4]), 0.0);
    close(
        &y.to_vec(),
        &[-1.341_640_8, -0.447_213_6, 0.447_213_6, 1.341_640_8],
        1e-5,
    );
    // Affine: gamma 2, beta 1 gives 2 y + 1.
    let ya = x.layer_norm(&Tensor::full(&[4], 2.0), &Tensor::ones(&[4]), 0.0);
    close(
        &ya.to_vec(),
        &y.to_vec().iter().map(|v| 2.0 * v + 1.0).collect::<Vec<_>>(),
        1e-5,
    );
    // Random rows: zero mean, unit variance.
    let r = Tensor::rand_uniform(&[6, 16], -5.0, 3.0, 5).layer_norm(
        &Tensor::ones(&[16]),
        &Tensor::zeros(&[16]),
        1e-6,
    );
    for row in r.data().chunks(16) {
        let m = row.iter().sum::<f32>() / 16.0;
        let v = row.iter().map(|x| (x - m) * (x - m)).sum::<f32>() / 16.0;
        assert_abs_diff_eq!(m, 0.0, epsilon = 1e-5);
        assert_abs_diff_eq!(v, 1.0, epsilon = 1e-4);
    }
}

#[test]
fn bivariate_nll_worked_case() {
    // mu = (0, 0), sx = 1, sy = 2, rho = 0.5, target (1, 2): dx = 1, dy = 2,
    // z = 1/1 + 4/4 - 2*0.5*1*2/(1*2) = 1, 1 - rho^2 = 0.75,
    // nll = ln(2 pi * 1 * 2 * sqrt(0.75)) + 1/(2*0.75) = ln(10.882796) + 0.6666667 = 3.0538499
    let p = Tensor::new(vec![0., 0., 1., 2., 0.5], &[1, 5]);
    let t = Tensor::new(vec![1., 2.], &[1, 2]);
    let nll = p.bivariate_nll(&t);
    assert_eq!(nll.shape(), &[1]);
    assert_abs_diff_eq!(nll.item(), 3.053_85, epsilon = 1e-5);
    // Independent standard normal at its mean: ln(2 pi) = 1.8378771.
    let p0 = Tensor::new(vec![0.5, -0.5, 1., 1., 0.], &[5]);
    let t0 = Tensor::new(vec![0.5, -0.5], &[2]);
    assert_abs_diff_eq!(p0.bivariate_nll(&t0).item(), 1.837_877, epsilon = 1e-6);
}

#[test]
fn bivariate_nll_is_guarded_at_the_edges() {
    // rho = +-1 exactly, and beyond, clamp to NLL_RHO_MAX: same finite value.
    let t = Tensor::new(vec![0.3, 0.2], &[2]);
    let at = |rho: f32, s: f32| {
        Tensor::new(vec![0., 0., s, s, rho], &[5])
            .bivariate_nll(&t)
            .item()
    };
    let edge = at(NLL_RHO_MAX as f32, 1.0);
    assert!(edge.is_finite());
    assert_eq!(at(1.0, 1.0), at(1.5, 1.0));
    assert!(at(-1.0, 1.0).is_finite());
    // Tiny and zero sigma stay finite.
    assert!(at(0.0, 1e-30).is_finite());
    assert!(at(0.0, 0.0).is_finite());
    // NaN is not clamped away: a diverged model must show in the loss.
    assert!(at(0.0, f32::NAN).is_nan());
    assert!(at(f32::NAN, 1.0).is_nan());
    // Gradients at the clamps are finite and straight-through (equal past the bound).
    let grad = |rho: f32| {
        let p = Tensor::param(vec![0., 0., 1e-8, 1.0, rho], &[5]);
        p.bivariate_nll(&t).backward().get(&p).unwrap().to_vec()
    };
    let g1 = grad(1.0);
    assert!(g1.iter().all(|g| g.is_finite()), "{g1:?}");
    assert_eq!(g1, grad(2.0));
}

#[test]
fn dropout_is_seeded_and_scaled() {
    let x = Tensor::ones(&[1000]);
    let a = x.dropout(0.25, 42).to_vec();
    assert_eq!(a, x.dropout(0.25, 42).to_vec());
    assert_ne!(a, x.dropout(0.25, 43).to_vec());
    let kept = a.iter().filter(|&&v| v != 0.0).count();
    // Survivors are scaled by 1/(1-p) = 4/3; about 750 of 1000 survive.
    assert!(a.iter().all(|&v| v == 0.0 || (v - 4.0 / 3.0).abs() < 1e-6));
    assert!((690..810).contains(&kept), "kept {kept}");
}

#[test]
fn fallible_constructor_reports_the_shape() {
    let e = Tensor::from_vec(vec![1.0; 5], &[2, 3]).unwrap_err();
    assert_eq!(
        e.to_string(),
        "tensor data has 5 values but shape [2, 3] needs 6"
    );
    let e = Tensor::from_vec_finite("speeds", vec![1.0, f32::NAN], &[2]).unwrap_err();
    assert_eq!(
        e.to_string(),
        "tensor `speeds` has a non-finite value NaN at flat index 1"
    );
    assert!(Tensor::from_vec(vec![0.0; 1], &[1; 9]).is_err());
}

#[test]
#[should_panic(expected = "add: shapes [2, 3] and [4] do not broadcast")]
fn shape_mismatch_names_op_and_shapes() {
    let _ = Tensor::zeros(&[2, 3]).add(&Tensor::zeros(&[4]));
}

#[test]
#[should_panic(expected = "matmul: inner dims differ for [2, 3] x [2, 3]")]
fn matmul_mismatch_names_shapes() {
    let _ = Tensor::zeros(&[2, 3]).matmul(&Tensor::zeros(&[2, 3]));
}

#[test]
fn reused_output_buffers_never_leak_stale_values() {
    // Large outputs come from a per-thread pool of freed buffers with stale contents: every
    // path must overwrite them. Fill the pool with non-zero garbage first.
    let b = Tensor::rand_uniform(&[128, 128], -1.0, 1.0, 31);
    for seed in 0..4 {
        drop(Tensor::rand_uniform(&[128, 128], 5.0, 6.0, seed).matmul(&b));
    }
    // 0 · B = 0
    assert!(Tensor::zeros(&[128, 128])
        .matmul(&b)
        .data()
        .iter()
        .all(|&v| v == 0.0));
    // Empty inner dimension: the product is all zeros.
    drop(Tensor::rand_uniform(&[128, 128], 5.0, 6.0, 9).matmul(&b));
    let empty = Tensor::zeros(&[16384, 0]).matmul(&Tensor::zeros(&[0, 1]));
    assert!(empty.data().iter().all(|&v| v == 0.0));
    // Gradients: L = sum(A B)  =>  dA[i][j] = sum_n B[j][n], dB[j][n] = sum_i A[i][j].
    drop(Tensor::rand_uniform(&[128, 128], 5.0, 6.0, 10).matmul(&b));
    let a = Tensor::rand_uniform(&[128, 128], -1.0, 1.0, 32).to_param();
    let bp = b.to_param();
    let g = a.matmul(&bp).sum_all().backward();
    let b_row_sums = b.sum(&[1], false).to_vec();
    let a_col_sums = a.sum(&[0], false).to_vec();
    let ga = g.get(&a).unwrap().to_vec();
    let gb = g.get(&bp).unwrap().to_vec();
    for i in 0..128 {
        for j in 0..128 {
            assert_abs_diff_eq!(ga[i * 128 + j], b_row_sums[j], epsilon = 1e-3);
            assert_abs_diff_eq!(gb[i * 128 + j], a_col_sums[i], epsilon = 1e-3);
        }
    }
}

#[test]
fn large_elementwise_and_row_ops_match_per_element_math() {
    // In an explicit 4-thread pool: the split happens on a 1- or 2-core machine too.
    in_four_threads(|| {
        // 20000 values: pooled buffer, one thread; 40000: pooled and split across threads.
        for rows in [200usize, 400] {
            for seed in 0..3 {
                drop(Tensor::rand_uniform(&[rows, 100], 7.0, 8.0, seed).exp());
            }
            let x = Tensor::rand_uniform(&[rows, 100], -2.0, 2.0, 40);
            let y = Tensor::rand_uniform(&[rows, 100], -2.0, 2.0, 41);
            let (xd, yd) = (x.data(), y.data());
            let e = x.exp();
            let s = x.add(&y);
            let p = x.mul(&y);
            for i in 0..xd.len() {
                assert_eq!(e.data()[i], xd[i].exp());
                assert_eq!(s.data()[i], xd[i] + yd[i]);
                assert_eq!(p.data()[i], xd[i] * yd[i]);
            }
            for row in x.softmax().data().chunks(100) {
                assert_abs_diff_eq!(row.iter().sum::<f32>(), 1.0, epsilon = 1e-5);
            }
            // Dropout: the mask regenerated in backward is the forward's (scale 1/(1-0.2) = 1.25).
            let xp = x.to_param();
            let dropped = xp.dropout(0.2, 77);
            let g = dropped.sum_all().backward();
            assert_eq!(dropped.data().len(), g.get(&xp).unwrap().data().len());
            for (o, gv) in dropped.data().iter().zip(g.get(&xp).unwrap().data()) {
                assert_eq!(*gv, if *o != 0.0 { 1.25 } else { 0.0 });
            }
            let ls = x.log_softmax();
            let sm = x.softmax();
            assert_eq!(ls.data().len(), sm.data().len());
            for (a, b) in ls.data().iter().zip(sm.data()) {
                assert_abs_diff_eq!(*a, b.ln(), epsilon = 1e-4);
            }
        }
    })
}

#[test]
fn permutes_match_index_arithmetic() {
    // out[b][h][t][c] = x[b][t][h][c] for the head split, and a full reversal.
    let (b, t, h, c) = (2usize, 3usize, 4usize, 5usize);
    let x = Tensor::new(
        (0..b * t * h * c).map(|v| v as f32).collect(),
        &[b, t, h, c],
    );
    let split = x.permute(&[0, 2, 1, 3]);
    assert_eq!(split.shape(), &[b, h, t, c]);
    let rev = x.permute(&[3, 2, 1, 0]);
    for bi in 0..b {
        for ti in 0..t {
            for hi in 0..h {
                for ci in 0..c {
                    let src = x.data()[((bi * t + ti) * h + hi) * c + ci];
                    assert_eq!(split.data()[((bi * h + hi) * t + ti) * c + ci], src);
                    assert_eq!(rev.data()[((ci * h + hi) * t + ti) * b + bi], src);
                }
            }
        }
    }
}
