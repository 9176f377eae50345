//! The loop's enums, each defined once with its list of values and their names. The status
//! JSON, the recording's schema and the configuration parser all use these lists and names.

/// Legs of the robot.
pub const LEGS: usize = 4;
/// Joints of one leg (hip, thigh, calf).
pub const JOINTS: usize = 3;

/// Defines a field-less enum with `ALL` (every value, in order), `as_str` / `from_name` (its
/// snake_case name), `Display`, and serde as that name.
macro_rules! named_enum {
    (
        $(#[$meta:meta])*
        pub enum $name:ident {
            $( $(#[$vmeta:meta])* $variant:ident = $text:literal, )+
        }
    ) => {
        $(#[$meta])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
        pub enum $name {
            $( $(#[$vmeta])* $variant, )+
        }

        impl $name {
            /// Every value, in declaration order.
            pub const ALL: &'static [$name] = &[$($name::$variant),+];

            /// The value's name as the status, the recording and the config write it.
            pub const fn as_str(self) -> &'static str {
                match self {
                    $( $name::$variant => $text, )+
                }
            }

            /// The value of a name, if it is one.
            pub fn from_name(name: &str) -> Option<$name> {
                Self::ALL.iter().copied().find(|v| v.as_str() == name)
            }

            /// Every name, in declaration order.
            pub fn names() -> impl Iterator<Item = &'static str> {
                Self::ALL.iter().map(|v| v.as_str())
            }
        }

        impl std::fmt::Display for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.as_str())
            }
        }

        impl serde::Serialize for $name {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                s.serialize_str(self.as_str())
            }
        }

        impl<'de> serde::Deserialize<'de> for $name {
            fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<$name, D::Error> {
                let text = <std::borrow::Cow<'de, str>>::deserialize(d)?;
                $name::from_name(&text).ok_or_else(|| {
                    let expected: Vec<&str> = $name::names().collect();
                    serde::de::Error::custom(format!(
                        "unknown {} `{}`, expected one of: {}",
                        stringify!($name),
                        text,
                        expected.join(", ")
                    ))
                })
            }
        }
    };
}

named_enum! {
    /// State of the safety supervisor.
    #[derive(Default)]
    pub enum SupervisorState {
        /// No valid state received yet: zero-torque commands only.
        #[default]
        Connecting = "connecting",
        /// Smooth, velocity-bounded move from the measured pose to the trajectory start.
        Ramp = "ramp",
        /// The configured controller tracks the trajectory.
        Run = "run",
        /// Latched damping after a safety trip, until the operator re-arms.
        Fault = "fault",
        /// Shutting down: damping for the configured time, then stop commands.
        Stopping = "stopping",
        /// Stop commands sent; the loop is about to end.
        Stopped = "stopped",
    }
}

named_enum! {
    /// Why the supervisor latched a fault.
    #[derive(Default)]
    pub enum FaultReason {
        #[default]
        None = "none",
        /// No datagram from the robot for longer than the configured state timeout.
        StateTimeout = "state_timeout",
        /// Datagrams keep arriving but the robot's state stopped changing (its tick did not
        /// advance) for longer than the frozen timeout.
        FrozenState = "frozen_state",
        /// |q - q_d| stayed above the following-error limit for too long.
        FollowingError = "following_error",
        /// A motor's winding temperature reached the fault threshold.
        Overheat = "overheat",
        /// A measured joint position left the protection band.
        PositionBand = "position_band",
        /// A measured joint velocity exceeded the limit.
        Velocity = "velocity",
        /// Measured mechanical power sum |tau_est * dq| exceeded the limit.
        Power = "power",
        /// A non-finite value in the state or the controller output.
        NonFinite = "non_finite",
        /// The controller returned an error.
        Controller = "controller",
        /// E-stop button on the wireless remote.
        RemoteEstop = "remote_estop",
        /// E-stop commanded by the operator (status socket).
        OperatorEstop = "operator_estop",
        /// Another leg faulted and the fault scope is the whole robot.
        OtherLeg = "other_leg",
        /// Every state was implausible (what the motor cannot have done) for longer than
        /// `plausibility.fault_ms`.
        Implausible = "implausible_state",
        /// States kept arriving later than `timeouts.max_state_age_ms` by the robot's own
        /// clock for longer than the frozen timeout.
        StateLate = "late_state",
        /// A streamed path stopped for longer than `setpoints.timeout_ms` and
        /// `setpoints.on_timeout` is `damp`.
        SetpointTimeout = "setpoint_timeout",
    }
}

