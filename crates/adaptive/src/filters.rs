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

/// The bank's state for `L` parameter columns.
#[derive(Debug, Clone)]
pub struct MomentumFilters<const L: usize> {
    order: usize,
    hold: InputHold,
    alpha: [f64; MAX_FILTER_ORDER],
    beta: [f64; MAX_FILTER_ORDER],
    coef: [Discretization; MAX_FILTER_ORDER],
    psi: [SMatrix<f64, 3, L>; MAX_FILTER_ORDER],
    y: [Vector3<f64>; MAX_FILTER_ORDER],
    /// Regressor inputs at the previous sample (Phi_p, Phi_h) and the known torque part.
    prev_phi_p: SMatrix<f64, 3, L>,
    prev_phi_h: SMatrix<f64, 3, L>,
    prev_known: Vector3<f64>,
    initialized: bool,
}

impl<const L: usize> MomentumFilters<L> {
    pub fn new(config: &FilterConfig, period: f64) -> Result<Self, ConfigError> {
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
            psi: [SMatrix::zeros(); MAX_FILTER_ORDER],
            y: [Vector3::zeros(); MAX_FILTER_ORDER],
            prev_phi_p: SMatrix::zeros(),
            prev_phi_h: SMatrix::zeros(),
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

    /// Initial conditions at the measured state: Psi_i = -beta_i Phi_p(q0, dq0), y_i = 0,
    /// so Y_i(t0) = 0. `known` is the part of the net joint torque that is modelled outside
    /// the parameters (minus the friction feed-forward's friction estimate) at this sample.
    pub fn reset(
        &mut self,
        phi_p: &SMatrix<f64, 3, L>,
        phi_h: &SMatrix<f64, 3, L>,
        known: &Vector3<f64>,
    ) {
        for i in 0..self.order {
            self.psi[i] = -self.beta[i] * phi_p;
            self.y[i] = Vector3::zeros();
        }
        self.prev_phi_p = *phi_p;
        self.prev_phi_h = *phi_h;
        self.prev_known = *known;
        self.initialized = true;
    }

    /// Advances one period and returns Psi_i rho at the new sample (entries past the order
    /// are zero; the same as [`Self::psi_times`] afterwards, in the same pass over Psi).
    /// `applied` is the torque that acted over the period just ended (held), `phi_p`,
    /// `phi_h`, `known` are the values at the sample that ends it.
    pub fn advance(
        &mut self,
        applied: &Vector3<f64>,
        phi_p: &SMatrix<f64, 3, L>,
        phi_h: &SMatrix<f64, 3, L>,
        known: &Vector3<f64>,
        rho: &SVector<f64, L>,
    ) -> [Vector3<f64>; MAX_FILTER_ORDER] {
        let foh = self.hold == InputHold::Foh;
        let spread = spread_rows(rho);
        let rho3 = spread.as_slice();
        let mut psi_rho = [Vector3::zeros(); MAX_FILTER_ORDER];
        // Flat column-major slices: one multiply-add chain per entry that vectorizes.
        let (p0, h0) = (self.prev_phi_p.as_slice(), self.prev_phi_h.as_slice());
        let (p1, h1) = (phi_p.as_slice(), phi_h.as_slice());
        for (i, out) in psi_rho[..self.order].iter_mut().enumerate() {
            let Discretization { a, g, h } = self.coef[i];
            let (al, be) = (self.alpha[i], self.beta[i]);
            // w = -beta (alpha Phi_p + Phi_h), evaluated at the previous (and current) sample.
            let psi = self.psi[i].as_mut_slice();
            if foh {
                let c_prev = -be * (g - h);
                let c_now = -be * h;
                let (kp0, kh0, kp1, kh1) = (c_prev * al, c_prev, c_now * al, c_now);
                *out = update_and_dot(psi, rho3, a, [kp0, kh0, kp1, kh1], [p0, h0, p1, h1]);
                self.y[i] = a * self.y[i]
                    + (g * be) * applied
                    + (be * (g - h)) * self.prev_known
                    + (be * h) * known;
            } else {
                let c_prev = -be * g;
                let (kp0, kh0) = (c_prev * al, c_prev);
                *out = update_and_dot(psi, rho3, a, [kp0, kh0], [p0, h0]);
                self.y[i] = a * self.y[i] + (g * be) * (applied + self.prev_known);
            }
        }
        self.prev_phi_p = *phi_p;
        self.prev_phi_h = *phi_h;
        self.prev_known = *known;
        psi_rho
    }

    /// Y_i = Psi_i + beta_i Phi_p at the current sample.
    pub fn regressor(&self, i: usize, phi_p: &SMatrix<f64, 3, L>) -> SMatrix<f64, 3, L> {
        self.psi[i] + self.beta[i] * phi_p
    }

    /// Psi_i at the current sample.
    pub fn psi(&self, i: usize) -> &SMatrix<f64, 3, L> {
        &self.psi[i]
    }

    /// Psi_i rho for every filter (entries past the order are zero).
    pub fn psi_times(&self, rho: &SVector<f64, L>) -> [Vector3<f64>; MAX_FILTER_ORDER] {
        let spread = spread_rows(rho);
        let mut acc = [Vector3::zeros(); MAX_FILTER_ORDER];
        for (a, psi) in acc.iter_mut().zip(&self.psi[..self.order]) {
            let mut copy = *psi;
            *a = update_and_dot(copy.as_mut_slice(), spread.as_slice(), 1.0, [], []);
        }
        acc
    }

    /// sum_i Psi_i^T e_i over the filters (`e` holds one vector per filter).
    pub fn psi_tr_times_sum(&self, e: &[Vector3<f64>; MAX_FILTER_ORDER]) -> SVector<f64, L> {
        // Entry-wise sum over the filters of Psi_i .* [e_i e_i ...], then each column's three
        // rows added.
        let mut sum = SMatrix::<f64, 3, L>::zeros();
        for (ei, psi) in e.iter().zip(&self.psi[..self.order]) {
            let pattern = [ei.x, ei.y, ei.z, ei.x, ei.y, ei.z];
            let out = sum.as_mut_slice();
            let psi = psi.as_slice();
            for (o, m) in out.chunks_exact_mut(6).zip(psi.chunks_exact(6)) {
                for k in 0..6 {
                    o[k] += m[k] * pattern[k];
                }
            }
            let tail = psi.len() / 6 * 6;
            for k in tail..psi.len() {
                out[k] += psi[k] * pattern[k - tail];
            }
        }
        SVector::from_fn(|c, _| sum[(0, c)] + sum[(1, c)] + sum[(2, c)])
    }

    /// y_i at the current sample.
    pub fn output(&self, i: usize) -> Vector3<f64> {
        self.y[i]
    }
}

/// `rho` with each entry repeated for the three rows of its column, so that products with a
/// 3 x L regressor run over its flat column-major storage.
fn spread_rows<const L: usize>(rho: &SVector<f64, L>) -> SMatrix<f64, 3, L> {
    SMatrix::from_fn(|_, c| rho[c])
}

/// Replaces every entry `x[k]` of a flat 3 x L regressor by
/// `decay x[k] + sum_n gain[n] input[n][k]` and returns the new regressor times rho (`rho3`
/// from [`spread_rows`]). Fixed chunks of six entries (two columns) keep every index in range
/// at compile time, so the loop vectorizes and the six sums overlap.
#[inline(always)]
fn update_and_dot<const N: usize>(
    x: &mut [f64],
    rho3: &[f64],
    decay: f64,
    gain: [f64; N],
    input: [&[f64]; N],
) -> Vector3<f64> {
    let mut six = [0.0f64; 6];
    let whole = x.len() / 6 * 6;
    for (c, (xs, rs)) in x[..whole]
        .chunks_exact_mut(6)
        .zip(rho3[..whole].chunks_exact(6))
        .enumerate()
    {
        let ins: [&[f64]; N] = input.map(|s| &s[6 * c..6 * c + 6]);
        for k in 0..6 {
            let mut v = decay * xs[k];
            for n in 0..N {
                v += gain[n] * ins[n][k];
            }
            xs[k] = v;
            six[k] += v * rs[k];
        }
    }
    for k in whole..x.len() {
        let mut v = decay * x[k];
        for n in 0..N {
            v += gain[n] * input[n][k];
        }
        x[k] = v;
        six[k - whole] += v * rho3[k];
    }
    Vector3::new(six[0] + six[3], six[1] + six[4], six[2] + six[5])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ControllerConfig;

    /// A bank advanced along arbitrary inputs, so Psi has no structure to hide behind.
    fn exercised<const L: usize>(hold: InputHold) -> MomentumFilters<L> {
        let mut cfg = ControllerConfig::tuned().filters;
        cfg.regressor_hold = hold;
        let mut f = MomentumFilters::<L>::new(&cfg, 1e-3).expect("valid bank");
        let input = |k: usize, salt: f64| {
            SMatrix::<f64, 3, L>::from_fn(|r, c| ((k * 31 + r * 7 + c * 3) as f64 * salt).sin())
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

    fn check_products<const L: usize>(hold: InputHold) {
        let f = exercised::<L>(hold);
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

    #[test]
    fn flat_products_equal_the_matrix_products() {
        // 21 columns leave a remainder after pairs of columns, 30 and 39 do not / do.
        check_products::<21>(InputHold::Zoh);
        check_products::<30>(InputHold::Foh);
        check_products::<39>(InputHold::Foh);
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
