//! The wire's 16-bit fixed point: tau x256, Kp x32, Kd x16 (command) and tauEst x256 (state).
//!
//! Like the SDK, the value is multiplied in f32 and truncated toward zero. Unlike the SDK
//! (which stores the low 16 bits of a 32-bit integer and so wraps: 200 N m goes out as
//! -56 N m), a value outside the representable range is limited to the nearest end and
//! flagged. NaN is encoded as 0 and flagged. Gains are never negative: a negative Kp or Kd
//! (below the resolution) is limited to 0.
//!
//! The offline simulator uses [`quantize_tau`], [`quantize_kp`], [`quantize_kd`] to apply
//! exactly the wire's rounding.

/// tau and tauEst: raw = trunc(tau * 256).
pub const TAU_SCALE: f32 = 256.0;
/// Kp: raw = trunc(Kp * 32).
pub const KP_SCALE: f32 = 32.0;
/// Kd: raw = trunc(Kd * 16).
pub const KD_SCALE: f32 = 16.0;

/// Smallest torque on the wire, N m.
pub const TAU_MIN: f32 = i16::MIN as f32 / TAU_SCALE;
/// Largest torque on the wire, N m (127.996).
pub const TAU_MAX: f32 = i16::MAX as f32 / TAU_SCALE;
/// Largest Kp on the wire (1023.97); the smallest is 0.
pub const KP_MAX: f32 = i16::MAX as f32 / KP_SCALE;
/// Largest Kd on the wire (2047.94); the smallest is 0.
pub const KD_MAX: f32 = i16::MAX as f32 / KD_SCALE;

/// A value in wire fixed point, and whether it had to be limited to get there.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Fixed {
    /// The i16 that goes on the wire.
    pub raw: i16,
    /// True if the input was NaN or outside the representable range.
    pub limited: bool,
}

#[inline(always)]
fn to_fixed(value: f32, scale: f32, min_raw: i16) -> Fixed {
    // f32 product and truncation toward zero, as the SDK does. `as i32` truncates and
    // saturates (infinities land out of range, NaN gives 0) in one instruction, where
    // `f32::trunc` is a libm call on baseline x86-64; the clamp is branch-free.
    let truncated = (value * scale) as i32;
    let raw = truncated.clamp(min_raw as i32, i16::MAX as i32);
    Fixed {
        raw: raw as i16,
        limited: raw != truncated || value.is_nan(),
    }
}

/// Torque (command tau or state tauEst), N m, to wire fixed point.
#[inline]
pub fn tau_to_wire(tau: f32) -> Fixed {
    to_fixed(tau, TAU_SCALE, i16::MIN)
}

/// Position gain to wire fixed point (limited to `0 ..= KP_MAX`).
#[inline]
pub fn kp_to_wire(kp: f32) -> Fixed {
    to_fixed(kp, KP_SCALE, 0)
}

/// Velocity gain to wire fixed point (limited to `0 ..= KD_MAX`).
#[inline]
pub fn kd_to_wire(kd: f32) -> Fixed {
    to_fixed(kd, KD_SCALE, 0)
}

/// Wire torque to N m.
#[inline]
pub fn tau_from_wire(raw: i16) -> f32 {
    raw as f32 / TAU_SCALE
}

/// Wire Kp to the gain. Negative raw values (which this crate never sends but a foreign
/// sender may) decode as they are.
#[inline]
pub fn kp_from_wire(raw: i16) -> f32 {
    raw as f32 / KP_SCALE
}

/// Wire Kd to the gain.
#[inline]
pub fn kd_from_wire(raw: i16) -> f32 {
    raw as f32 / KD_SCALE
}

/// The torque the robot receives when `tau` is sent.
#[inline]
pub fn quantize_tau(tau: f32) -> f32 {
    tau_from_wire(tau_to_wire(tau).raw)
}

/// The Kp the robot receives when `kp` is sent.
#[inline]
pub fn quantize_kp(kp: f32) -> f32 {
    kp_from_wire(kp_to_wire(kp).raw)
}

