"""MuJoCo's leg against Pinocchio for the same URDF: an engine-independent sanity check.

Both load the same file; Pinocchio's model is the full fixed-base robot reduced to one leg by
locking the other nine joints, MuJoCo's is sim-bridge's reduced URDF. Agreement to 1e-12 of
the mass matrix and bias forces says the model (fusion of the foot, inertia frames, joint
axes, gravity) is the same robot; the trajectory check says sim-bridge steps it with the same
semi-implicit Euler scheme as mock-motor's plant. The four-leg model is checked against
Pinocchio's full fixed-base robot (nothing locked) and against the one-leg models.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pinocchio as pin
import pytest
from conftest import TRUTH

from a1sim import truth as truth_file
from a1sim.codec import MotorCmd
from a1sim.leg import LegSim
from a1sim.model import JOINTS, LEGS, build


def pinocchio_leg(urdf, leg):
    full = pin.buildModelFromUrdf(str(urdf))
    keep = {f"{leg}_{j}_joint" for j in JOINTS}
    lock = [full.getJointId(n) for n in full.names[1:] if n not in keep]
    reduced = pin.buildReducedModel(full, lock, pin.neutral(full))
    assert [reduced.names[i] for i in range(1, reduced.njoints)] == [f"{leg}_{j}_joint" for j in JOINTS]
    return reduced, reduced.createData()


def truth_for(urdf, **changes):
    t = truth_file.load(TRUTH)
    return dataclasses.replace(t, urdf=urdf, **changes)


def random_states(rng, lower, upper, n=20):
    for _ in range(n):
        yield rng.uniform(lower, upper), rng.uniform(-15.0, 15.0, 3)


@pytest.mark.parametrize("leg", LEGS)
def test_mass_matrix_and_bias_forces_match_pinocchio(urdf, leg):
    truth = truth_for(urdf)
    lm = build(truth, leg)
    m, d = lm.model, mujoco.MjData(lm.model)
    pm, pd = pinocchio_leg(urdf, leg)
    np.testing.assert_allclose(lm.lower, pm.lowerPositionLimit, atol=1e-12)
    np.testing.assert_allclose(lm.upper, pm.upperPositionLimit, atol=1e-12)
    arm = np.diag(truth.armature)
    rng = np.random.default_rng(7)
    for q, dq in random_states(rng, lm.lower, lm.upper):
        d.qpos[:], d.qvel[:] = q, dq
        mujoco.mj_forward(m, d)
        mass = np.zeros((3, 3))
        mujoco.mj_fullM(m, d, mass)
        ref_mass = pin.crba(pm, pd, q)
        ref_mass = np.triu(ref_mass) + np.triu(ref_mass, 1).T
        np.testing.assert_allclose(mass - arm, ref_mass, rtol=0, atol=1e-12)
        np.testing.assert_allclose(d.qfrc_bias, pin.nonLinearEffects(pm, pd, q, dq), rtol=0, atol=1e-12)
        # Viscous friction shows as a passive force, explicitly -b dq.
        np.testing.assert_allclose(d.qfrc_passive, -np.array(truth.viscous) * dq, rtol=0, atol=1e-12)


def open_loop_torque(t):
    """Swings every joint by about a radian from the hanging pose without spinning it: the
    leg is light (at most about 0.8 N m of gravity torque holds it), so the torques are
    small and below the leg's pendulum frequencies."""
    return np.array([0.3 * np.sin(2.7 * t), 0.2 * np.sin(2.3 * t + 0.3), 0.04 * np.sin(1.9 * t)])


def reference_trajectory(urdf, leg, truth, q0, period, n_periods, smoothing=None):
    """Semi-implicit Euler on Pinocchio's dynamics plus armature, viscous and tanh dry friction."""
    pm, pd = pinocchio_leg(urdf, leg)
    arm = np.diag(truth.armature)
    visc, coul = np.array(truth.viscous), np.array(truth.coulomb)
    substeps = int(np.ceil(period / truth.integrator_dt - 1e-9))
    h = period / substeps
    q, dq = np.array(q0, dtype=float), np.zeros(3)
    out = []
    for k in range(n_periods):
        tau = open_loop_torque(k * period)
        for _ in range(substeps):
            friction = -visc * dq
            if smoothing is not None:
                friction = friction - coul * np.tanh(dq / smoothing)
            upper = pin.crba(pm, pd, q)  # Pinocchio fills the upper triangle
            mass = np.triu(upper) + np.triu(upper, 1).T + arm
            ddq = np.linalg.solve(mass, tau + friction - pin.nonLinearEffects(pm, pd, q, dq))
            dq = dq + h * ddq
            q = q + h * dq
        out.append(q.copy())
    return np.array(out)


def simulated_trajectory(sim, period, n_periods):
    out = []
    for k in range(n_periods):
        tau = open_loop_torque(k * period)
        sim.step([MotorCmd(tau=float(x)) for x in tau], period)
        out.append(sim.true_state()[0])
    return np.array(out)


# Where the FR leg hangs at rest with the joint limits off (the calf is straight).
Q0 = (0.6689, -0.0434, 0.0788)


