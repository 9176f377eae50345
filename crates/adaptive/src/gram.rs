//! The Gram matrix of the extended regressor, sum_i Y_i^T Y_i, and the semi-implicit update's
//! solve (I + c G) x = b, on fixed-size storage and on the regressors' zero structure.
//!
//! Row j of Phi_p and Phi_h (and so of every Y_i, which the filters build from them) only
//! touches the parameters of the bodies at or after joint j and joint j's actuator: the
//! hip's rigid-body columns appear in row 0 only, the thigh's in rows 0 and 1, and some
//! columns are structurally zero (the hip's mass: its origin is on the axis). Of the tuned
//! layout's 3 x 39 entries 56 can be non-zero. The Gram matrix is summed row by row over
//! each row's support, as dot products over the filters, lower triangle only.

use leg_dynamics::{LegModel, MomentumTick, Vec3};
use nalgebra::{SMatrix, SVector};

use crate::config::MAX_FILTER_ORDER;
use crate::filters::MomentumFilters;
use crate::layout::Layout;

/// Generic states sampled to find which entries of each regressor row can be non-zero.
const SUPPORT_SAMPLES: usize = 64;

/// Work space of the Gram matrix and its Cholesky factor.
#[derive(Debug, Clone)]
pub(crate) struct Gram<const L: usize> {
    /// Columns each regressor row can touch (ascending), `len[r]` of them.
    cols: [[usize; L]; 3],
    len: [usize; 3],
    /// Row-major lower triangle: the Gram matrix after [`Gram::build`], its Cholesky factor
    /// of I + c G after [`Gram::solve`].
    a: [[f64; L]; L],
    /// One regressor row over its support for every filter: `b[p][i] = Y_i[r, cols[r][p]]`
    /// (zero past the bank's order).
    b: [[f64; MAX_FILTER_ORDER]; L],
}

impl<const L: usize> Gram<L> {
    /// Finds the support of each row of Phi_p and Phi_h from generic states (a
    /// deterministic sequence covering the joint space and both velocity signs).
    pub(crate) fn new(layout: &Layout<L>, model: &LegModel) -> Self {
        let mut tick = MomentumTick {
            phi_p_dq: SMatrix::zeros(),
            phi_h: SMatrix::zeros(),
            y_c: SMatrix::zeros(),
        };
        let mut used = [[false; L]; 3];
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut unit = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..SUPPORT_SAMPLES {
            let q = Vec3::new(
                -0.8 + 1.6 * unit(),
                -1.0 + 4.0 * unit(),
                -2.6 + 1.8 * unit(),
            );
            let dq = Vec3::from_fn(|_, _| 10.0 * (unit() - 0.5));
            let v = Vec3::from_fn(|_, _| 10.0 * (unit() - 0.5));
            let acc = Vec3::from_fn(|_, _| 50.0 * (unit() - 0.5));
            layout.tick_into(model, &q, &dq, &v, &acc, &mut tick);
            for (r, row) in used.iter_mut().enumerate() {
                for (c, u) in row.iter_mut().enumerate() {
                    *u |= tick.phi_p_dq[(r, c)] != 0.0 || tick.phi_h[(r, c)] != 0.0;
                }
            }
        }
        let mut cols = [[0usize; L]; 3];
        let mut len = [0usize; 3];
        for ((row, cols), len) in used.iter().zip(cols.iter_mut()).zip(len.iter_mut()) {
            for (c, _) in row.iter().enumerate().filter(|(_, u)| **u) {
                cols[*len] = c;
                *len += 1;
            }
        }
        Gram {
            cols,
            len,
            a: [[0.0; L]; L],
            b: [[0.0; MAX_FILTER_ORDER]; L],
        }
    }

    /// Number of regressor entries that can be non-zero (of 3 L).
    #[cfg(test)]
    pub(crate) fn support_size(&self) -> usize {
        self.len.iter().sum()
    }

