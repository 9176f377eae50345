//! The excitation monitor: sigma_min of the extended regressor on the identifiable subspace,
//! the square root of the smallest eigenvalue of V^T G V (G the Gram matrix of the extended
//! regressor, V an orthonormal basis of the subspace), by cyclic Jacobi rotations.
//!
//! It is a diagnostic, so it never gets a whole tick: every tick does a bounded slice of the
//! work (at most [`WORK_PER_TICK`] multiply-adds, about two microseconds), the projection
//! column by column, then the rotations a few at a time. An estimate takes some tens of
//! ticks; the next capture waits for it and for `sigma_min_every` ticks since the last. The
//! same slices run offline and on the robot, so both report the same values at the same
//! ticks.

use nalgebra::SMatrix;

/// Multiply-adds one tick may spend on the monitor.
pub(crate) const WORK_PER_TICK: usize = 4096;

/// Sweeps after which the estimate is taken whether or not the rotations have converged.
const MAX_SWEEPS: u32 = 12;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Stage {
    Idle,
    /// Column `col` of V^T G V comes next.
    Project {
        col: usize,
    },
    /// Rotation (p, q) of sweep `sweep` comes next.
    Rotate {
        sweep: u32,
        p: usize,
        q: usize,
    },
}

#[derive(Debug, Clone)]
pub(crate) struct SigmaMonitor<const L: usize> {
    basis: SMatrix<f64, L, L>,
    rank: usize,
    every: u32,
    gram: SMatrix<f64, L, L>,
    /// V^T G V in its top-left rank x rank block, rotated in place.
    work: SMatrix<f64, L, L>,
    stage: Stage,
    sigma_min: f64,
    /// Ticks done, the tick of the last capture and of the capture the value comes from.
    ticks: u64,
    captured: Option<u64>,
    value_from: Option<u64>,
}

impl<const L: usize> SigmaMonitor<L> {
    /// `basis`: orthonormal columns, the first `rank` of them used; `every` 0 turns it off.
    pub(crate) fn new(basis: &SMatrix<f64, L, L>, rank: usize, every: u32) -> Self {
        SigmaMonitor {
            basis: *basis,
            rank: rank.min(L),
            every,
            gram: SMatrix::zeros(),
            work: SMatrix::zeros(),
            stage: Stage::Idle,
            sigma_min: f64::NAN,
            ticks: 0,
            captured: None,
            value_from: None,
        }
    }

    pub(crate) fn set_every(&mut self, every: u32) {
        self.every = every;
    }

    /// Whether this tick should capture the Gram matrix ([`Self::capture`]).
    pub(crate) fn wants_capture(&self) -> bool {
        let since = self.captured.map_or(u64::MAX, |c| self.ticks - c);
        self.every > 0 && self.stage == Stage::Idle && since >= u64::from(self.every)
    }

    /// The Gram matrix to estimate from; its captured copy is where `fill` writes.
    pub(crate) fn capture(&mut self, fill: impl FnOnce(&mut SMatrix<f64, L, L>)) {
        fill(&mut self.gram);
        self.captured = Some(self.ticks);
        self.stage = if self.rank == 0 {
            Stage::Idle
        } else {
            Stage::Project { col: 0 }
        };
    }

    /// One tick's slice of work; the reported value changes when an estimate completes.
    /// Returns the multiply-adds it spent (at most [`WORK_PER_TICK`]).
    pub(crate) fn tick(&mut self) -> usize {
        let mut budget = WORK_PER_TICK;
        let n = self.rank;
        while budget > 0 {
            match self.stage {
                Stage::Idle => break,
                Stage::Project { col } => {
                    let cost = L * L + (col + 1) * L;
                    if cost > budget {
                        break;
                    }
                    budget -= cost;
                    self.project_column(col);
                    self.stage = if col + 1 < n {
                        Stage::Project { col: col + 1 }
                    } else if n < 2 {
                        self.finish();
                        Stage::Idle
                    } else {
                        Stage::Rotate {
                            sweep: 0,
                            p: 0,
                            q: 1,
                        }
                    };
                }
                Stage::Rotate { sweep, p, q } => {
                    let last = q + 1 == n && p + 2 == n;
                    // The last rotation of a sweep also pays for the convergence check.
                    let cost = 4 * n + if last { n * n } else { 0 };
                    if cost > budget {
                        break;
                    }
                    budget -= cost;
                    rotate(&mut self.work, p, q, n);
                    self.stage = if q + 1 < n {
                        Stage::Rotate { sweep, p, q: q + 1 }
                    } else if p + 2 < n {
                        Stage::Rotate {
                            sweep,
                            p: p + 1,
                            q: p + 2,
                        }
                    } else {
                        self.end_of_sweep(sweep + 1)
                    };
                }
            }
        }
        self.ticks += 1;
        WORK_PER_TICK - budget
    }

    /// The latest estimate (NaN before the first) and its age: ticks since the one whose
    /// Gram matrix it comes from (u32::MAX before the first), read after this tick's slice.
    pub(crate) fn sigma_min(&self) -> (f64, u32) {
        let age = self.value_from.map_or(u64::from(u32::MAX), |c| {
            self.ticks.saturating_sub(1).saturating_sub(c)
        });
        (self.sigma_min, u32::try_from(age).unwrap_or(u32::MAX))
    }

