//! The Gram matrix of the extended regressor, sum_i Y_i^T Y_i, and the semi-implicit update's
//! solve (I + c G) x = b, on fixed-size storage and on the regressors' row support
//! ([`RowSupport`]): each row's share of G is summed over its support only, as register
//! tiles of outer products over the filters.

use nalgebra::{SMatrix, SVector};

use crate::config::MAX_FILTER_ORDER;
use crate::filters::MomentumFilters;
use crate::support::{PADDED, RowSupport};
use crate::wide::{MulAdd, wide_kernel};

/// Tiles of sums held in registers: 4 x 8 or 8 x 4, eight vectors of four, enough
/// independent sums to keep the multiply-add units busy while each waits on its own.
const NARROW: usize = 4;
const WIDE: usize = 8;

/// Work space of the Gram matrix and its Cholesky factor.
#[derive(Debug, Clone)]
pub(crate) struct Gram<const L: usize> {
    support: RowSupport<L>,
    /// Where each row's support columns sit among the active ones (the columns some row
    /// touches; the others' rows and columns of G are zero, so I + c G is the identity there).
    slot: [[usize; L]; 3],
    active_cols: [usize; L],
    active: usize,
    /// Row-major upper triangle over the active columns (`u[j][i]`, i >= j): the Gram matrix
    /// after [`Gram::build`]; after [`Gram::solve`] the transposed Cholesky factor of
    /// I + c G below the diagonal (`u[k][i] = L[i][k]`, i > k), so that a column of L is a
    /// contiguous row here. Zero past the active columns.
    u: [[f64; PADDED]; L],
    /// One regressor row over its support, filter by filter: `rows[i][p] = Y_i[r, c_p]` (c_p
    /// the row's p-th support column). Past the row's whole lanes it holds another row's
    /// values, which only reach tile entries that are dropped.
    rows: [[f64; PADDED]; MAX_FILTER_ORDER],
}

impl<const L: usize> Gram<L> {
    pub(crate) fn new(support: &RowSupport<L>) -> Self {
        let mut active_cols = [0usize; L];
        let mut slot_of = [usize::MAX; L];
        let mut active = 0;
        for (c, slot) in slot_of.iter_mut().enumerate() {
            if (0..3).any(|r| support.row(r).contains(&c)) {
                active_cols[active] = c;
                *slot = active;
                active += 1;
            }
        }
        let mut slot = [[0usize; L]; 3];
        for (r, slots) in slot.iter_mut().enumerate() {
            for (s, &c) in slots.iter_mut().zip(support.row(r)) {
                *s = slot_of[c];
            }
        }
        Gram {
            support: support.clone(),
            slot,
            active_cols,
            active,
            u: [[0.0; PADDED]; L],
            rows: [[0.0; PADDED]; MAX_FILTER_ORDER],
        }
    }

    wide_kernel! {
        /// Builds G = sum_i Y_i^T Y_i (lower triangle) with Y_i = Psi_i + beta_i Phi_p, and
        /// returns sum_i Y_i^T y_i.
        pub(crate) fn build / build_wide => build_portable(
            &mut self,
            filters: &MomentumFilters<L>,
        ) -> SVector<f64, L>
    }

    #[inline(always)]
    fn build_portable<M: MulAdd>(&mut self, filters: &MomentumFilters<L>) -> SVector<f64, L> {
        let order = filters.order();
        let m = self.active;
        for (j, row) in self.u[..m].iter_mut().enumerate() {
            row[j..m].fill(0.0);
        }
        let mut b_p = SVector::<f64, L>::zeros();
        let lanes = self.support.lanes();
        let phi_p = filters.phi_p_packed();
        for r in 0..3 {
            let n = self.support.row(r).len();
            let whole = lanes[r];
            for (i, row) in self.rows[..order].iter_mut().enumerate() {
                let (psi, beta) = (&filters.psi_packed(i)[r], filters.beta()[i]);
                for ((v, x), p) in row[..whole].iter_mut().zip(&psi[..whole]).zip(&phi_p[r]) {
                    // Not fused: Y_i(t0) = -beta_i Phi_p + beta_i Phi_p must come out 0.
                    *v = x + beta * p;
                }
            }
            let mut b_row = [0.0f64; PADDED];
            for (i, row) in self.rows[..order].iter().enumerate() {
                let out = filters.output(i)[r];
                for (b, v) in b_row[..n].iter_mut().zip(row) {
                    *b = M::mul_add(*v, out, *b);
                }
            }
            let slot = &self.slot[r][..n];
            for p0 in (0..n).step_by(NARROW) {
                for q0 in (0..=p0).step_by(WIDE) {
                    let tile = outer_product_sum::<M, NARROW, WIDE>(&self.rows[..order], p0, q0);
                    for (t, sums) in tile.iter().enumerate().take(n - p0) {
                        let p = p0 + t;
                        let count = (p + 1 - q0).min(WIDE);
                        for (g, &s) in sums.iter().zip(&slot[q0..q0 + count]) {
                            self.u[s][slot[p]] += g;
                        }
                    }
                }
            }
            for (p, &c) in self.support.row(r).iter().enumerate() {
                b_p[c] += b_row[p];
            }
        }
        b_p
    }

