//! What the daemon makes of a configuration: the loop's fixed-size parameters and a ready
//! controller. Used by the daemon and by `a1leg experiment`, so both run the same thing.

use super::Config;
use adaptive::Controller;
use leg_dynamics::{LegModel, ModelError};
use leg_loop::LoopParams;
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
    /// The nominal model the controller starts from: `model.urdf`, or the built-in A1 set.
    pub fn nominal_model(&self) -> Result<LegModel, ControllerBuildError> {
        let leg = self.robot.leg;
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

    /// The configuration's controller on its nominal model (allocates: never on the RT
    /// thread).
    pub fn build_controller(&self) -> Result<Box<Controller>, ControllerBuildError> {
        let model = self.nominal_model()?;
        let c =
            Controller::new(&self.controller, &model).map_err(ControllerBuildError::Controller)?;
        Ok(Box::new(c))
    }

    /// The loop's parameters of this configuration, as generation `generation`.
    pub fn loop_params(&self, generation: u64) -> LoopParams {
        LoopParams {
            generation,
            mode: self.mode(),
            period_ns: self.realtime.period_ns,
            robot: self.robot.variant,
            motors: self.robot.leg.motors(),
            other_motors: self.other_motors.command(),
            torque_limit: self.limits.torque,
            supervisor: self.supervisor,
            trajectory: self.trajectory.path(),
            fade_in_s: self.trajectory.fade_in_s,
            omega: self.trajectory.omega,
            switch_ticks: self.controller.switching.ramp_ticks,
            switch_max_step: self.controller.switching.max_torque_step,
        }
    }
}
