"""The simulated legs: MuJoCo rigid-body physics under mock-motor's motor law and sensors.

Mirrors crates/leg-plant (Plant::step, one plant per simulated leg in EmulatedRobot): a
period is split into ceil(period / dt) equal substeps; at the start of every substep the
motor law, the actuator limits and the hard stops are evaluated from the current state and
held over the substep (the driver's fast inner loop); then MuJoCo takes one step. Sensors
are taken at the end of the period: q rounded to the encoder resolution; dq the motor's own
estimate, the joint velocity through a first-order lag plus Gaussian noise; tauEst the
applied torque plus Gaussian noise, truncated to the wire's 1/256 N m.

Any set of legs runs in one MuJoCo model (model.py): the legs hang from the welded trunk as
separate kinematic trees, so MuJoCo computes each leg's dynamics with exactly the operations
of the one-leg model. Every leg has its own motor law, sensors and noise stream.

Two ways to run a leg's period, with the same result up to round-off:
- fast: the servo law is MuJoCo's affine actuator (force = tau_ff + Kp q_des + Kd dq_des
  - Kp q - Kd dq, clamped to the peak torque), so MuJoCo evaluates it at every substep.
  Valid while none of the leg's joints is near a hard stop or near the speed where the
  driving torque starts to fade: checked before and after the period with margins that
  cover what the largest possible acceleration can do within it; otherwise the period is
  undone and the leg run the slow way.
- slow: the law, the speed fade, the hard stops and the smooth dry friction in Python at
  every substep, the actuator fed the resulting torque.
When every leg runs fast the period is one MuJoCo call; otherwise it is stepped substep by
substep, the slow legs' torques set from Python, the fast legs' still MuJoCo's affine law.
The choice is made per leg from that leg's state alone, so each leg takes the way (and gets
the result) it would get simulated on its own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from collections.abc import Iterable, Sequence

from . import model as leg_model
from .codec import MODE_BRAKE, MODE_SERVO, POS_STOP_F, VEL_STOP_F, MotorCmd
from .truth import Truth

# Width of the band below the no-load speed over which driving torque fades to zero
# (leg-plant's VELOCITY_LIMIT_BAND).
VELOCITY_LIMIT_BAND = 1.0
AMBIENT_TEMPERATURE = 30.0
TEMPERATURE_RISE_PER_TAU_SQ = 0.02
THERMAL_TIME_CONSTANT = 120.0

# Normal draws per leg and measurement: 3 for the velocity, then 3 for the torque.
NOISE_PER_MEASUREMENT = 6
# Measurements' worth of sensor noise drawn at once.
NOISE_BLOCK = 1000
# mock-motor's leg_seed: FR keeps the robot's seed, every other leg its own stream.
_SEED_STRIDE = 0x9E37_79B9_7F4A_7C15
_U64 = (1 << 64) - 1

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


def leg_seed(seed: int, leg: str) -> int:
    """The seed of `leg`'s sensor noise (leg-plant's leg_seed): the robot's seed for FR, so
    a one-leg FR robot keeps the noise it always had, and a different stream for each other
    leg, so legs at rest do not report the same noise."""
    return seed ^ ((leg_model.LEGS.index(leg) * _SEED_STRIDE) & _U64)


@dataclass
class Sensors:
    """What the robot reports for the simulated joints: 3 per leg, in leg order."""

    q: tuple[float, ...]
    dq: tuple[float, ...]
    tau_est: tuple[float, ...]
    temperature: tuple[int, ...]


class RobotSim:
    """The legs `legs` (one leg's name or several; simulated in leg order FR, FL, RR, RL),
    each at rest at `q0` (hip, thigh, calf, as mock-motor starts every leg); `seed` drives
    the sensor noise (leg_seed per leg).

    Joint k is leg legs[k // 3]'s joint k % 3: commands, sensors, `applied` and the true
    state are all laid out that way (for one leg, simply hip, thigh, calf)."""

    def __init__(
        self,
        truth: Truth,
        legs: str | Iterable[str] = "FR",
        q0: tuple[float, float, float] = (0.0, 0.0, 0.0),
        seed: int = 0,
        friction_model: str = "frictionloss",
        implicit_damping: bool = False,
        fast: bool = True,
    ) -> None:
        if len(q0) != 3 or not all(math.isfinite(v) for v in q0):
            raise ValueError(f"initial joint position {tuple(q0)} is not three finite numbers")
        if friction_model == "smooth" and truth.coulomb_smoothing is None and any(truth.coulomb):
            raise ValueError("friction model 'smooth' needs `coulomb_smoothing` in the truth file")
        self.truth = truth
        self.friction_model = friction_model
        self.fast = fast
        self.leg_model = leg_model.build(truth, legs, friction_model, implicit_damping)
        self.legs = self.leg_model.legs
        self.n_joints = 3 * len(self.legs)
        # Where each leg's three joints start in the joint order.
        self.first_joint = {leg: 3 * k for k, leg in enumerate(self.legs)}
        self.model = self.leg_model.model
        self.data = mujoco.MjData(self.model)
        self.data.qpos[:] = tuple(q0) * len(self.legs)
        mujoco.mj_forward(self.model, self.data)
        self.lower = [float(v) for v in self.leg_model.lower]
        self.upper = [float(v) for v in self.leg_model.upper]
        self.applied = [0.0] * self.n_joints
        self.temperature = [AMBIENT_TEMPERATURE] * self.n_joints
        self._blend_for = math.nan
        self.time = 0.0
        self.rngs = [np.random.default_rng(leg_seed(seed, leg)) for leg in self.legs]
        self._noise_blocks: list[list[float]] = [[] for _ in self.legs]
        self._noise_next = [0] * len(self.legs)
        # The motors' lagged velocity estimates, before noise: at rest, as the legs start.
        self.lagged_dq = [0.0] * self.n_joints
        self._lag_blend_for = math.nan
        self._dt = self.model.opt.timestep
        self._a_max = self._acceleration_bounds()
        self._margins_for = math.nan
        # Periods run as one MuJoCo call (every leg fast) and substep by substep (any leg slow).
        self.fast_periods = 0
        self.slow_periods = 0
        self.measured = self._measure(0.0)

    def _acceleration_bounds(self) -> list[float]:
        """Per leg, an upper bound of |ddq| anywhere: (peak torque + gravity, Coriolis and
        friction at top speed) over half the smallest eigenvalue of the leg's mass matrix
        found on a grid of thigh and calf angles (it does not depend on the hip angle, nor
        on another leg: the legs' blocks of the mass matrix are separate)."""
        m = self.model
        d = mujoco.MjData(m)
        n = self.n_joints
        mass = np.zeros((n, n))
        smallest = [math.inf] * len(self.legs)
        for thigh in np.linspace(-math.pi, math.pi, 13):
            for calf in np.linspace(-math.pi, math.pi, 13):
                d.qpos[:] = (0.0, thigh, calf) * len(self.legs)
                mujoco.mj_forward(m, d)
                mujoco.mj_fullM(m, d, mass)
                for k in range(len(self.legs)):
                    block = mass[3 * k : 3 * k + 3, 3 * k : 3 * k + 3]
                    smallest[k] = min(smallest[k], float(np.linalg.eigvalsh(block)[0]))
        t = self.truth
        other = 10.0 + max(t.coulomb) + max(t.viscous) * t.velocity_limit
        return [(t.torque_limit + other) / (0.5 * s) for s in smallest]

    def step(self, commands: Sequence[MotorCmd], period: float) -> None:
        """Advances by `period` seconds under the joint commands: 3 per leg (hip, thigh,
        calf), the legs in the order of `legs`."""
        if not (math.isfinite(period) and period > 0.0):
            return
        if len(commands) < self.n_joints:
            raise ValueError(f"{len(commands)} motor commands for {self.n_joints} simulated joints")
        t = self.truth
        substeps = max(1, math.ceil(period / t.integrator_dt - 1e-9))
        h = period / substeps
        if h != self._dt:
            self.model.opt.timestep = h
            self._dt = h
        smooth = self.friction_model == "smooth" and any(t.coulomb)
        laws = [_compile_law(c) for c in commands[: self.n_joints]]
        if self.fast and not smooth:
            fast = self._clear_of_stops_and_speed_fade(period)
        else:
            fast = [False] * len(self.legs)
        d = self.data
        while True:
            saved = (d.time, d.qpos.copy(), d.qvel.copy(), d.qacc_warmstart.copy()) if any(fast) else None
            self._run_period(laws, fast, substeps)
            if saved is None:
                break
            after = self._clear_of_stops_and_speed_fade(period)
            if all(a or not f for f, a in zip(fast, after)):
                break
            # A fast leg came near a stop or the fade within the period: undo the period,
            # that leg goes the slow way (the others' trajectories do not depend on it).
            d.time = saved[0]
            d.qpos[:], d.qvel[:], d.qacc_warmstart[:] = saved[1], saved[2], saved[3]
            fast = [f and a for f, a in zip(fast, after)]
        if all(fast):
            self.fast_periods += 1
        else:
            self.slow_periods += 1
        self.time += period
        self._heat(period)
        self.measured = self._measure(period)

    def _clear_of_stops_and_speed_fade(self, period: float) -> list[bool]:
        """Per leg: within one period from here none of its joints can reach a hard stop or
        the speed at which the driving torque starts to fade (the fast way's law would then
        be wrong)."""
        if self._margins_for != period:
            fade = self.truth.velocity_limit - VELOCITY_LIMIT_BAND
            self._top_speed = []
            self._box = []
            for i in range(self.n_joints):
                a_max = self._a_max[i // 3]
                # Over a period a joint's speed can rise by at most a_max * period / 2 above
                # the larger of its start and end speeds; its position moves at most
                # fade * period.
                self._top_speed.append(fade - a_max * period / 2)
                margin = fade * period + a_max * period**2 / 8
                if self.truth.limits_enabled:
                    self._box.append((self.lower[i] + margin, self.upper[i] - margin))
                else:
                    self._box.append((-math.inf, math.inf))
            self._margins_for = period
        top, box = self._top_speed, self._box
        dq = self.data.qvel.tolist()
        q = self.data.qpos.tolist()
        clear = []
        for k in range(len(self.legs)):
            ok = True
            for i in range(3 * k, 3 * k + 3):
                if not (-top[i] < dq[i] < top[i] and box[i][0] < q[i] < box[i][1]):
                    ok = False
                    break
            clear.append(ok)
        return clear

    def _run_period(self, laws, fast: list[bool], substeps: int) -> None:
        """One period: the fast legs' law as MuJoCo's affine actuator, the slow legs' torques
        from Python at every substep; one MuJoCo call when no leg is slow."""
        m, d = self.model, self.data
        t = self.truth
        b = t.brake_damping
        n = self.n_joints
        ctrl = [0.0] * n
        slow = []
        for i, law in enumerate(laws):
            if not fast[i // 3]:
                slow.append(i)
                m.actuator_biasprm[i, :3] = 0.0
                continue
            if law is not None:
                ff, kp, q_des, kd, dq_des = law
                c = ff + kp * q_des + kd * dq_des
            if law is None or not math.isfinite(c):
                c, kp, kd = 0.0, 0.0, b  # the brake, as for non-finite set points
            ctrl[i] = c
            m.actuator_biasprm[i, :3] = (0.0, -kp, -kd)
        d.qfrc_applied[:] = 0.0
        if not slow:
            d.ctrl[:] = ctrl
            mujoco.mj_step(m, d, substeps)
            # The force MuJoCo applied during the last substep, after its clamp.
            self.applied = d.actuator_force.tolist()
            return
        smooth = self.friction_model == "smooth" and any(t.coulomb)
        tau_max, v_max = t.torque_limit, t.velocity_limit
        stops = t.limits_enabled
        extra = [0.0] * n
        for _ in range(substeps):
            q = d.qpos.tolist()
            dq = d.qvel.tolist()
            for i in slow:
                law = laws[i]
                if law is None:
                    tau = -b * dq[i]
                else:
                    ff, kp, q_des, kd, dq_des = law
                    tau = ff + kp * (q_des - q[i]) + kd * (dq_des - dq[i])
                    if not math.isfinite(tau):
                        # A driver fed NaN or infinite set points refuses to servo: brake.
                        tau = -b * dq[i]
                ctrl[i] = limit_torque(tau, dq[i], tau_max, v_max)
                e = self._hard_stop(i, q[i], dq[i]) if stops else 0.0
                if smooth:
                    e -= t.coulomb[i % 3] * math.tanh(dq[i] / t.coulomb_smoothing)
                extra[i] = e
            d.ctrl[:] = ctrl
            d.qfrc_applied[:] = extra
            mujoco.mj_step(m, d)
        force = d.actuator_force.tolist()
        # Slow joints: the torque fed to the last substep; fast ones: MuJoCo's force there.
        self.applied = [ctrl[i] if not fast[i // 3] else force[i] for i in range(n)]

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
        for i in range(self.n_joints):
            target = AMBIENT_TEMPERATURE + TEMPERATURE_RISE_PER_TAU_SQ * self.applied[i] ** 2
            self.temperature[i] += blend * (target - self.temperature[i])

    def _noise(self, k: int) -> list[float]:
        """One measurement's standard normal draws from leg k's stream: 3 for the velocity,
        then 3 for the torque; drawn in blocks (the same sequence, fewer calls)."""
        n = NOISE_PER_MEASUREMENT
        if self._noise_next[k] + n > len(self._noise_blocks[k]):
            self._noise_blocks[k] = self.rngs[k].standard_normal(n * NOISE_BLOCK).tolist()
            self._noise_next[k] = 0
        i = self._noise_next[k]
        self._noise_next[k] = i + n
        return self._noise_blocks[k][i : i + n]

    def _measure(self, period: float) -> Sensors:
        """Samples the sensors at the end of a step of `period` seconds (0: at construction)."""
        t = self.truth
        res = t.encoder_resolution
        q = self.data.qpos.tolist()
        if res > 0.0:
            q = [round_half_away(v / res) * res for v in q]
        if self._lag_blend_for != period:
            lag = t.velocity_lag
            self._lag_blend = 1.0 - math.exp(-period / lag) if lag > 0.0 else 1.0
            self._lag_blend_for = period
        blend = self._lag_blend
        lagged = self.lagged_dq
        for i, v in enumerate(self.data.qvel.tolist()):
            # No lag: the velocity itself (a + 1 * (v - a) need not round to v).
            lagged[i] = v if blend == 1.0 else lagged[i] + blend * (v - lagged[i])
        # Always draw, velocity noise then torque noise, so the noise sequence does not
        # depend on the configured levels.
        v_std, t_std = t.velocity_noise_std, t.torque_noise_std
        dq, tau_est = [], []
        for k in range(len(self.legs)):
            noise = self._noise(k)
            for j in range(3):
                i = 3 * k + j
                dq.append(lagged[i] + v_std * noise[j])
                tau_est.append(math.trunc((self.applied[i] + t_std * noise[3 + j]) * 256.0) / 256.0)
        temp = [int(min(max(round_half_away(v), -128), 127)) for v in self.temperature]
        return Sensors(tuple(q), tuple(dq), tuple(tau_est), tuple(temp))

    def sensors(self) -> Sensors:
        return self.measured

    def true_state(self) -> tuple[np.ndarray, np.ndarray]:
        return self.data.qpos.copy(), self.data.qvel.copy()


# The name callers simulating one leg use: LegSim(truth, "FR", q0) is a one-leg RobotSim.
LegSim = RobotSim