    /// The full symmetric Gram matrix (after [`Gram::build`], before [`Gram::solve`]).
    pub(crate) fn copy_to(&self, g: &mut SMatrix<f64, L, L>) {
        g.fill(0.0);
        let cols = &self.active_cols[..self.active];
        for (j, &cj) in cols.iter().enumerate() {
            for (i, &ci) in cols.iter().enumerate().skip(j) {
                g[(ci, cj)] = self.u[j][i];
                g[(cj, ci)] = self.u[j][i];
            }
        }
    }

    wide_kernel! {
        /// Solves (I + c G) x = rhs by an in-place Cholesky factorization of the built Gram
        /// matrix (which it overwrites); None when the matrix is not positive definite.
        pub(crate) fn solve / solve_wide => solve_portable(
            &mut self,
            c: f64,
            rhs: &SVector<f64, L>,
        ) -> Option<SVector<f64, L>>
    }

    #[inline(always)]
    fn solve_portable<M: MulAdd>(
        &mut self,
        c: f64,
        rhs: &SVector<f64, L>,
    ) -> Option<SVector<f64, L>> {
        let m = self.active;
        let mut inv = [0.0f64; L];
        self.factor::<M>(c, &mut inv)?;
        let u = &self.u;
        // The inactive columns' equations are x = rhs; the active ones' L z = rhs, then
        // L^T x = z.
        let cols = &self.active_cols[..m];
        let mut x = [0.0f64; L];
        for (xi, &c) in x.iter_mut().zip(cols) {
            *xi = rhs[c];
        }
        for k in 0..m {
            x[k] *= inv[k];
            let (done, rest) = x[..m].split_at_mut(k + 1);
            for (xi, l) in rest.iter_mut().zip(&u[k][k + 1..m]) {
                *xi = M::mul_add(-l, done[k], *xi);
            }
        }
        // Column by column too (each step waits on one multiply-add, not on a dot product's
        // sum); column k of L^T is read down u's rows.
        for k in (0..m).rev() {
            x[k] *= inv[k];
            let xk = x[k];
            for (xi, row) in x[..k].iter_mut().zip(u.iter()) {
                *xi = M::mul_add(-row[k], xk, *xi);
            }
        }
        let mut solution = *rhs;
        for (xi, &c) in x.iter().zip(cols) {
            solution[c] = *xi;
        }
        Some(solution)
    }

    /// Cholesky factorization of I + c G in place, in blocks of four columns: the bulk of the
    /// work, each block's update by the columns before it, is a sum of outer products summed
    /// in registers (the kernel the Gram matrix is built with). `inv` gets 1 / L[j][j].
    #[inline(always)]
    fn factor<M: MulAdd>(&mut self, c: f64, inv: &mut [f64; L]) -> Option<()> {
        let m = self.active;
        let u = &mut self.u;
        for (j, row) in u[..m].iter_mut().enumerate() {
            for v in &mut row[j..m] {
                *v *= c;
            }
            row[j] += 1.0;
        }
        for j0 in (0..m).step_by(NARROW) {
            let width = NARROW.min(m - j0);
            for i0 in (j0..m).step_by(WIDE) {
                let tile = outer_product_sum::<M, WIDE, NARROW>(&u[..j0], i0, j0);
                for (t, sums) in tile.iter().enumerate().take(m - i0) {
                    let i = i0 + t;
                    for (k, s) in sums.iter().enumerate().take(width) {
                        if j0 + k <= i {
                            u[j0 + k][i] -= s;
                        }
                    }
                }
            }
            for j in j0..j0 + width {
                let (done, rest) = u.split_at_mut(j);
                let row = &mut rest[0];
                for earlier in &done[j0..j] {
                    let f = earlier[j];
                    for (v, l) in row[j..m].iter_mut().zip(&earlier[j..m]) {
                        *v = M::mul_add(-f, *l, *v);
                    }
                }
                let d = row[j];
                if !(d > 0.0 && d.is_finite()) {
                    return None;
                }
                // L[j][j] itself is never read again: the solves use its inverse.
                inv[j] = 1.0 / d.sqrt();
                for v in &mut row[j + 1..m] {
                    *v *= inv[j];
                }
            }
        }
        Some(())
    }
}

/// The P x Q tile of sum_i rows_i rows_i^T at rows p0.., columns q0.., summed over the rows
/// in order, held in registers while the rows stream past. Entries past a row's used length
/// only reach the tile's entries past it, which the callers drop.
#[inline(always)]
fn outer_product_sum<M: MulAdd, const P: usize, const Q: usize>(
    rows: &[[f64; PADDED]],
    p0: usize,
    q0: usize,
) -> [[f64; Q]; P] {
    let mut acc = [[0.0f64; Q]; P];
    for row in rows {
        let (Some(p), Some(q)) = (row.get(p0..p0 + P), row.get(q0..q0 + Q)) else {
            continue;
        };
        for (sums, &w) in acc.iter_mut().zip(p) {
            for (g, &v) in sums.iter_mut().zip(q) {
                *g = M::mul_add(w, v, *g);
            }
        }
    }
    acc
}
