//! How far the estimates are from the truth, where the truth is known: with the embedded
//! emulator (its truth file) and in the offline experiment. On a real robot it is not, and
//! the estimate error stays empty.
//!
//! The error is that of the identifiable part only, relative: |P (theta_hat - theta)| / |P
//! theta|, P the projector onto the parameters the excitation can identify (a controller
//! cannot be wrong about what no trajectory reveals).

use nalgebra::{DMatrix, DVector};

/// Each leg's truth, at its leg's index (`None` where it is not known).
pub type LegTruths = [Option<EstimateTruth>; 4];

/// The true parameters in the controller's relative scaling, and its identifiable projector.
#[derive(Clone, Debug, PartialEq)]
pub struct EstimateTruth {
    relative: DVector<f64>,
    projector: DMatrix<f64>,
    norm: f64,
}

impl EstimateTruth {
    /// None when the sizes disagree or the identifiable part of the truth is zero.
    pub fn new(relative: Vec<f64>, projector: DMatrix<f64>) -> Option<Self> {
        let relative = DVector::from_vec(relative);
        if projector.nrows() != relative.len() || projector.ncols() != relative.len() {
            return None;
        }
        let norm = (&projector * &relative).norm();
        (norm.is_finite() && norm > 0.0).then_some(EstimateTruth {
            relative,
            projector,
            norm,
        })
    }

    /// The relative error of `estimates`; None when they are not the whole vector.
    pub fn error(&self, estimates: &[f64]) -> Option<f64> {
        if estimates.len() != self.relative.len() {
            return None;
        }
        let diff = DVector::from_column_slice(estimates) - &self.relative;
        Some((&self.projector * diff).norm() / self.norm)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_identifiable_part_counts() {
        // Identifiable: the first parameter only.
        let p = DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, 0.0]);
        let truth = EstimateTruth::new(vec![2.0, 5.0], p).unwrap();
        assert_eq!(truth.error(&[2.0, -100.0]), Some(0.0));
        assert_eq!(truth.error(&[1.0, 5.0]), Some(0.5));
        assert_eq!(truth.error(&[1.0]), None, "a cut vector has no error");
    }

    #[test]
    fn mismatched_or_unidentifiable_truths_are_refused() {
        assert!(EstimateTruth::new(vec![1.0, 2.0], DMatrix::identity(3, 3)).is_none());
        assert!(EstimateTruth::new(vec![0.0, 0.0], DMatrix::identity(2, 2)).is_none());
    }
}
