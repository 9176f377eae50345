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

use nalgebra::{SMatrix, Vector3};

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

    /// Advances one period. `applied` is the torque that acted over the period just ended
    /// (held), `phi_p`, `phi_h`, `known` are the values at the sample that ends it.
    pub fn advance(
        &mut self,
        applied: &Vector3<f64>,
        phi_p: &SMatrix<f64, 3, L>,
        phi_h: &SMatrix<f64, 3, L>,
        known: &Vector3<f64>,
    ) {
        let foh = self.hold == InputHold::Foh;
        for i in 0..self.order {
            let Discretization { a, g, h } = self.coef[i];
            let (al, be) = (self.alpha[i], self.beta[i]);
            // w = -beta (alpha Phi_p + Phi_h), evaluated at the previous (and current) sample.
            let psi = &mut self.psi[i];
            if foh {
                let c_prev = -be * (g - h);
                let c_now = -be * h;
                for c in 0..L {
                    for r in 0..3 {
                        let w0 = al * self.prev_phi_p[(r, c)] + self.prev_phi_h[(r, c)];
                        let w1 = al * phi_p[(r, c)] + phi_h[(r, c)];
                        psi[(r, c)] = a * psi[(r, c)] + c_prev * w0 + c_now * w1;
                    }
                }
                self.y[i] = a * self.y[i]
                    + (g * be) * applied
                    + (be * (g - h)) * self.prev_known
                    + (be * h) * known;
            } else {
                let c_prev = -be * g;
                for c in 0..L {
                    for r in 0..3 {
                        let w0 = al * self.prev_phi_p[(r, c)] + self.prev_phi_h[(r, c)];
                        psi[(r, c)] = a * psi[(r, c)] + c_prev * w0;
                    }
                }
                self.y[i] = a * self.y[i] + (g * be) * (applied + self.prev_known);
            }
        }
        self.prev_phi_p = *phi_p;
        self.prev_phi_h = *phi_h;
        self.prev_known = *known;
    }

    /// Y_i = Psi_i + beta_i Phi_p at the current sample.
    pub fn regressor(&self, i: usize, phi_p: &SMatrix<f64, 3, L>) -> SMatrix<f64, 3, L> {
        self.psi[i] + self.beta[i] * phi_p
    }

    /// y_i at the current sample.
    pub fn output(&self, i: usize) -> Vector3<f64> {
        self.y[i]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
