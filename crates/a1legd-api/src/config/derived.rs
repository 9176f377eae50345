//! What the daemon makes of a configuration: the loop's fixed-size parameters and a ready
//! controller. Used by the daemon and by `a1leg experiment`, so both run the same thing.

use super::validated::Config;
use a1_proto::Leg;
use adaptive::Controller;
use leg_dynamics::{LegModel, ModelError};
use leg_loop::stream::SetpointLimits;
use leg_loop::{LegParams, LoopParams, PerLeg};
use std::path::PathBuf;

/// Why a configuration's controller could not be built.
#[derive(Debug, thiserror::Error)]
pub enum ControllerBuildError {
    #[error("model.urdf {path}: {source}")]
    Urdf {
        path: PathBuf,
        #[source]
        source: ModelError,
    },
    #[error("controller: {0}")]
    Controller(adaptive::ConfigError),
}

impl Config {
    /// The nominal model leg `leg`'s controller starts from: `model.urdf`, or the built-in A1
    /// set.
    pub fn nominal_model(&self, leg: Leg) -> Result<LegModel, ControllerBuildError> {
        match &self.urdf {
            Some(p) => {
                LegModel::from_urdf_path(p, leg).map_err(|source| ControllerBuildError::Urdf {
                    path: p.clone(),
                    source,
                })
            }
            None => Ok(LegModel::a1_nominal(leg)),
        }
    }

    /// Leg `leg`'s controller on its nominal model (allocates: never on the RT thread).
    pub fn build_controller(&self, leg: Leg) -> Result<Box<Controller>, ControllerBuildError> {
        let model = self.nominal_model(leg)?;
        let c = Controller::new(self.leg(leg).controller, &model)
            .map_err(ControllerBuildError::Controller)?;
        Ok(Box::new(c))
    }

    /// Every driven leg's controller, at its leg's index.
    pub fn build_controllers(&self) -> Result<PerLeg<Box<Controller>>, ControllerBuildError> {
        let mut out: PerLeg<Box<Controller>> = Default::default();
        for leg in self.driven_legs() {
            out[leg.index()] = Some(self.build_controller(leg)?);
        }
        Ok(out)
    }

    /// Leg `leg`'s part of the loop's parameters.
    pub fn leg_params(&self, leg: Leg) -> LegParams {
        let l = self.leg(leg);
        LegParams {
            leg,
            mode: l.controller.mode,
            torque_limit: l.limits.torque,
            supervisor: *l.supervisor,
            trajectory: l.trajectory.path(),
            fade_in_s: l.trajectory.fade_in_s,
            omega: l.trajectory.omega,
            switch_ticks: l.controller.switching.ramp_ticks,
            switch_max_step: l.controller.switching.max_torque_step,
            estimation: self.estimation,
            source: self.setpoints.source,
            stream: self.setpoints.stream,
        }
    }

    /// What a streamed setpoint may ask of the driven legs: each leg's joint limits, and the
    /// strictest band and bounds of the driven legs.
    pub fn setpoint_limits(&self) -> SetpointLimits {
        let mut limits = SetpointLimits {
            driven: [false; 4],
            joint_limits: Leg::ALL.map(|l| self.leg(l).supervisor.joint_limits),
            band: 0.0,
            max_velocity: f64::INFINITY,
            max_acceleration: f64::INFINITY,
        };
        for leg in self.driven_legs() {
            let l = self.leg(leg);
            limits.driven[leg.index()] = true;
            limits.band = limits.band.max(l.supervisor.position_band);
            limits.max_velocity = limits.max_velocity.min(l.trajectory.max_velocity);
            limits.max_acceleration = limits.max_acceleration.min(l.trajectory.max_acceleration);
        }
        limits
    }

    /// The loop's parameters of this configuration, as generation `generation`.
    pub fn loop_params(&self, generation: u64) -> LoopParams {
        let mut legs: PerLeg<LegParams> = Default::default();
        for leg in self.driven_legs() {
            legs[leg.index()] = Some(self.leg_params(leg));
        }
        LoopParams {
            generation,
            period_ns: self.realtime.period_ns,
            robot: self.robot.variant,
            other_motors: self.other_motors.command(),
            fault_scope: self.robot.fault_scope,
            legs,
        }
    }
}
