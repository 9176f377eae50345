"""The simulated leg: MuJoCo rigid-body physics under mock-motor's motor law and sensors.

Mirrors crates/leg-plant (Plant::step): a period is split into ceil(period / dt) equal
substeps; at the start of every substep the motor law, the actuator limits and the hard
stops are evaluated from the current state and held over the substep (the driver's fast
inner loop); then MuJoCo takes one step. Sensors are taken at the end of the period.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from . import model as leg_model
from .codec import MODE_BRAKE, MODE_SERVO, POS_STOP_F, VEL_STOP_F, MotorCmd
from .truth import Truth

# Width of the band below the no-load speed over which driving torque fades to zero
# (leg-plant's VELOCITY_LIMIT_BAND).
VELOCITY_LIMIT_BAND = 1.0
AMBIENT_TEMPERATURE = 30.0
TEMPERATURE_RISE_PER_TAU_SQ = 0.02
THERMAL_TIME_CONSTANT = 120.0

IDLE = MotorCmd()
BRAKE = MotorCmd(mode=MODE_BRAKE)


def motor_law(cmd: MotorCmd, q: float, dq: float, brake_damping: float) -> float:
    """tau = tau_ff + Kp (q_des - q) + Kd (dq_des - dq); the PosStopF / VelStopF markers switch
    their term off; mode 0x00 and unknown modes brake (tau = -brake_damping dq)."""
    if cmd.mode != MODE_SERVO:
        return -brake_damping * dq
    position = 0.0 if abs(cmd.q) >= POS_STOP_F else cmd.kp * (cmd.q - q)
    velocity = 0.0 if abs(cmd.dq) >= VEL_STOP_F else cmd.kd * (cmd.dq - dq)
    return cmd.tau + position + velocity


def _compile_law(cmd: MotorCmd) -> tuple[float, float, float, float, float] | None:
    """`motor_law` with its branches taken once per command: (tau_ff, Kp, q_des, Kd, dq_des)
    with a switched-off term's gain zero, or None for the brake."""
    if cmd.mode != MODE_SERVO:
        return None
    kp, q_des = (0.0, 0.0) if abs(cmd.q) >= POS_STOP_F else (cmd.kp, cmd.q)
    kd, dq_des = (0.0, 0.0) if abs(cmd.dq) >= VEL_STOP_F else (cmd.kd, cmd.dq)
    return cmd.tau, kp, q_des, kd, dq_des


def limit_torque(tau: float, dq: float, torque_limit: float, velocity_limit: float) -> float:
    """Peak-torque clamp; torque that would drive the joint faster fades to zero over the last
    VELOCITY_LIMIT_BAND rad/s below the no-load speed (braking stays available)."""
    tau = min(max(tau, -torque_limit), torque_limit)
    if tau * dq > 0.0:
        headroom = min(max((velocity_limit - abs(dq)) / VELOCITY_LIMIT_BAND, 0.0), 1.0)
        return tau * headroom
    return tau


def round_half_away(x: float) -> float:
    """Rounds like Rust's f64::round (ties away from zero), unlike Python's round."""
    return math.copysign(math.floor(abs(x) + 0.5), x)


@dataclass
class Sensors:
    q: tuple[float, float, float]
    dq: tuple[float, float, float]
    tau_est: tuple[float, float, float]
    temperature: tuple[int, int, int]


