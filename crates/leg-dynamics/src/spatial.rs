//! Spatial motion vectors (twists) and the bilinear kinetic-energy form shared by every
//! regressor.

use crate::{Mat3, Vec3};
use std::ops::{Add, AddAssign, Mul, Neg, Sub};

/// A spatial motion vector: the linear velocity of a frame's origin and the angular velocity,
/// both expressed in that frame (a body twist), or any vector of the same kind (joint axis,
/// spatial acceleration).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Twist {
    /// Linear part, m/s (velocity of the frame origin).
    pub linear: Vec3,
    /// Angular part, rad/s.
    pub angular: Vec3,
}

impl Twist {
    /// The zero twist.
    pub const ZERO: Twist = Twist {
        linear: Vec3::new(0.0, 0.0, 0.0),
        angular: Vec3::new(0.0, 0.0, 0.0),
    };

    /// A twist from its linear and angular parts.
    pub const fn new(linear: Vec3, angular: Vec3) -> Self {
        Twist { linear, angular }
    }

    /// Motion cross product `self x other` (Featherstone's crm(self) other).
    #[inline(always)]
    pub fn cross(&self, other: &Twist) -> Twist {
        Twist {
            linear: self.angular.cross(&other.linear) + self.linear.cross(&other.angular),
            angular: self.angular.cross(&other.angular),
        }
    }

    /// Re-expresses a motion vector given in a parent frame in a child frame whose origin sits
    /// at `origin` (parent coordinates) and whose orientation is `rotation` (child -> parent).
    #[inline(always)]
    pub(crate) fn in_child(&self, rotation: &Mat3, origin: &Vec3) -> Twist {
        Twist {
            linear: rotation.tr_mul(&(self.linear + self.angular.cross(origin))),
            angular: rotation.tr_mul(&self.angular),
        }
    }
}

impl Add for Twist {
    type Output = Twist;
    #[inline(always)]
    fn add(self, o: Twist) -> Twist {
        Twist::new(self.linear + o.linear, self.angular + o.angular)
    }
}

impl Sub for Twist {
    type Output = Twist;
    #[inline(always)]
    fn sub(self, o: Twist) -> Twist {
        Twist::new(self.linear - o.linear, self.angular - o.angular)
    }
}

impl AddAssign for Twist {
    #[inline(always)]
    fn add_assign(&mut self, o: Twist) {
        self.linear += o.linear;
        self.angular += o.angular;
    }
}

impl Neg for Twist {
    type Output = Twist;
    #[inline(always)]
    fn neg(self) -> Twist {
        Twist::new(-self.linear, -self.angular)
    }
}

impl Mul<f64> for Twist {
    type Output = Twist;
    #[inline(always)]
    fn mul(self, s: f64) -> Twist {
        Twist::new(self.linear * s, self.angular * s)
    }
}

/// The inertial parameters of one body in origin form: mass, first moment `m c` and the
/// rotational inertia about the body frame's origin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct SpatialInertia {
    pub mass: f64,
    pub first_moment: Vec3,
    pub inertia_origin: Mat3,
}

impl SpatialInertia {
    /// `u^T I w`, the bilinear form whose parameter gradient is [`q_form_full10`].
    #[inline(always)]
    pub fn bilinear(&self, u: &Twist, w: &Twist) -> f64 {
        let h = self.apply(w);
        u.linear.dot(&h.0) + u.angular.dot(&h.1)
    }

    /// `I w` as (force, moment) about the frame origin.
    #[inline(always)]
    pub fn apply(&self, w: &Twist) -> (Vec3, Vec3) {
        (
            w.linear * self.mass + w.angular.cross(&self.first_moment),
            self.first_moment.cross(&w.linear) + self.inertia_origin * w.angular,
        )
    }
}

/// Gradient of `u^T I w` with respect to one body's full parameters
/// `[m, m cx, m cy, m cz, Ixx, Ixy, Iyy, Ixz, Iyz, Izz]`. Symmetric in `u`, `w`;
/// the kinetic-energy regressor of a body is half of it at `u = w = twist`.
#[inline(always)]
pub(crate) fn q_form_full10(u: &Twist, w: &Twist) -> [f64; 10] {
    let (uv, uw, wv, ww) = (&u.linear, &u.angular, &w.linear, &w.angular);
    let c = uv.cross(ww) + wv.cross(uw);
    [
        uv.dot(wv),
        c.x,
        c.y,
        c.z,
        uw.x * ww.x,
        uw.x * ww.y + uw.y * ww.x,
        uw.y * ww.y,
        uw.x * ww.z + uw.z * ww.x,
        uw.y * ww.z + uw.z * ww.y,
        uw.z * ww.z,
    ]
}

/// The same gradient restricted to the paper's parameters
/// `[m xc, m yc, m zc, m, Ixx, Iyy, Izz]` (off-diagonal inertia neglected).
#[inline(always)]
pub(crate) fn q_form_paper7(u: &Twist, w: &Twist) -> [f64; 7] {
    let (uv, uw, wv, ww) = (&u.linear, &u.angular, &w.linear, &w.angular);
    let c = uv.cross(ww) + wv.cross(uw);
    [
        c.x,
        c.y,
        c.z,
        uv.dot(wv),
        uw.x * ww.x,
        uw.y * ww.y,
        uw.z * ww.z,
    ]
}
