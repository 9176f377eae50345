//! The momentum filter bank (method.md section 3) in the Psi form:
//!
//! Psi_i' = -alpha_i Psi_i - beta_i (alpha_i Phi_p + Phi_h),  Psi_i(t0) = -beta_i Phi_p(t0),
//! Y_i = Psi_i + beta_i Phi_p,
//! y_i' = -alpha_i y_i + beta_i u,  y_i(t0) = 0,
//!
//! so that Y_i theta = y_i for an exact model, without differentiating Phi_p.
//! Discretized exactly for a held input: u is a sampled command (zero-order hold, exact);
//! the regressor input is a continuous function of the state, held either at the previous
//! sample (ZOH) or interpolated linearly between samples (FOH).

use nalgebra::{SMatrix, SVector, Vector3};

use crate::config::{ConfigError, FilterBank as FilterConfig, InputHold, MAX_FILTER_ORDER};
use crate::support::{LANES, PACKED_ZERO, Packed, RowSupport};
use crate::wide::{MulAdd, wide_kernel};

/// Exact discrete coefficients of x' = -alpha x + w over one period T:
/// x[k+1] = a x[k] + g w[k] + h (w[k+1] - w[k]) (h = 0 for zero-order hold).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Discretization {
    pub a: f64,
    pub g: f64,
    pub h: f64,
}

impl Discretization {
    pub fn new(alpha: f64, period: f64) -> Self {
        let a = (-alpha * period).exp();
        // (1 - e^{-alpha T}) / alpha without cancellation for small alpha T.
        let g = -(-alpha * period).exp_m1() / alpha;
        // h = int_0^T e^{-alpha (T - t)} t / T dt = g - (1 - a - alpha T a) / (alpha^2 T).
        let x = alpha * period;
        let h = if x < 1e-4 {
            period * (0.5 - x / 3.0)
        } else {
            g - (1.0 - a - x * a) / (alpha * alpha * period)
        };
        Discretization { a, g, h }
    }
}

/// The bank's state for `L` parameter columns. Psi_i and the regressor inputs are held on
/// the regressor's row support ([`RowSupport`]): Psi_i is zero wherever Phi_p and Phi_h are,
/// so only those entries are stored and advanced.
#[derive(Debug, Clone)]
pub struct MomentumFilters<const L: usize> {
    order: usize,
    hold: InputHold,
    alpha: [f64; MAX_FILTER_ORDER],
    beta: [f64; MAX_FILTER_ORDER],
    coef: [Discretization; MAX_FILTER_ORDER],
    support: RowSupport<L>,
    psi: [Packed; MAX_FILTER_ORDER],
    y: [Vector3<f64>; MAX_FILTER_ORDER],
    /// Regressor inputs (Phi_p, Phi_h) at the previous sample (`[prev]`) and the current
    /// one; the two swap roles every sample, so nothing is copied or cleared.
    phi_p: [Packed; 2],
    phi_h: [Packed; 2],
    prev: usize,
    /// rho on the support, packed every sample.
    rho_rows: Packed,
    /// The known torque part at the previous sample.
    prev_known: Vector3<f64>,
    initialized: bool,
}

impl<const L: usize> MomentumFilters<L> {
    /// A bank over every entry of the regressors.
    pub fn new(config: &FilterConfig, period: f64) -> Result<Self, ConfigError> {
        Self::with_support(config, period, RowSupport::dense())
    }

    /// A bank over the entries of `support`; the regressors it is given must be zero
    /// elsewhere (entries outside it are not filtered).
    pub fn with_support(
        config: &FilterConfig,
        period: f64,
        support: RowSupport<L>,
    ) -> Result<Self, ConfigError> {
        let order = config.order;
        if order == 0 || order > MAX_FILTER_ORDER {
            return Err(crate::config::invalid(
                "filters.order",
                format!("is {order}, expected 1..={MAX_FILTER_ORDER}"),
            ));
        }
        let alpha = config.alpha.values(order, "filters.alpha")?;
        let beta = config.beta.values(order, "filters.beta")?;
        let mut coef = [Discretization {
            a: 0.0,
            g: 0.0,
            h: 0.0,
        }; MAX_FILTER_ORDER];
        for i in 0..order {
            coef[i] = Discretization::new(alpha[i], period);
        }
        Ok(MomentumFilters {
            order,
            hold: config.regressor_hold,
            alpha,
            beta,
            coef,
            support,
            psi: [PACKED_ZERO; MAX_FILTER_ORDER],
            y: [Vector3::zeros(); MAX_FILTER_ORDER],
            phi_p: [PACKED_ZERO; 2],
            phi_h: [PACKED_ZERO; 2],
            prev: 0,
            rho_rows: PACKED_ZERO,
            prev_known: Vector3::zeros(),
            initialized: false,
        })
    }

