//! Cholesky factorisation and solve of the ridge regression's normal equations, in f64.

/// In-place Cholesky factorisation `A = L L'` of a symmetric positive definite `n x n`
/// row-major matrix (only the lower triangle is read and written). On failure, the column
/// whose pivot is not positive.
pub(super) fn cholesky(a: &mut [f64], n: usize) -> std::result::Result<(), usize> {
    for j in 0..n {
        let lj: Vec<f64> = a[j * n..j * n + j].to_vec();
        let d = a[j * n + j] - lj.iter().map(|v| v * v).sum::<f64>();
        if !(d > 0.0 && d.is_finite()) {
            return Err(j);
        }
        let djj = d.sqrt();
        a[j * n + j] = djj;
        for i in j + 1..n {
            let row_i = &mut a[i * n..i * n + j + 1];
            let s: f64 = row_i[..j].iter().zip(&lj).map(|(x, y)| x * y).sum();
            row_i[j] = (row_i[j] - s) / djj;
        }
    }
    Ok(())
}

/// Solves `L L' X = B` for `X` in place, `L` from [`cholesky`], `B` `n x m` row-major.
pub(super) fn cholesky_solve(l: &[f64], n: usize, b: &mut [f64], m: usize) {
    for i in 0..n {
        for k in 0..i {
            let f = l[i * n + k];
            if f != 0.0 {
                let (head, tail) = b.split_at_mut(i * m);
                let (src, dst) = (&head[k * m..(k + 1) * m], &mut tail[..m]);
                dst.iter_mut().zip(src).for_each(|(d, s)| *d -= f * s);
            }
        }
        let d = l[i * n + i];
        b[i * m..(i + 1) * m].iter_mut().for_each(|v| *v /= d);
    }
    for i in (0..n).rev() {
        for k in i + 1..n {
            let f = l[k * n + i];
            if f != 0.0 {
                let (head, tail) = b.split_at_mut(k * m);
                let (dst, src) = (&mut head[i * m..(i + 1) * m], &tail[..m]);
                dst.iter_mut().zip(src).for_each(|(d, s)| *d -= f * s);
            }
        }
        let d = l[i * n + i];
        b[i * m..(i + 1) * m].iter_mut().for_each(|v| *v /= d);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cholesky_solves_a_small_system() {
        // A = [[4, 2], [2, 3]], b = [[2], [1]] -> x = [0.5, 0].
        let mut a = vec![4.0, 2.0, 2.0, 3.0];
        cholesky(&mut a, 2).unwrap();
        assert!((a[0] - 2.0).abs() < 1e-15 && (a[2] - 1.0).abs() < 1e-15);
        let mut b = vec![2.0, 1.0];
        cholesky_solve(&a, 2, &mut b, 1);
        assert!((b[0] - 0.5).abs() < 1e-15 && b[1].abs() < 1e-15, "{b:?}");
        let mut singular = vec![1.0, 1.0, 1.0, 1.0];
        assert_eq!(cholesky(&mut singular, 2), Err(1));
    }
}