    /// Builds G = sum_i Y_i^T Y_i (lower triangle) with Y_i = Psi_i + beta_i Phi_p, and
    /// returns sum_i Y_i^T y_i.
    pub(crate) fn build(
        &mut self,
        filters: &MomentumFilters<L>,
        phi_p: &SMatrix<f64, 3, L>,
    ) -> SVector<f64, L> {
        let order = filters.order();
        let beta = filters.beta();
        for (i, row) in self.a.iter_mut().enumerate() {
            row[..=i].fill(0.0);
        }
        let mut outputs = [[0.0f64; MAX_FILTER_ORDER]; 3];
        for i in 0..order {
            let y = filters.output(i);
            for (r, o) in outputs.iter_mut().enumerate() {
                o[i] = y[r];
            }
        }
        let mut b_p = SVector::<f64, L>::zeros();
        for (r, out) in outputs.iter().enumerate() {
            let cols = &self.cols[r][..self.len[r]];
            for (col, &c) in self.b.iter_mut().zip(cols) {
                let w = phi_p[(r, c)];
                for (i, v) in col[..order].iter_mut().enumerate() {
                    *v = filters.psi(i)[(r, c)] + beta[i] * w;
                }
                col[order..].fill(0.0);
                b_p[c] += dot16(col, out);
            }
            let b = &self.b;
            for (p, &cp) in cols.iter().enumerate() {
                let row = &mut self.a[cp];
                for (q, &cq) in cols[..=p].iter().enumerate() {
                    row[cq] += dot16(&b[p], &b[q]);
                }
            }
        }
        b_p
    }

    /// The full symmetric Gram matrix (after [`Gram::build`], before [`Gram::solve`]).
    pub(crate) fn copy_to(&self, g: &mut SMatrix<f64, L, L>) {
        for i in 0..L {
            for j in 0..=i {
                g[(i, j)] = self.a[i][j];
                g[(j, i)] = self.a[i][j];
            }
        }
    }

    /// Solves (I + c G) x = rhs by an in-place Cholesky factorization of the built Gram
    /// matrix (which it overwrites); None when the matrix is not positive definite.
    pub(crate) fn solve(&mut self, c: f64, rhs: &SVector<f64, L>) -> Option<SVector<f64, L>> {
        // Column by column (left-looking): the entries of one column depend on earlier
        // columns only, so they are independent of each other and do not form one long
        // chain of dependent divisions.
        let a = &mut self.a;
        let mut inv = [0.0f64; L];
        for j in 0..L {
            let (done, rest) = a.split_at_mut(j + 1);
            let pivot = &mut done[j];
            let d = (c * pivot[j] + 1.0) - dot(&pivot[..j], &pivot[..j]);
            if !(d > 0.0 && d.is_finite()) {
                return None;
            }
            let l = d.sqrt();
            pivot[j] = l;
            inv[j] = 1.0 / l;
            let pivot = &done[j][..j];
            for row in rest.iter_mut() {
                row[j] = (c * row[j] - dot(&row[..j], pivot)) * inv[j];
            }
        }
        // L z = rhs, then L^T x = z (column by column so that rows are read contiguously).
        let mut x = *rhs;
        for i in 0..L {
            x[i] = (x[i] - dot(&a[i][..i], &x.as_slice()[..i])) * inv[i];
        }
        for i in (0..L).rev() {
            let xi = x[i] * inv[i];
            x[i] = xi;
            for (k, l) in a[i][..i].iter().enumerate() {
                x[k] -= l * xi;
            }
        }
        Some(x)
    }
}

/// Dot product over the filter bank's fixed storage.
#[inline(always)]
fn dot16(x: &[f64; MAX_FILTER_ORDER], y: &[f64; MAX_FILTER_ORDER]) -> f64 {
    let mut acc = [0.0f64; 4];
    for (xs, ys) in x.chunks_exact(4).zip(y.chunks_exact(4)) {
        for k in 0..4 {
            acc[k] += xs[k] * ys[k];
        }
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3])
}

/// Dot product of two slices of equal length, four sums at a time.
#[inline(always)]
fn dot(x: &[f64], y: &[f64]) -> f64 {
    let n = x.len().min(y.len());
    let (x, y) = (&x[..n], &y[..n]);
    let (xc, yc) = (x.chunks_exact(4), y.chunks_exact(4));
    let (xr, yr) = (xc.remainder(), yc.remainder());
    let mut acc = [0.0f64; 4];
    for (xs, ys) in xc.zip(yc) {
        for k in 0..4 {
            acc[k] += xs[k] * ys[k];
        }
    }
    let mut s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for (a, b) in xr.iter().zip(yr) {
        s += a * b;
    }
    s
}