    pub fn order(&self) -> usize {
        self.order
    }

    pub fn alpha(&self) -> &[f64] {
        &self.alpha[..self.order]
    }

    pub fn beta(&self) -> &[f64] {
        &self.beta[..self.order]
    }

    pub fn is_initialized(&self) -> bool {
        self.initialized
    }

    pub fn support(&self) -> &RowSupport<L> {
        &self.support
    }

    /// Initial conditions at the measured state: Psi_i = -beta_i Phi_p(q0, dq0), y_i = 0,
    /// so Y_i(t0) = 0. `known` is the part of the net joint torque that is modelled outside
    /// the parameters (minus the friction feed-forward's friction estimate) at this sample.
    pub fn reset(
        &mut self,
        phi_p: &SMatrix<f64, 3, L>,
        phi_h: &SMatrix<f64, 3, L>,
        known: &Vector3<f64>,
    ) {
        self.support.pack(phi_p, &mut self.phi_p[self.prev]);
        self.support.pack(phi_h, &mut self.phi_h[self.prev]);
        for i in 0..self.order {
            let be = self.beta[i];
            for (psi, p) in self.psi[i].iter_mut().zip(&self.phi_p[self.prev]) {
                for (x, v) in psi.iter_mut().zip(p) {
                    *x = -be * v;
                }
            }
            self.y[i] = Vector3::zeros();
        }
        self.prev_known = *known;
        self.initialized = true;
    }

    wide_kernel! {
        /// Advances one period and returns Psi_i rho at the new sample (entries past the
        /// order are zero; the same as [`Self::psi_times`] afterwards, in the same pass over
        /// Psi). `applied` is the torque that acted over the period just ended (held),
        /// `phi_p`, `phi_h`, `known` are the values at the sample that ends it.
        pub fn advance / advance_wide => advance_portable(
            &mut self,
            applied: &Vector3<f64>,
            phi_p: &SMatrix<f64, 3, L>,
            phi_h: &SMatrix<f64, 3, L>,
            known: &Vector3<f64>,
            rho: &SVector<f64, L>,
        ) -> [Vector3<f64>; MAX_FILTER_ORDER]
    }

    #[inline(always)]
    fn advance_portable<M: MulAdd>(
        &mut self,
        applied: &Vector3<f64>,
        phi_p: &SMatrix<f64, 3, L>,
        phi_h: &SMatrix<f64, 3, L>,
        known: &Vector3<f64>,
        rho: &SVector<f64, L>,
    ) -> [Vector3<f64>; MAX_FILTER_ORDER] {
        let foh = self.hold == InputHold::Foh;
        let (prev, now) = (self.prev, 1 - self.prev);
        self.support.pack(phi_p, &mut self.phi_p[now]);
        self.support.pack(phi_h, &mut self.phi_h[now]);
        self.support.pack_columns(rho, &mut self.rho_rows);
        let lanes = self.support.lanes();
        let (p0, h0) = (&self.phi_p[prev], &self.phi_h[prev]);
        let (p1, h1) = (&self.phi_p[now], &self.phi_h[now]);
        let rho_rows = &self.rho_rows;
        let mut psi_rho = [Vector3::zeros(); MAX_FILTER_ORDER];
        for (i, out) in psi_rho[..self.order].iter_mut().enumerate() {
            let Discretization { a, g, h } = self.coef[i];
            let (al, be) = (self.alpha[i], self.beta[i]);
            // w = -beta (alpha Phi_p + Phi_h), evaluated at the previous (and current) sample.
            let psi = &mut self.psi[i];
            for r in 0..3 {
                let n = lanes[r];
                out[r] = if foh {
                    let c_prev = -be * (g - h);
                    let c_now = -be * h;
                    update_and_dot::<M, 4>(
                        &mut psi[r][..n],
                        &rho_rows[r][..n],
                        a,
                        [c_prev * al, c_prev, c_now * al, c_now],
                        [&p0[r][..n], &h0[r][..n], &p1[r][..n], &h1[r][..n]],
                    )
                } else {
                    let c_prev = -be * g;
                    update_and_dot::<M, 2>(
                        &mut psi[r][..n],
                        &rho_rows[r][..n],
                        a,
                        [c_prev * al, c_prev],
                        [&p0[r][..n], &h0[r][..n]],
                    )
                };
            }
            self.y[i] = if foh {
                a * self.y[i]
                    + (g * be) * applied
                    + (be * (g - h)) * self.prev_known
                    + (be * h) * known
            } else {
                a * self.y[i] + (g * be) * (applied + self.prev_known)
            };
        }
        self.prev = now;
        self.prev_known = *known;
        psi_rho
    }

