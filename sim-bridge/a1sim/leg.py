"""The simulated leg: MuJoCo rigid-body physics under mock-motor's motor law and sensors.

Mirrors crates/leg-plant (Plant::step): a period is split into ceil(period / dt) equal
substeps; at the start of every substep the motor law, the actuator limits and the hard
stops are evaluated from the current state and held over the substep (the driver's fast
inner loop); then MuJoCo takes one step. Sensors are taken at the end of the period.

Two ways to run a period, with the same result up to round-off:
- fast: the servo law is MuJoCo's affine actuator (force = tau_ff + Kp q_des + Kd dq_des
  - Kp q - Kd dq, clamped to the peak torque), so MuJoCo evaluates it at every substep and
  the period is one call. Valid while no joint is near a hard stop or near the speed where
  the driving torque starts to fade: checked before and after the period with margins that
  cover what the largest possible acceleration can do within it; otherwise the period is
  undone and run the slow way.
- slow: the law, the speed fade, the hard stops and the smooth dry friction in Python at
  every substep, the actuator fed the resulting torque.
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

# Periods of velocity noise drawn at once.
NOISE_BLOCK = 1000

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
        fast: bool = True,
    ) -> None:
        if not all(math.isfinite(v) for v in q0):
            raise ValueError(f"initial joint position {tuple(q0)} is not finite")
        if friction_model == "smooth" and truth.coulomb_smoothing is None and any(truth.coulomb):
            raise ValueError("friction model 'smooth' needs `coulomb_smoothing` in the truth file")
        self.truth = truth
        self.friction_model = friction_model
        self.fast = fast
        self.leg_model = leg_model.build(truth, leg, friction_model, implicit_damping)
        self.model = self.leg_model.model
        self.data = mujoco.MjData(self.model)
        self.data.qpos[:] = q0
        mujoco.mj_forward(self.model, self.data)
        self.lower = [float(v) for v in self.leg_model.lower]
        self.upper = [float(v) for v in self.leg_model.upper]
        self.applied = [0.0, 0.0, 0.0]
        self.temperature = [AMBIENT_TEMPERATURE] * 3
        self._blend_for = math.nan
        self.time = 0.0
        self.rng = np.random.default_rng(seed)
        self._noise_block: list[float] = []
        self._noise_next = 0
        self._dt = self.model.opt.timestep
        self._a_max = self._acceleration_bound()
        self._margins_for = math.nan
        self.fast_periods = 0
        self.slow_periods = 0
        self.measured = self._measure()

    def _acceleration_bound(self) -> float:
        """An upper bound of |ddq| anywhere: (peak torque + gravity, Coriolis and friction
        at top speed) over half the smallest mass-matrix eigenvalue found on a grid of thigh
        and calf angles (the mass matrix does not depend on the hip angle)."""
        m = self.model
        d = mujoco.MjData(m)
        mass = np.zeros((3, 3))
        smallest = math.inf
        for thigh in np.linspace(-math.pi, math.pi, 13):
            for calf in np.linspace(-math.pi, math.pi, 13):
                d.qpos[:] = (0.0, thigh, calf)
                mujoco.mj_forward(m, d)
                mujoco.mj_fullM(m, d, mass)
                smallest = min(smallest, float(np.linalg.eigvalsh(mass)[0]))
        t = self.truth
        other = 10.0 + max(t.coulomb) + max(t.viscous) * t.velocity_limit
        return (t.torque_limit + other) / (0.5 * smallest)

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
        if self.fast and not smooth and self._fast_period(laws, substeps, period):
            self.fast_periods += 1
        else:
            self.slow_periods += 1
            self._slow_period(laws, substeps)
        self.time += period
        self._heat(period)
        self.measured = self._measure()

    def _far_from_stops_and_speed_fade(self, period: float) -> bool:
        """Within one period from here no joint can reach a hard stop or the speed at which
        the driving torque starts to fade (the fast period's law would then be wrong)."""
        if self._margins_for != period:
            fade = self.truth.velocity_limit - VELOCITY_LIMIT_BAND
            # Over a period a joint's speed can rise by at most a_max * period / 2 above the
            # larger of its start and end speeds; its position moves at most fade * period.
            top_speed = fade - self._a_max * period / 2
            margin = fade * period + self._a_max * period**2 / 8
            if self.truth.limits_enabled:
                self._box = [(lo + margin, hi - margin) for lo, hi in zip(self.lower, self.upper)]
            else:
                self._box = [(-math.inf, math.inf)] * 3
            self._top_speed = top_speed
            self._margins_for = period
        top = self._top_speed
        for dq in self.data.qvel.tolist():
            if not -top < dq < top:
                return False
        for q, (lo, hi) in zip(self.data.qpos.tolist(), self._box):
            if not lo < q < hi:
                return False
        return True

    def _fast_period(self, laws, substeps: int, period: float) -> bool:
        m, d = self.model, self.data
        if not self._far_from_stops_and_speed_fade(period):
            return False
        saved = (d.time, d.qpos.copy(), d.qvel.copy(), d.qacc_warmstart.copy())
        b = self.truth.brake_damping
        for i, law in enumerate(laws):
            if law is not None:
                ff, kp, q_des, kd, dq_des = law
                ctrl = ff + kp * q_des + kd * dq_des
            if law is None or not math.isfinite(ctrl):
                ctrl, kp, kd = 0.0, 0.0, b  # the brake, as for non-finite set points
            d.ctrl[i] = ctrl
            m.actuator_biasprm[i, :3] = (0.0, -kp, -kd)
        d.qfrc_applied[:] = 0.0
        mujoco.mj_step(m, d, substeps)
        if not self._far_from_stops_and_speed_fade(period):
            d.time = saved[0]
            d.qpos[:], d.qvel[:], d.qacc_warmstart[:] = saved[1], saved[2], saved[3]
            return False
        # The force MuJoCo applied during the last substep, after its clamp.
        self.applied = d.actuator_force.tolist()
        return True

    def _slow_period(self, laws, substeps: int) -> None:
        m, d = self.model, self.data
        t = self.truth
        smooth = self.friction_model == "smooth" and any(t.coulomb)
        b, tau_max, v_max = t.brake_damping, t.torque_limit, t.velocity_limit
        stops = t.limits_enabled
        m.actuator_biasprm[:, :3] = 0.0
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

    def _hard_stop(self, i: int, q: float, dq: float) -> float:
        """Penalty spring-damper beyond a joint limit; the damper acts only while moving in."""
        t = self.truth
        if q < self.lower[i]:
            return t.limits_stiffness * (self.lower[i] - q) - t.limits_damping * min(dq, 0.0)
        if q > self.upper[i]:
            return t.limits_stiffness * (self.upper[i] - q) - t.limits_damping * max(dq, 0.0)
        return 0.0

    def _heat(self, period: float) -> None:
        if self._blend_for != period:
            self._blend = 1.0 - math.exp(-period / THERMAL_TIME_CONSTANT)
            self._blend_for = period
        blend = self._blend
        for i in range(3):
            target = AMBIENT_TEMPERATURE + TEMPERATURE_RISE_PER_TAU_SQ * self.applied[i] ** 2
            self.temperature[i] += blend * (target - self.temperature[i])

    def _noise(self) -> list[float]:
        """Three standard normal draws; drawn in blocks (the same sequence, fewer calls)."""
        if self._noise_next + 3 > len(self._noise_block):
            self._noise_block = self.rng.standard_normal(3 * NOISE_BLOCK).tolist()
            self._noise_next = 0
        k = self._noise_next
        self._noise_next = k + 3
        return self._noise_block[k : k + 3]

    def _measure(self) -> Sensors:
        t = self.truth
        res = t.encoder_resolution
        q = self.data.qpos.tolist()
        if res > 0.0:
            q = [round_half_away(v / res) * res for v in q]
        # Always draw, so the noise sequence does not depend on the configured level.
        noise = self._noise()
        std = t.velocity_noise_std
        dq = [v + std * n for v, n in zip(self.data.qvel.tolist(), noise)]
        tau_est = [math.trunc(v * 256.0) / 256.0 for v in self.applied]
        temp = [int(min(max(round_half_away(v), -128), 127)) for v in self.temperature]
        return Sensors(tuple(q), tuple(dq), tuple(tau_est), tuple(temp))

    def sensors(self) -> Sensors:
        return self.measured

    def true_state(self) -> tuple[np.ndarray, np.ndarray]:
        return self.data.qpos.copy(), self.data.qvel.copy()