    /// Column `col` of V^T G V (and its mirror above the diagonal).
    fn project_column(&mut self, col: usize) {
        let gv = self.gram * self.basis.column(col);
        for i in 0..=col {
            let w = self.basis.column(i).dot(&gv);
            self.work[(i, col)] = w;
            self.work[(col, i)] = w;
        }
    }

    fn end_of_sweep(&mut self, sweeps: u32) -> Stage {
        let n = self.rank;
        let mut off = 0.0;
        let mut scale = f64::MIN_POSITIVE;
        for p in 0..n {
            scale = scale.max(self.work[(p, p)].abs());
            for q in 0..n {
                if p != q {
                    off += self.work[(p, q)] * self.work[(p, q)];
                }
            }
        }
        if off.sqrt() <= 1e-12 * scale || sweeps == MAX_SWEEPS {
            self.finish();
            Stage::Idle
        } else {
            Stage::Rotate {
                sweep: sweeps,
                p: 0,
                q: 1,
            }
        }
    }

    fn finish(&mut self) {
        let n = self.rank;
        let smallest = (0..n)
            .map(|i| self.work[(i, i)])
            .fold(f64::INFINITY, f64::min);
        self.sigma_min = smallest.max(0.0).sqrt();
        self.value_from = self.captured;
    }
}

/// One Jacobi rotation zeroing a[p][q] of the symmetric top-left n x n block.
fn rotate<const L: usize>(a: &mut SMatrix<f64, L, L>, p: usize, q: usize, n: usize) {
    let apq = a[(p, q)];
    if apq.abs() < 1e-300 {
        return;
    }
    let theta = (a[(q, q)] - a[(p, p)]) / (2.0 * apq);
    let t = if theta == 0.0 {
        1.0
    } else {
        theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt())
    };
    let c = 1.0 / (t * t + 1.0).sqrt();
    let s = t * c;
    for k in 0..n {
        let (akp, akq) = (a[(k, p)], a[(k, q)]);
        a[(k, p)] = c * akp - s * akq;
        a[(k, q)] = s * akp + c * akq;
    }
    for k in 0..n {
        let (apk, aqk) = (a[(p, k)], a[(q, k)]);
        a[(p, k)] = c * apk - s * aqk;
        a[(q, k)] = s * apk + c * aqk;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, SMatrix};

    /// A random symmetric positive semi-definite 12 x 12 matrix and a 9-column orthonormal
    /// basis; the monitor's sigma_min^2 must be the smallest eigenvalue of V^T G V.
    #[test]
    fn sliced_rotations_find_the_smallest_eigenvalue_on_the_subspace() {
        const N: usize = 12;
        let mut state = 7u64;
        let mut unit = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let b = SMatrix::<f64, N, N>::from_fn(|_, _| unit());
        let g = b.transpose() * b;
        let qr = SMatrix::<f64, N, N>::from_fn(|_, _| unit()).qr();
        let q = qr.q();
        let rank = 9;
        let mut basis = SMatrix::<f64, N, N>::zeros();
        for c in 0..rank {
            basis.set_column(c, &q.column(c));
        }
        let v = DMatrix::from_fn(N, rank, |r, c| basis[(r, c)]);
        let gd = DMatrix::from_fn(N, N, |r, c| g[(r, c)]);
        let w = v.transpose() * gd * &v;
        let expected = w.symmetric_eigenvalues().min().sqrt();

        let mut m = SigmaMonitor::<N>::new(&basis, rank, 5);
        assert!(m.wants_capture());
        m.capture(|dst| *dst = g);
        let mut ticks = 0;
        while m.sigma_min().0.is_nan() {
            m.tick();
            ticks += 1;
            assert!(ticks < 1000, "no estimate after {ticks} ticks");
        }
        let (sigma, age) = m.sigma_min();
        assert!(
            (sigma - expected).abs() <= 1e-9 * expected,
            "{sigma} vs {expected}"
        );
        assert_eq!(age as usize, ticks - 1, "age counts from the capture tick");
        // The next capture waits for `every` ticks since the last.
        assert_eq!(m.wants_capture(), ticks >= 5);
    }

    #[test]
    fn no_tick_spends_more_than_its_budget() {
        // The tuned layout's size: 39 columns, a 30-dimensional subspace, an ill-conditioned
        // matrix that takes many sweeps.
        const N: usize = 39;
        let basis = SMatrix::<f64, N, N>::identity();
        let mut m = SigmaMonitor::<N>::new(&basis, 30, 1);
        m.capture(|g| *g = SMatrix::<f64, N, N>::from_fn(|r, c| 1.0 / (1 + r + c) as f64));
        let (mut ticks, mut total) = (0, 0);
        while m.sigma_min().0.is_nan() {
            let spent = m.tick();
            assert!(spent <= WORK_PER_TICK, "tick {ticks}: {spent}");
            assert!(spent > 0, "tick {ticks} made no progress");
            total += spent;
            ticks += 1;
        }
        // Far more work than one tick's budget, spread over many ticks.
        assert!(total > 10 * WORK_PER_TICK, "{total} in {ticks} ticks");
        assert!(m.sigma_min().0 >= 0.0);
        assert_eq!(m.tick(), 0, "idle until the next capture");
    }
}