    /// Y_i = Psi_i + beta_i Phi_p at the current sample.
    pub fn regressor(&self, i: usize, phi_p: &SMatrix<f64, 3, L>) -> SMatrix<f64, 3, L> {
        self.psi(i) + self.beta[i] * phi_p
    }

    /// Psi_i at the current sample.
    pub fn psi(&self, i: usize) -> SMatrix<f64, 3, L> {
        self.support.unpack(&self.psi[i])
    }

    /// Psi_i on the support, row by row (see [`RowSupport`]).
    pub(crate) fn psi_packed(&self, i: usize) -> &Packed {
        &self.psi[i]
    }

    /// Phi_p at the current sample on the support.
    pub(crate) fn phi_p_packed(&self) -> &Packed {
        &self.phi_p[self.prev]
    }

    wide_kernel! {
        /// Psi_i rho for every filter (entries past the order are zero).
        pub fn psi_times / psi_times_wide => psi_times_portable(
            &self,
            rho: &SVector<f64, L>,
        ) -> [Vector3<f64>; MAX_FILTER_ORDER]
    }

    #[inline(always)]
    fn psi_times_portable<M: MulAdd>(
        &self,
        rho: &SVector<f64, L>,
    ) -> [Vector3<f64>; MAX_FILTER_ORDER] {
        let mut rho_rows = PACKED_ZERO;
        self.support.pack_columns(rho, &mut rho_rows);
        let lanes = self.support.lanes();
        let mut acc = [Vector3::zeros(); MAX_FILTER_ORDER];
        for (a, psi) in acc.iter_mut().zip(&self.psi[..self.order]) {
            for r in 0..3 {
                let n = lanes[r];
                a[r] = lane_dot::<M>(&psi[r][..n], &rho_rows[r][..n]);
            }
        }
        acc
    }

    wide_kernel! {
        /// sum_i Psi_i^T e_i over the filters (`e` holds one vector per filter).
        pub fn psi_tr_times_sum / psi_tr_times_sum_wide => psi_tr_times_sum_portable(
            &self,
            e: &[Vector3<f64>; MAX_FILTER_ORDER],
        ) -> SVector<f64, L>
    }

    #[inline(always)]
    fn psi_tr_times_sum_portable<M: MulAdd>(
        &self,
        e: &[Vector3<f64>; MAX_FILTER_ORDER],
    ) -> SVector<f64, L> {
        let lanes = self.support.lanes();
        let mut sum = PACKED_ZERO;
        for (ei, psi) in e.iter().zip(&self.psi[..self.order]) {
            for r in 0..3 {
                let n = lanes[r];
                for (s, v) in sum[r][..n].iter_mut().zip(&psi[r][..n]) {
                    *s = M::mul_add(*v, ei[r], *s);
                }
            }
        }
        let mut out = SVector::<f64, L>::zeros();
        self.support.scatter_add(&sum, &mut out);
        out
    }

    /// y_i at the current sample.
    pub fn output(&self, i: usize) -> Vector3<f64> {
        self.y[i]
    }
}

/// Replaces every entry `x[k]` of a packed regressor row by
/// `decay x[k] + sum_n gain[n] input[n][k]` and returns the new row times rho (`rho` packed
/// the same way). Two plain passes over the row (an element-wise update, then a dot product
/// in lane groups) compile to whole-vector operations; fused into one they did not.
#[inline(always)]
fn update_and_dot<M: MulAdd, const N: usize>(
    x: &mut [f64],
    rho: &[f64],
    decay: f64,
    gain: [f64; N],
    input: [&[f64]; N],
) -> f64 {
    let n = x.len();
    let input = input.map(|s| &s[..n]);
    for (k, v) in x.iter_mut().enumerate() {
        let mut acc = decay * *v;
        for (g, s) in gain.iter().zip(&input) {
            acc = M::mul_add(*g, s[k], acc);
        }
        *v = acc;
    }
    lane_dot::<M>(x, &rho[..n])
}