/// The Kd the robot receives when `kd` is sent.
#[inline]
pub fn quantize_kd(kd: f32) -> f32 {
    kd_from_wire(kd_to_wire(kd).raw)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn truncates_toward_zero_like_the_sdk() {
        assert_eq!(kd_to_wire(0.7).raw, 11);
        assert_eq!(quantize_kd(0.7), 0.6875);
        assert_eq!(tau_to_wire(1.5).raw, 384);
        assert_eq!(tau_to_wire(-3.25).raw, -832);
        assert_eq!(tau_to_wire(-0.001).raw, 0);
        assert_eq!(tau_to_wire(-1.0 / 256.0 - 1e-4).raw, -1);
        assert_eq!(kp_to_wire(1023.9).raw, 32764);
        assert_eq!(kp_to_wire(20.5).raw, 656);
    }

    #[test]
    fn limits_instead_of_wrapping() {
        let t = tau_to_wire(200.0);
        assert_eq!(
            t,
            Fixed {
                raw: i16::MAX,
                limited: true
            }
        );
        assert_eq!(
            tau_to_wire(-200.0),
            Fixed {
                raw: i16::MIN,
                limited: true
            }
        );
        assert_eq!(
            kp_to_wire(2000.0),
            Fixed {
                raw: i16::MAX,
                limited: true
            }
        );
        assert_eq!(
            kd_to_wire(-1.0),
            Fixed {
                raw: 0,
                limited: true
            }
        );
        assert_eq!(kp_to_wire(f32::INFINITY).raw, i16::MAX);
        assert_eq!(tau_to_wire(f32::NEG_INFINITY).raw, i16::MIN);
        assert_eq!(tau_to_wire(f32::MAX).raw, i16::MAX);
    }

    #[test]
    fn range_edges_are_exact() {
        assert_eq!(
            tau_to_wire(TAU_MAX),
            Fixed {
                raw: i16::MAX,
                limited: false
            }
        );
        assert_eq!(
            tau_to_wire(TAU_MIN),
            Fixed {
                raw: i16::MIN,
                limited: false
            }
        );
        assert!(tau_to_wire(128.0).limited);
        assert!(!tau_to_wire(127.999).limited);
        assert!(tau_to_wire(-128.01).limited);
        assert_eq!(
            kp_to_wire(KP_MAX),
            Fixed {
                raw: i16::MAX,
                limited: false
            }
        );
        assert_eq!(
            kd_to_wire(KD_MAX),
            Fixed {
                raw: i16::MAX,
                limited: false
            }
        );
        // Below the resolution a small negative gain truncates to 0 like the SDK: not limited.
        assert_eq!(
            kd_to_wire(-0.01),
            Fixed {
                raw: 0,
                limited: false
            }
        );
    }

    /// The definition: f32 product, `trunc`, then compare against the i16 range.
    fn by_definition(value: f32, scale: f32, min_raw: i16) -> Fixed {
        if value.is_nan() {
            return Fixed {
                raw: 0,
                limited: true,
            };
        }
        let t = (value * scale).trunc();
        if t > i16::MAX as f32 {
            Fixed {
                raw: i16::MAX,
                limited: true,
            }
        } else if t < min_raw as f32 {
            Fixed {
                raw: min_raw,
                limited: true,
            }
        } else {
            Fixed {
                raw: t as i16,
                limited: false,
            }
        }
    }

    #[test]
    fn integer_truncation_equals_the_definition() {
        // Every f32 bit pattern on a coarse stride plus the neighbourhoods of each range edge.
        let mut values: Vec<f32> = (0..=u32::MAX / 4099)
            .map(|i| f32::from_bits(i * 4099))
            .collect();
        for edge in [TAU_MIN, TAU_MAX, KP_MAX, KD_MAX, 0.0, 128.0, -128.0] {
            let mut v = edge;
            for _ in 0..64 {
                values.extend([v, -v]);
                v = f32::from_bits(v.to_bits() + 1);
            }
        }
        for v in values {
            assert_eq!(
                tau_to_wire(v),
                by_definition(v, TAU_SCALE, i16::MIN),
                "tau {v:e}"
            );
            assert_eq!(kp_to_wire(v), by_definition(v, KP_SCALE, 0), "kp {v:e}");
            assert_eq!(kd_to_wire(v), by_definition(v, KD_SCALE, 0), "kd {v:e}");
        }
    }

    #[test]
    fn nan_is_zero_and_flagged() {
        for f in [tau_to_wire, kp_to_wire, kd_to_wire] {
            assert_eq!(
                f(f32::NAN),
                Fixed {
                    raw: 0,
                    limited: true
                }
            );
        }
    }
}
