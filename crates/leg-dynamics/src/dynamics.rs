//! Rigid-body dynamics of the leg: M, C, g, inverse and forward dynamics, energies.

use crate::kinematics::{Kinematics, joint_rotations};
use crate::model::LegModel;
use crate::regressors::{ValueSink, controller_terms};
use crate::spatial::Twist;
use crate::{Mat3, Vec3};

/// Joint-side effects outside the rigid-body model, for simulating a real leg: reflected rotor
/// inertia and friction. Friction torque = `viscous * dq + coulomb * smooth_sign(dq)`, and it
/// opposes the applied torque.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointExtras {
    /// Reflected rotor inertia per joint, added to the diagonal of M, kg m^2.
    pub armature: Vec3,
    /// Viscous friction coefficient per joint, N m s / rad.
    pub viscous: Vec3,
    /// Dry (Coulomb) friction per joint, N m.
    pub coulomb: Vec3,
    /// Velocity scale of the smooth sign, rad/s (`tanh(dq / smoothing)`); 0 gives the exact
    /// sign (0 at rest).
    pub coulomb_smoothing: f64,
}

impl JointExtras {
    /// No armature, no friction: the plain rigid-body model.
    pub const NONE: JointExtras = JointExtras {
        armature: Vec3::new(0.0, 0.0, 0.0),
        viscous: Vec3::new(0.0, 0.0, 0.0),
        coulomb: Vec3::new(0.0, 0.0, 0.0),
        coulomb_smoothing: 0.0,
    };

    /// Friction torque at joint velocity `dq` (positive along the motion).
    pub fn friction_torque(&self, dq: &Vec3) -> Vec3 {
        Vec3::from_fn(|i, _| {
            self.viscous[i] * dq[i] + self.coulomb[i] * smooth_sign(dq[i], self.coulomb_smoothing)
        })
    }
}

impl Default for JointExtras {
    fn default() -> Self {
        JointExtras::NONE
    }
}

/// tanh from one `exp` (libm's tanh goes through the slower expm1): within 2.3e-16 of it
/// absolutely, which is all a friction model needs. Past |x| = 19, tanh is 1 in f64.
#[inline]
pub fn tanh(x: f64) -> f64 {
    let a = x.abs();
    let t = if a > 19.0 {
        1.0
    } else {
        1.0 - 2.0 / ((2.0 * a).exp() + 1.0)
    };
    t.copysign(x)
}