named_enum! {
    /// Why a state was found implausible.
    #[derive(Default)]
    pub enum Implausible {
        #[default]
        None = "none",
        /// A value of the state is not finite.
        NonFinite = "non_finite",
        /// |dq| beyond what the motor can reach.
        Velocity = "velocity",
        /// |tau_est| beyond what the motor can produce.
        Torque = "torque",
        /// The joint moved farther than the motor can since the last plausible state.
        Position = "position",
        /// The reported speed disagrees with the change of position.
        VelocityMismatch = "velocity_mismatch",
        /// The winding temperature jumped.
        Temperature = "temperature",
    }
}

named_enum! {
    /// What a fault on one leg damps.
    #[derive(Default)]
    pub enum FaultScope {
        /// Every driven leg: the robot moves as one or not at all.
        #[default]
        Robot = "robot",
        /// Only the leg that faulted; the others go on.
        Leg = "leg",
    }
}

named_enum! {
    /// Where the controllers' joint velocity comes from.
    #[derive(Default)]
    pub enum VelocityEstimator {
        /// A Kalman filter on the encoder positions (constant-acceleration model).
        #[default]
        Kalman = "kalman",
        /// A first-order low-pass of the reported velocity (the baseline).
        LowPass = "lowpass",
        /// The reported velocity as it is.
        Raw = "raw",
    }
}

named_enum! {
    /// What drives a leg's desired path: one source at a time, switched explicitly.
    #[derive(Default)]
    pub enum PathSource {
        /// The configuration's `[trajectory]` (the harmonic or the points of its file).
        #[default]
        File = "file",
        /// Setpoints streamed over ROS 2 (`joint_trajectory`, `commands`).
        Ros2 = "ros2",
        /// Setpoints streamed to the local datagram socket (`setpoints.sock`).
        Local = "local",
    }
}

impl PathSource {
    /// Whether the path comes from a setpoint stream.
    pub fn is_stream(self) -> bool {
        self != PathSource::File
    }
}

named_enum! {
    /// What a leg whose stream stopped does once `setpoints.timeout_ms` has passed.
    #[derive(Default)]
    pub enum StreamTimeout {
        /// Keep holding the last point under control.
        #[default]
        Hold = "hold",
        /// Latch the `setpoint_timeout` fault: damping until re-armed.
        Damp = "damp",
    }
}

named_enum! {
    /// Why a streamed setpoint was not used.
    pub enum SetpointRefusal {
        /// The message could not be read (length, magic, version, flags, encoding).
        BadMessage = "bad_message",
        /// Joint names unknown, repeated, or naming part of a leg.
        JointNames = "joint_names",
        /// A number of values that fits no documented layout.
        ValueCount = "value_count",
        /// A trajectory without points.
        NoPoints = "no_points",
        /// Point times that do not increase.
        TimeNotIncreasing = "time_not_increasing",
        /// More points in one message than the generator holds.
        TooManyPoints = "too_many_points",
        /// A point due further ahead than the generator looks.
        TooFarAhead = "too_far_ahead",
        /// A leg the daemon does not drive.
        NotDriven = "not_driven",
        /// A value that is not finite.
        NonFinite = "non_finite",
        /// A position outside the joint limits less the protection band.
        PositionLimit = "position_limit",
        /// A velocity (given, or between two points) over `trajectory.max_velocity`.
        VelocityLimit = "velocity_limit",
        /// An acceleration over `trajectory.max_acceleration`.
        AccelerationLimit = "acceleration_limit",
        /// The leg's path comes from another source.
        NotTheSource = "not_the_source",
        /// The generator's points are full (points due too far apart in the future).
        Overflow = "overflow",
    }
}

/// The controller the configuration selects: the control law itself (one definition, in
/// `adaptive`).
pub use adaptive::Mode as ControllerMode;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_serde_uses_them() {
        for s in SupervisorState::ALL {
            assert_eq!(SupervisorState::from_name(s.as_str()), Some(*s));
            let json = serde_json::to_string(s).unwrap();
            assert_eq!(json, format!("\"{}\"", s.as_str()));
            assert_eq!(serde_json::from_str::<SupervisorState>(&json).unwrap(), *s);
        }
        for f in FaultReason::ALL {
            assert_eq!(FaultReason::from_name(f.as_str()), Some(*f));
        }
        assert_eq!(FaultReason::ALL.len(), 16);
        assert_eq!(FaultReason::StateTimeout.to_string(), "state_timeout");
    }

    #[test]
    fn an_unknown_name_is_refused_with_the_list() {
        let e = serde_json::from_str::<SupervisorState>("\"running\"").unwrap_err();
        let text = e.to_string();
        assert!(text.contains("running"), "{text}");
        assert!(text.contains("connecting, ramp, run"), "{text}");
    }
}