def test_open_loop_trajectory_matches_pinocchio_euler_over_2s(urdf):
    truth = truth_for(urdf, velocity_noise_std=0.0).without_friction().without_limits()
    period, n = 0.001, 2000
    sim = LegSim(truth, "FR", Q0)
    got = simulated_trajectory(sim, period, n)
    ref = reference_trajectory(urdf, "FR", truth, Q0, period, n)
    # The swing is large, so agreement is not trivial; velocities stay below the motor's
    # speed limit, which the reference does not model.
    assert np.ptp(got, axis=0).min() > 0.5
    # Same scheme, same step, same dynamics to 1e-15: only rounding differs (measured 3e-15).
    assert np.abs(got - ref).max() < 1e-11


def test_smooth_friction_model_matches_pinocchio_with_tanh_friction(urdf):
    base = truth_file.load(TRUTH)
    smoothing = base.coulomb_smoothing or 0.01
    truth = truth_for(urdf, velocity_noise_std=0.0, coulomb_smoothing=smoothing).without_limits()
    period, n = 0.001, 1000
    sim = LegSim(truth, "FR", Q0, friction_model="smooth")
    got = simulated_trajectory(sim, period, n)
    ref = reference_trajectory(urdf, "FR", truth, Q0, period, n, smoothing=smoothing)
    # Dry friction (0.2 N m) holds the calf against its 0.04 N m; the hip still swings.
    swing = np.ptp(got, axis=0)
    assert swing[0] > 0.05 and swing[2] < 0.01
    assert np.abs(got - ref).max() < 1e-11


def test_implicit_damping_differs_from_explicit_by_the_derived_amount(urdf):
    """MuJoCo's default Euler solves (M + h D) a = f: the explicit acceleration changed by
    -M^-1 h D a, i.e. relative h D / M_ii <= 0.25e-3 * 0.05 / 0.01 = 1.25e-3 (armature alone
    bounds M_ii from below). Integrated, q moves by that fraction of its own excursion at
    most: |q_implicit - q_explicit| <= 1.25e-3 * max |q - q0| (+ margin 2x)."""
    truth = truth_for(urdf, velocity_noise_std=0.0, viscous=(0.05, 0.05, 0.05)).without_limits()
    period, n = 0.001, 1000
    explicit = simulated_trajectory(LegSim(truth, "FR", Q0), period, n)
    implicit = simulated_trajectory(LegSim(truth, "FR", Q0, implicit_damping=True), period, n)
    diff = np.abs(implicit - explicit).max()
    excursion = np.abs(explicit - np.array(Q0)).max()
    h = truth.integrator_dt
    assert diff > 1e-9  # the flag does change the scheme
    assert diff <= 2 * h * 0.05 / min(truth.armature) * excursion


def test_four_leg_model_is_pinocchios_fixed_base_robot_and_the_one_leg_models_side_by_side(urdf):
    """One model of all four legs on the welded trunk: its mass matrix and bias forces equal
    Pinocchio's for the full fixed-base robot (12 joints, nothing locked) to 1e-12, the mass
    matrix is block diagonal (no leg's motion loads another through the fixed trunk), and
    each leg's block and forces are the one-leg model's bit for bit (the rear legs mirrored
    as the URDF has them)."""
    truth = truth_for(urdf)
    robot = build(truth, LEGS)
    m, d = robot.model, mujoco.MjData(robot.model)
    assert m.nv == 12 and robot.joint_names == tuple(f"{leg}_{j}_joint" for leg in LEGS for j in JOINTS)
    full = pin.buildModelFromUrdf(str(urdf))
    assert sorted(full.names[1:]) == sorted(robot.joint_names)
    # Pinocchio numbers the legs its own way: its index of each of our joints.
    at = np.array([full.joints[full.getJointId(n)].idx_v for n in robot.joint_names])
    pd = full.createData()
    singles = [build(truth, leg) for leg in LEGS]
    single_data = [mujoco.MjData(s.model) for s in singles]
    arm = np.diag(np.tile(truth.armature, 4))
    rng = np.random.default_rng(11)
    mass = np.zeros((12, 12))
    for _ in range(10):
        q, dq = rng.uniform(robot.lower, robot.upper), rng.uniform(-15.0, 15.0, 12)
        d.qpos[:], d.qvel[:] = q, dq
        mujoco.mj_forward(m, d)
        mujoco.mj_fullM(m, d, mass)
        pq, pdq = np.zeros(12), np.zeros(12)
        pq[at], pdq[at] = q, dq
        ref = pin.crba(full, pd, pq)
        ref = (np.triu(ref) + np.triu(ref, 1).T)[np.ix_(at, at)]
        np.testing.assert_allclose(mass - arm, ref, rtol=0, atol=1e-12)
        bias = pin.nonLinearEffects(full, pd, pq, pdq)[at]
        np.testing.assert_allclose(d.qfrc_bias, bias, rtol=0, atol=1e-12)
        for k, (s, sd) in enumerate(zip(singles, single_data)):
            leg = slice(3 * k, 3 * k + 3)
            sd.qpos[:], sd.qvel[:] = q[leg], dq[leg]
            mujoco.mj_forward(s.model, sd)
            block = np.zeros((3, 3))
            mujoco.mj_fullM(s.model, sd, block)
            np.testing.assert_array_equal(mass[leg, leg], block)
            np.testing.assert_array_equal(d.qfrc_bias[leg], sd.qfrc_bias)
            np.testing.assert_array_equal(robot.lower[leg], s.lower)
            np.testing.assert_array_equal(robot.upper[leg], s.upper)
            others = np.delete(mass[leg], np.arange(3 * k, 3 * k + 3), axis=1)
            assert not others.any()
