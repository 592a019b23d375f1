//! Matrix products: `matmul` and its transposed forms, `linear` with the bias fused, and the
//! products with a row block of a packed weight read in place (the faer calls are `crate::matmul`).

use crate::matmul::{batched_gemm, Operand};
use crate::op::{MatmulDims, Op};
use crate::shape::{Shape, MAX_RANK};
use crate::tensor::Tensor;

impl Tensor {
    /// `self · rhs` over the last two dims; leading (batch) dims must match, or one side has
    /// none (a shared weight, broadcast over the other's batch).
    #[track_caller]
    pub fn matmul(&self, rhs: &Tensor) -> Tensor {
        self.matmul_ex(rhs, false, false)
    }

    /// `self · rhs^T` (attention scores `Q K^T`) without materialising the transpose.
    #[track_caller]
    pub fn matmul_t(&self, rhs: &Tensor) -> Tensor {
        self.matmul_ex(rhs, false, true)
    }

    /// `op(self) · op(rhs)` where `op` transposes the last two dims when its flag is set.
    #[track_caller]
    pub fn matmul_ex(&self, rhs: &Tensor, trans_a: bool, trans_b: bool) -> Tensor {
        self.matmul_impl(rhs, trans_a, trans_b, None, None)
    }

    /// A linear layer `self · W^T + bias` (`W [out, in]`, `bias [out]`) as one op: the bias is
    /// the product's starting value, so there is no separate broadcast add and no gradient
    /// copy for it.
    #[track_caller]
    pub fn linear(&self, weight: &Tensor, bias: &Tensor) -> Tensor {
        assert!(
            weight.rank() == 2 && bias.shape() == [weight.dim(0)],
            "linear: weight {:?} and bias {:?} (expected [out, in] and [out])",
            weight.shape(),
            bias.shape()
        );
        self.matmul_impl(weight, false, true, None, Some(bias))
    }

    /// [`Tensor::linear`] with rows `start..start + len` of `weight` and of `bias`, read in
    /// place (one of the q/k/v parts of a packed attention projection); their gradients are
    /// zero outside the block.
    #[track_caller]
    pub fn linear_rows(&self, weight: &Tensor, bias: &Tensor, start: usize, len: usize) -> Tensor {
        assert!(
            weight.rank() == 2 && bias.shape() == [weight.dim(0)] && start + len <= weight.dim(0),
            "linear_rows: rows {start}..{} of weight {:?} and bias {:?}",
            start + len,
            weight.shape(),
            bias.shape()
        );
        self.matmul_impl(weight, false, true, Some((start, len)), Some(bias))
    }

    /// `self · W[start..start + len]^T` for a matrix `W` `[rows, k]`: a product with a row
    /// block of a weight (one of the q/k/v parts of a packed attention projection) that reads
    /// the block in place; the gradient of `W` is zero outside the block.
    #[track_caller]
    pub fn matmul_t_rows(&self, w: &Tensor, start: usize, len: usize) -> Tensor {
        assert!(
            w.rank() == 2 && start + len <= w.dim(0),
            "matmul_t_rows: rows {start}..{} of {:?}",
            start + len,
            w.shape()
        );
        self.matmul_impl(w, false, true, Some((start, len)), None)
    }

    #[track_caller]
    fn matmul_impl(
        &self,
        rhs: &Tensor,
        trans_a: bool,
        trans_b: bool,
        rhs_rows: Option<(usize, usize)>,
        bias: Option<&Tensor>,
    ) -> Tensor {
        let (sa, sb) = (self.shp(), rhs.shp());
        let (ra, rb) = (sa.rank(), sb.rank());
        assert!(
            ra >= 2 && rb >= 2,
            "matmul: operands need rank >= 2, got {sa} and {sb}"
        );
        let (a_rows, a_cols) = (sa[ra - 2], sa[ra - 1]);
        let (b_start, b_rows) = rhs_rows.unwrap_or((0, sb[rb - 2]));
        let b_cols = sb[rb - 1];
        let (m, k) = if trans_a {
            (a_cols, a_rows)
        } else {
            (a_rows, a_cols)
        };
        let (k2, n) = if trans_b {
            (b_cols, b_rows)
        } else {
            (b_rows, b_cols)
        };
        assert!(
            k == k2,
            "matmul: inner dims differ for {sa} x {sb} (trans_a={trans_a}, trans_b={trans_b})"
        );
        let (ba, bb) = (&sa[..ra - 2], &sb[..rb - 2]);
        let (batch_dims, a_batched, b_batched) = if ba == bb {
            (ba, true, true)
        } else if bb.is_empty() {
            (ba, true, false)
        } else if ba.is_empty() {
            (bb, false, true)
        } else {
            panic!("matmul: batch dims of {sa} and {sb} differ (they must match, or one side has none)");
        };
        let batch: usize = batch_dims.iter().product();
        let mut out_dims = [0usize; MAX_RANK];
        out_dims[..batch_dims.len()].copy_from_slice(batch_dims);
        out_dims[batch_dims.len()] = m;
        out_dims[batch_dims.len() + 1] = n;
        let out_shape = Shape::of(&out_dims[..batch_dims.len() + 2]);
        // Every value is overwritten: by the product (Accum::Replace), or by the bias rows
        // the product is then added to.
        let mut out = crate::pool::take(batch * m * n);
        if let Some(c) = bias {
            let block = &c.data()[b_start..b_start + n];
            for row in out.chunks_exact_mut(n.max(1)) {
                row.copy_from_slice(block);
            }
        }
        let dims = MatmulDims {
            batch,
            a_rows,
            a_cols,
            b_rows,
            b_cols,
            m,
            n,
            trans_a,
            trans_b,
            a_batched,
            b_batched,
            b_start,
        };
        let b_data = match rhs_rows {
            Some(_) => &rhs.data()[b_start * b_cols..(b_start + b_rows) * b_cols],
            None => rhs.data(),
        };
        batched_gemm(
            &mut out,
            true,
            bias.is_some(),
            batch,
            Operand {
                data: self.data(),
                rows: a_rows,
                cols: a_cols,
                trans: trans_a,
                batched: a_batched,
            },
            Operand {
                data: b_data,
                rows: b_rows,
                cols: b_cols,
                trans: trans_b,
                batched: b_batched,
            },
        );
        let needs =
            self.requires_grad() || rhs.requires_grad() || bias.is_some_and(|c| c.requires_grad());
        Tensor::from_op(out, out_shape, needs, || Op::Matmul {
            a: self.clone(),
            b: rhs.clone(),
            dims,
            bias: bias.cloned(),
        })
    }
}