class LegSim:
    """One leg at rest at `q0`; `seed` drives the velocity noise."""

    def __init__(
        self,
        truth: Truth,
        leg: str = "FR",
        q0: tuple[float, float, float] = (0.0, 0.0, 0.0),
        seed: int = 0,
        friction_model: str = "frictionloss",
        implicit_damping: bool = False,
    ) -> None:
        if not all(math.isfinite(v) for v in q0):
            raise ValueError(f"initial joint position {tuple(q0)} is not finite")
        if friction_model == "smooth" and truth.coulomb_smoothing is None and any(truth.coulomb):
            raise ValueError("friction model 'smooth' needs `coulomb_smoothing` in the truth file")
        self.truth = truth
        self.friction_model = friction_model
        self.leg_model = leg_model.build(truth, leg, friction_model, implicit_damping)
        self.model = self.leg_model.model
        self.data = mujoco.MjData(self.model)
        self.data.qpos[:] = q0
        mujoco.mj_forward(self.model, self.data)
        self.lower = [float(v) for v in self.leg_model.lower]
        self.upper = [float(v) for v in self.leg_model.upper]
        self.applied = [0.0, 0.0, 0.0]
        self.temperature = [AMBIENT_TEMPERATURE] * 3
        self.time = 0.0
        self.rng = np.random.default_rng(seed)
        self._dt = self.model.opt.timestep
        self.measured = self._measure()

    def step(self, commands: list[MotorCmd] | tuple[MotorCmd, ...], period: float) -> None:
        """Advances by `period` seconds under the three joint commands (hip, thigh, calf)."""
        if not (math.isfinite(period) and period > 0.0):
            return
        t = self.truth
        substeps = max(1, math.ceil(period / t.integrator_dt - 1e-9))
        h = period / substeps
        if h != self._dt:
            self.model.opt.timestep = h
            self._dt = h
        m, d = self.model, self.data
        smooth = self.friction_model == "smooth" and any(t.coulomb)
        laws = [_compile_law(c) for c in commands[:3]]
        b, tau_max, v_max = t.brake_damping, t.torque_limit, t.velocity_limit
        stops = t.limits_enabled
        for _ in range(substeps):
            q = d.qpos.tolist()
            dq = d.qvel.tolist()
            motor = [0.0, 0.0, 0.0]
            extra = [0.0, 0.0, 0.0]
            for i in range(3):
                law = laws[i]
                if law is None:
                    tau = -b * dq[i]
                else:
                    ff, kp, q_des, kd, dq_des = law
                    tau = ff + kp * (q_des - q[i]) + kd * (dq_des - dq[i])
                    if not math.isfinite(tau):
                        # A driver fed NaN or infinite set points refuses to servo: brake.
                        tau = -b * dq[i]
                motor[i] = limit_torque(tau, dq[i], tau_max, v_max)
                if stops:
                    extra[i] = self._hard_stop(i, q[i], dq[i])
                if smooth:
                    extra[i] -= t.coulomb[i] * math.tanh(dq[i] / t.coulomb_smoothing)
            d.ctrl[:] = motor
            d.qfrc_applied[:] = extra
            mujoco.mj_step(m, d)
            self.applied = motor
        self.time += period
        self._heat(period)
        self.measured = self._measure()

    def _hard_stop(self, i: int, q: float, dq: float) -> float:
        """Penalty spring-damper beyond a joint limit; the damper acts only while moving in."""
        t = self.truth
        if q < self.lower[i]:
            return t.limits_stiffness * (self.lower[i] - q) - t.limits_damping * min(dq, 0.0)
        if q > self.upper[i]:
            return t.limits_stiffness * (self.upper[i] - q) - t.limits_damping * max(dq, 0.0)
        return 0.0

    def _heat(self, period: float) -> None:
        blend = 1.0 - math.exp(-period / THERMAL_TIME_CONSTANT)
        for i in range(3):
            target = AMBIENT_TEMPERATURE + TEMPERATURE_RISE_PER_TAU_SQ * self.applied[i] ** 2
            self.temperature[i] += blend * (target - self.temperature[i])

    def _measure(self) -> Sensors:
        t = self.truth
        res = t.encoder_resolution
        q = [float(v) for v in self.data.qpos]
        if res > 0.0:
            q = [round_half_away(v / res) * res for v in q]
        # Always draw, so the noise sequence does not depend on the configured level.
        noise = self.rng.standard_normal(3)
        dq = [float(v) + t.velocity_noise_std * float(n) for v, n in zip(self.data.qvel, noise)]
        tau_est = [math.trunc(v * 256.0) / 256.0 for v in self.applied]
        temp = [int(min(max(round_half_away(v), -128), 127)) for v in self.temperature]
        return Sensors(tuple(q), tuple(dq), tuple(tau_est), tuple(temp))

    def sensors(self) -> Sensors:
        return self.measured

    def true_state(self) -> tuple[np.ndarray, np.ndarray]:
        return self.data.qpos.copy(), self.data.qvel.copy()
