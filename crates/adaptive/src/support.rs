//! Which entries of a 3 x L regressor can be non-zero, and regressors packed onto them.
//!
//! Row j of Phi_p and Phi_h (and so of every Psi_i and Y_i, which the filters build from
//! them) only touches the parameters of the bodies at or after joint j and joint j's
//! actuator: the hip's rigid-body columns appear in row 0 only, the thigh's in rows 0 and 1,
//! and some columns are structurally zero (the hip's mass: its origin is on the axis). Of the
//! tuned layout's 3 x 39 entries 56 can be non-zero. Packed, each row's entries are
//! contiguous and zero-padded to whole vector lanes, so the filter bank and the Gram matrix
//! run over them without gathers or remainders.

use nalgebra::{SMatrix, SVector};

/// Entries per vector lane group: packed rows are whole multiples of it.
pub(crate) const LANES: usize = 4;

/// Room for one packed row (every layout has at most 56 columns: a tile may read 8 past a row).
pub(crate) const PADDED: usize = 64;

/// A 3 x L regressor's entries on a [`RowSupport`], row by row, zero past each row's entries.
pub(crate) type Packed = [[f64; PADDED]; 3];

pub(crate) const PACKED_ZERO: Packed = [[0.0; PADDED]; 3];

/// The columns each row of a 3 x L regressor can touch, ascending.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RowSupport<const L: usize> {
    cols: [[usize; L]; 3],
    len: [usize; 3],
}

impl<const L: usize> RowSupport<L> {
    /// Every entry.
    pub fn dense() -> Self {
        Self::from_mask(&[[true; L]; 3])
    }

    /// The entries marked in `used` (row, column).
    pub fn from_mask(used: &[[bool; L]; 3]) -> Self {
        const { assert!(L + 2 * LANES <= PADDED, "too many columns for a packed row") };
        let mut cols = [[0usize; L]; 3];
        let mut len = [0usize; 3];
        for ((row, cols), len) in used.iter().zip(cols.iter_mut()).zip(len.iter_mut()) {
            for (c, _) in row.iter().enumerate().filter(|(_, u)| **u) {
                cols[*len] = c;
                *len += 1;
            }
        }
        RowSupport { cols, len }
    }

    /// The columns row `r` touches.
    pub fn row(&self, r: usize) -> &[usize] {
        &self.cols[r][..self.len[r]]
    }

    /// Number of entries that can be non-zero (of 3 L).
    pub fn size(&self) -> usize {
        self.len.iter().sum()
    }

    /// Each packed row's length in whole lanes.
    pub(crate) fn lanes(&self) -> [usize; 3] {
        self.len.map(|n| n.div_ceil(LANES) * LANES)
    }

    /// Writes `m`'s entries on the support into `out` (whose padding must be zero).
    #[inline(always)]
    pub(crate) fn pack(&self, m: &SMatrix<f64, 3, L>, out: &mut Packed) {
        for (r, row) in out.iter_mut().enumerate() {
            for (v, &c) in row.iter_mut().zip(self.row(r)) {
                *v = m[(r, c)];
            }
        }
    }

    /// Each row of `out` gets the entries of `v` at that row's columns.
    #[inline(always)]
    pub(crate) fn pack_columns(&self, v: &SVector<f64, L>, out: &mut Packed) {
        for (r, row) in out.iter_mut().enumerate() {
            for (x, &c) in row.iter_mut().zip(self.row(r)) {
                *x = v[c];
            }
        }
    }

    /// The 3 x L matrix of packed entries (zero off the support).
    pub(crate) fn unpack(&self, p: &Packed) -> SMatrix<f64, 3, L> {
        let mut m = SMatrix::zeros();
        for (r, row) in p.iter().enumerate() {
            for (v, &c) in row.iter().zip(self.row(r)) {
                m[(r, c)] = *v;
            }
        }
        m
    }

    /// out[c] += the packed entries of column c, row 0's first.
    #[inline(always)]
    pub(crate) fn scatter_add(&self, p: &Packed, out: &mut SVector<f64, L>) {
        for (r, row) in p.iter().enumerate() {
            for (v, &c) in row.iter().zip(self.row(r)) {
                out[c] += v;
            }
        }
    }
}