/// `tanh(x / smoothing)` for `smoothing > 0`, else the sign of x (0 at 0).
pub fn smooth_sign(x: f64, smoothing: f64) -> f64 {
    if smoothing > 0.0 {
        tanh(x / smoothing)
    } else if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

impl LegModel {
    /// Joint-space mass matrix M(q) (symmetric positive definite).
    pub fn mass_matrix(&self, q: &Vec3) -> Mat3 {
        let kin = Kinematics::new(self, q);
        self.mass_matrix_from(&kin)
    }

    #[inline(always)]
    pub(crate) fn mass_matrix_from(&self, kin: &Kinematics) -> Mat3 {
        let mut m = Mat3::zeros();
        for i in 0..3 {
            let inertia = &self.spatial[i];
            for k in 0..=i {
                let (f, n) = inertia.apply(&kin.s[i][k]);
                for j in 0..=k {
                    m[(j, k)] += kin.s[i][j].linear.dot(&f) + kin.s[i][j].angular.dot(&n);
                }
            }
        }
        m[(1, 0)] = m[(0, 1)];
        m[(2, 0)] = m[(0, 2)];
        m[(2, 1)] = m[(1, 2)];
        m
    }

    /// Coriolis and centrifugal matrix C(q, dq) from the Christoffel symbols of M, so that
    /// `Mdot - 2C` is skew-symmetric and `C dq` is the velocity-product torque.
    pub fn coriolis_matrix(&self, q: &Vec3, dq: &Vec3) -> Mat3 {
        let kin = Kinematics::new(self, q);
        let mut c = Mat3::zeros();
        for k in 0..3 {
            let mut sink = ValueSink {
                inertia: &self.spatial,
                out: Vec3::zeros(),
            };
            controller_terms(
                &kin,
                dq,
                &Vec3::ith(k, 1.0),
                &Vec3::zeros(),
                false,
                &mut sink,
            );
            c.set_column(k, &sink.out);
        }
        c
    }

    /// `C(q, dq) v` without forming C.
    pub fn coriolis_times(&self, q: &Vec3, dq: &Vec3, v: &Vec3) -> Vec3 {
        let kin = Kinematics::new(self, q);
        let mut sink = ValueSink {
            inertia: &self.spatial,
            out: Vec3::zeros(),
        };
        controller_terms(&kin, dq, v, &Vec3::zeros(), false, &mut sink);
        sink.out
    }

    /// Gravity torque g(q) = dU/dq.
    pub fn gravity(&self, q: &Vec3) -> Vec3 {
        self.inverse_dynamics(q, &Vec3::zeros(), &Vec3::zeros())
    }

    /// Inverse dynamics (recursive Newton-Euler in body frames): the joint torque
    /// `M ddq + C dq + g` that produces `ddq` at (q, dq).
    pub fn inverse_dynamics(&self, q: &Vec3, dq: &Vec3, ddq: &Vec3) -> Vec3 {
        self.inverse_dynamics_from(&joint_rotations(self, q), dq, ddq)
    }

    #[inline(always)]
    fn inverse_dynamics_from(&self, rot: &[Mat3; 3], dq: &Vec3, ddq: &Vec3) -> Vec3 {
        let mut force = [Vec3::zeros(); 3];
        let mut moment = [Vec3::zeros(); 3];
        // Gravity as an upward acceleration of the trunk.
        let mut v = Twist::ZERO;
        let mut a = Twist::new(Vec3::new(0.0, 0.0, self.gravity), Vec3::zeros());
        for i in 0..3 {
            let jm = &self.joints[i];
            let r = rot[i];
            let joint_velocity = jm.axis * dq[i];
            let v_parent = v.in_child(&r, &jm.origin_xyz);
            v = Twist::new(v_parent.linear, v_parent.angular + joint_velocity);
            let a_parent = a.in_child(&r, &jm.origin_xyz);
            a = Twist::new(
                a_parent.linear + v.linear.cross(&joint_velocity),
                a_parent.angular + jm.axis * ddq[i] + v.angular.cross(&joint_velocity),
            );
            let inertia = &self.spatial[i];
            let (hf, hn) = inertia.apply(&v);
            let (af, an) = inertia.apply(&a);
            force[i] = af + v.angular.cross(&hf);
            moment[i] = an + v.angular.cross(&hn) + v.linear.cross(&hf);
        }
        let mut tau = Vec3::zeros();
        for i in (0..3).rev() {
            tau[i] = self.joints[i].axis.dot(&moment[i]);
            if i > 0 {
                let f = rot[i] * force[i];
                let n = rot[i] * moment[i] + self.joints[i].origin_xyz.cross(&f);
                force[i - 1] += f;
                moment[i - 1] += n;
            }
        }
        tau
    }

    /// Forward dynamics: joint accelerations under applied joint torque `tau`, with the
    /// armature added to M and friction subtracted from `tau`.
    pub fn forward_dynamics(&self, q: &Vec3, dq: &Vec3, tau: &Vec3, extras: &JointExtras) -> Vec3 {
        let rot = joint_rotations(self, q);
        let bias = self.inverse_dynamics_from(&rot, dq, &Vec3::zeros());
        let kin = Kinematics::from_rotations(self, &rot);
        let m = self.mass_matrix_from(&kin) + Mat3::from_diagonal(&extras.armature);
        let rhs = tau - extras.friction_torque(dq) - bias;
        match m.cholesky() {
            Some(ch) => ch.solve(&rhs),
            // Only a negative armature can make M + armature indefinite.
            None => m
                .lu()
                .solve(&rhs)
                .unwrap_or_else(|| Vec3::from_element(f64::NAN)),
        }
    }

    /// Kinetic energy `dq^T M dq / 2`, J.
    pub fn kinetic_energy(&self, q: &Vec3, dq: &Vec3) -> f64 {
        let kin = Kinematics::new(self, q);
        (0..3)
            .map(|i| {
                let v = kin.twist(i, dq);
                0.5 * self.spatial[i].bilinear(&v, &v)
            })
            .sum()
    }

    /// Potential energy in gravity, zero at the trunk frame's origin height, J.
    pub fn potential_energy(&self, q: &Vec3) -> f64 {
        let poses = self.frame_poses(q);
        (0..3)
            .map(|i| {
                let s = &self.spatial[i];
                let com_world = poses[i].translation * s.mass + poses[i].rotation * s.first_moment;
                self.gravity * com_world.z
            })
            .sum()
    }

    /// Generalized momentum `p = M(q) dq`.
    pub fn momentum(&self, q: &Vec3, dq: &Vec3) -> Vec3 {
        self.mass_matrix(q) * dq
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tanh_matches_libm_absolutely() {
        let mut worst = 0.0f64;
        for k in -400_000..=400_000 {
            let x = k as f64 * 5e-5;
            worst = worst.max((tanh(x) - x.tanh()).abs());
        }
        for x in [
            1e-300,
            1e-20,
            1e-9,
            18.9999,
            19.0,
            19.0001,
            700.0,
            f64::INFINITY,
        ] {
            worst = worst.max((tanh(x) - x.tanh()).abs());
            worst = worst.max((tanh(-x) - (-x).tanh()).abs());
        }
        assert!(worst <= 2.3e-16, "{worst:e}");
        assert!(tanh(f64::NAN).is_nan());
        assert_eq!(tanh(0.0), 0.0);
        assert_eq!(smooth_sign(-3.0, 0.0), -1.0);
    }
}