/// x . y over whole lane groups (equal lengths), one running sum per lane.
#[inline(always)]
fn lane_dot<M: MulAdd>(x: &[f64], y: &[f64]) -> f64 {
    let (xs, _) = x.as_chunks::<LANES>();
    let (rs, _) = y.as_chunks::<LANES>();
    let mut sums = [0.0f64; LANES];
    for (xv, rv) in xs.iter().zip(rs) {
        for k in 0..LANES {
            sums[k] = M::mul_add(xv[k], rv[k], sums[k]);
        }
    }
    (sums[0] + sums[1]) + (sums[2] + sums[3])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ControllerConfig;

    /// A bank advanced along arbitrary inputs on `support`, so Psi has no structure to
    /// hide behind.
    fn exercised<const L: usize>(hold: InputHold, support: RowSupport<L>) -> MomentumFilters<L> {
        let mut cfg = ControllerConfig::tuned().filters;
        cfg.regressor_hold = hold;
        let mut f =
            MomentumFilters::<L>::with_support(&cfg, 1e-3, support.clone()).expect("valid bank");
        let input = |k: usize, salt: f64| {
            SMatrix::<f64, 3, L>::from_fn(|r, c| {
                let on = support.row(r).contains(&c);
                if on {
                    ((k * 31 + r * 7 + c * 3) as f64 * salt).sin()
                } else {
                    0.0
                }
            })
        };
        f.reset(
            &input(0, 0.37),
            &input(0, 0.11),
            &Vector3::new(0.1, -0.2, 0.3),
        );
        for k in 1..20 {
            let u = Vector3::new(k as f64, -0.5, 0.25);
            let rho = SVector::<f64, L>::from_fn(|i, _| (i + k) as f64);
            let fused = f.advance(
                &u,
                &input(k, 0.37),
                &input(k, 0.11),
                &Vector3::zeros(),
                &rho,
            );
            assert_eq!(fused, f.psi_times(&rho), "step {k}");
        }
        f
    }

    fn check_products<const L: usize>(hold: InputHold, support: RowSupport<L>) {
        let f = exercised::<L>(hold, support);
        let rho = SVector::<f64, L>::from_fn(|i, _| 1.0 + 0.1 * i as f64);
        let got = f.psi_times(&rho);
        let mut e = [Vector3::zeros(); MAX_FILTER_ORDER];
        let mut expected_sum = SVector::<f64, L>::zeros();
        for i in 0..f.order() {
            let want = f.psi(i) * rho;
            assert!(
                (got[i] - want).amax() <= 1e-12 * (1.0 + want.amax()),
                "filter {i}"
            );
            e[i] = Vector3::new(i as f64, 1.0 - i as f64, 0.5);
            expected_sum += f.psi(i).tr_mul(&e[i]);
        }
        assert!(got[f.order()..].iter().all(|v| *v == Vector3::zeros()));
        let sum = f.psi_tr_times_sum(&e);
        assert!((sum - expected_sum).amax() <= 1e-12 * (1.0 + expected_sum.amax()));
    }

    /// Row r touches every third column from r on (a support with gaps and rows of
    /// different lengths, none a whole number of lanes).
    fn gappy<const L: usize>() -> RowSupport<L> {
        let mut used = [[false; L]; 3];
        for (r, row) in used.iter_mut().enumerate() {
            for (c, u) in row.iter_mut().enumerate() {
                *u = c >= r && (c - r) % 3 != 1;
            }
        }
        RowSupport::from_mask(&used)
    }

    #[test]
    fn packed_products_equal_the_matrix_products() {
        for hold in [InputHold::Zoh, InputHold::Foh] {
            check_products::<21>(hold, RowSupport::dense());
            check_products::<39>(hold, RowSupport::dense());
            check_products::<21>(hold, gappy());
            check_products::<39>(hold, gappy());
        }
        crate::wide::portable_only(|| check_products::<39>(InputHold::Foh, gappy()));
    }

    #[test]
    fn discretization_is_exact_for_constant_and_ramp_inputs() {
        let (alpha, t) = (7.5, 1e-3);
        let d = Discretization::new(alpha, t);
        // Constant input w = 1 from x = 0: x(T) = (1 - e^{-aT}) / a.
        assert!((d.g - (1.0 - (-alpha * t).exp()) / alpha).abs() < 1e-12 * d.g);
        // Ramp w(t) = t / T from x = 0: x(T) = h, compare with a fine quadrature.
        let n = 100_000;
        let mut q = 0.0;
        for k in 0..n {
            let tau = (k as f64 + 0.5) * t / n as f64;
            q += (-alpha * (t - tau)).exp() * tau / t * (t / n as f64);
        }
        assert!((d.h - q).abs() < 1e-12 * t, "{} vs {q}", d.h);
        let small = Discretization::new(1e-6, 1e-3);
        assert!((small.h - 0.5e-3).abs() < 1e-9);
    }
}
