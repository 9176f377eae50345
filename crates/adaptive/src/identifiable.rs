//! The identifiable (base-parameter) subspace of a parameterization: the row space of the
//! torque regressor stacked over many generic states, found by SVD. Directions outside it
//! never change any torque, so estimates are judged on it.

use leg_dynamics::{LegModel, Vec3};
use nalgebra::{DMatrix, SMatrix};

use crate::layout::Layout;

/// Singular values below this fraction of the largest count as zero.
pub const RANK_TOLERANCE: f64 = 1e-8;

#[derive(Debug, Clone)]
pub struct IdentifiableSubspace<const L: usize> {
    /// Orthogonal projector onto the subspace, in relative coordinates.
    pub projector: SMatrix<f64, L, L>,
    /// An orthonormal basis of the subspace: its first `rank` columns (the rest zero).
    pub basis: SMatrix<f64, L, L>,
    /// Dimension of the subspace (number of base parameters).
    pub rank: usize,
    /// All singular values of the stacked scaled regressor, descending.
    pub singular_values: Vec<f64>,
}

/// A small deterministic generator, so the subspace does not depend on a random crate.
struct SplitMix(u64);

impl SplitMix {
    fn next_unit(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Stacks the scaled torque regressor at `samples` generic states inside the joint limits.
pub fn identifiable_subspace<const L: usize>(
    layout: &Layout<L>,
    model: &LegModel,
    samples: usize,
) -> IdentifiableSubspace<L> {
    let limits = model.joint_limits();
    let mut rng = SplitMix(0x005e_eda1);
    let mut stack = DMatrix::<f64>::zeros(3 * samples, L);
    for k in 0..samples {
        let q = Vec3::from_fn(|j, _| {
            let (lo, hi) = limits[j];
            let margin = 0.05 * (hi - lo);
            lo + margin + (hi - lo - 2.0 * margin) * rng.next_unit()
        });
        let dq = Vec3::from_fn(|_, _| 12.0 * (rng.next_unit() - 0.5));
        let ddq = Vec3::from_fn(|_, _| 80.0 * (rng.next_unit() - 0.5));
        let y = layout.torque(model, &q, &dq, &ddq);
        stack.view_mut((3 * k, 0), (3, L)).copy_from(&y);
    }
    from_stack(&stack)
}

/// The subspace spanned by the rows of an already stacked regressor (any number of rows).
pub fn from_stack<const L: usize>(stack: &DMatrix<f64>) -> IdentifiableSubspace<L> {
    let svd = stack.clone().svd(false, true);
    let v_t = svd.v_t.expect("SVD computed with V");
    let mut order: Vec<usize> = (0..svd.singular_values.len()).collect();
    order.sort_by(|&a, &b| svd.singular_values[b].total_cmp(&svd.singular_values[a]));
    let singular_values: Vec<f64> = order.iter().map(|&i| svd.singular_values[i]).collect();
    let largest = singular_values.first().copied().unwrap_or(0.0);
    let mut projector = SMatrix::<f64, L, L>::zeros();
    let mut basis = SMatrix::<f64, L, L>::zeros();
    let mut rank = 0;
    for &i in &order {
        if svd.singular_values[i] > RANK_TOLERANCE * largest {
            let v = v_t.row(i).transpose();
            basis.set_column(rank, &v);
            for r in 0..L {
                for c in 0..L {
                    projector[(r, c)] += v[r] * v[c];
                }
            }
            rank += 1;
        }
    }
    IdentifiableSubspace {
        projector,
        basis,
        rank,
        singular_values,
    }
}
