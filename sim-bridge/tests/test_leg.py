"""The motor law, the actuator limits, the hard stops and the sensors of the simulated leg."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from conftest import TRUTH

from a1sim import truth as truth_file
from a1sim.codec import MODE_BRAKE, POS_STOP_F, VEL_STOP_F, MotorCmd
from a1sim.leg import BRAKE, LegSim, _compile_law, limit_torque, motor_law


def truth(urdf, **changes):
    return dataclasses.replace(truth_file.load(TRUTH), urdf=urdf, **changes)


def test_stop_markers_switch_their_terms_off():
    pd = MotorCmd(q=1.0, dq=2.0, kp=10.0, kd=3.0, tau=0.5)
    assert motor_law(pd, 0.0, 0.0, 1.0) == 0.5 + 10.0 + 6.0
    assert motor_law(dataclasses.replace(pd, q=POS_STOP_F), 0.0, 0.0, 1.0) == 0.5 + 6.0
    assert motor_law(dataclasses.replace(pd, dq=-VEL_STOP_F), 0.0, 0.0, 1.0) == 0.5 + 10.0
    assert motor_law(MotorCmd(), 0.3, 4.0, 1.0) == 0.0


def test_brake_and_unknown_modes_damp():
    assert motor_law(BRAKE, 0.1, 2.0, 1.5) == -3.0
    assert motor_law(MotorCmd(mode=0x07, tau=5.0), 0.1, -2.0, 1.5) == 3.0


def test_compiled_law_equals_the_law():
    rng = np.random.default_rng(3)
    for _ in range(200):
        cmd = MotorCmd(
            mode=int(rng.choice([0x0A, 0x00])),
            q=float(rng.choice([POS_STOP_F, rng.uniform(-2, 2)])),
            dq=float(rng.choice([VEL_STOP_F, rng.uniform(-5, 5)])),
            tau=float(rng.uniform(-5, 5)), kp=float(rng.uniform(0, 50)), kd=float(rng.uniform(0, 3)),
        )
        q, dq = rng.uniform(-2, 2), rng.uniform(-5, 5)
        law = _compile_law(cmd)
        expected = motor_law(cmd, q, dq, 1.0)
        got = -1.0 * dq if law is None else law[0] + law[1] * (law[2] - q) + law[3] * (law[4] - dq)
        assert got == pytest.approx(expected, abs=1e-12)


def test_torque_is_clamped_and_cannot_drive_past_the_speed_limit():
    assert limit_torque(100.0, 0.0, 33.5, 21.0) == 33.5
    assert limit_torque(-100.0, 0.0, 33.5, 21.0) == -33.5
    assert limit_torque(10.0, 21.0, 33.5, 21.0) == 0.0
    assert limit_torque(10.0, 20.5, 33.5, 21.0) == 5.0
    assert limit_torque(-10.0, 25.0, 33.5, 21.0) == -10.0


def test_torque_step_accelerates_the_joint_in_its_direction(urdf):
    t = truth(urdf, velocity_noise_std=0.0)
    sim = LegSim(t, "FR", (0.0, 0.8, -1.5))
    free = LegSim(t, "FR", (0.0, 0.8, -1.5))
    for _ in range(20):
        sim.step([MotorCmd(), MotorCmd(), MotorCmd(tau=3.0)], 0.001)
        free.step([MotorCmd()] * 3, 0.001)
    assert sim.true_state()[1][2] > free.true_state()[1][2] + 1.0
    assert sim.sensors().tau_est[2] == 3.0


def test_pd_command_holds_the_leg_at_the_set_point(urdf):
    sim = LegSim(truth(urdf, velocity_noise_std=0.0), "FR", (0.0, 0.8, -1.5))
    target = (0.1, 0.6, -1.2)
    cmd = [MotorCmd(q=q, dq=0.0, kp=60.0, kd=2.0) for q in target]
    for _ in range(2000):
        sim.step(cmd, 0.001)
    q, dq = sim.true_state()
    # The steady-state error is gravity / Kp: well under 0.05 rad at Kp 60.
    assert np.abs(q - target).max() < 0.05
    assert np.abs(dq).max() < 1e-3


def test_an_out_of_range_torque_is_limited_to_the_peak(urdf):
    sim = LegSim(truth(urdf), "FR", (0.0, 0.8, -1.5))
    sim.step([MotorCmd(tau=-100.0), MotorCmd(), MotorCmd()], 0.001)
    assert sim.applied[0] == -33.5
    assert sim.sensors().tau_est[0] == -33.5


def test_nan_set_point_brakes(urdf):
    t = truth(urdf, velocity_noise_std=0.0)
    nan = LegSim(t, "FR", (0.0, 0.8, -1.5))
    brake = LegSim(t, "FR", (0.0, 0.8, -1.5))
    for _ in range(50):
        nan.step([MotorCmd(q=math.nan, kp=10.0)] + [MotorCmd()] * 2, 0.001)
        brake.step([BRAKE] + [MotorCmd()] * 2, 0.001)
    assert nan.applied[0] != 0.0
    assert nan.applied == brake.applied
    np.testing.assert_array_equal(nan.true_state()[0], brake.true_state()[0])


def test_brake_mode_damps_the_fall(urdf):
    t = truth(urdf, velocity_noise_std=0.0)
    braked = LegSim(t, "FR", (0.0, 0.8, -1.5))
    free = LegSim(t, "FR", (0.0, 0.8, -1.5))
    for _ in range(100):
        braked.step([MotorCmd(mode=MODE_BRAKE)] * 3, 0.001)
        free.step([MotorCmd()] * 3, 0.001)
    assert abs(braked.true_state()[1][1]) < abs(free.true_state()[1][1])


def test_hard_stop_holds_the_joint_near_its_limit(urdf):
    t = truth(urdf, velocity_noise_std=0.0)
    sim = LegSim(t, "FR", (0.0, 0.8, -1.5))
    # Push the calf into its upper stop (-0.916 rad) with 5 N m.
    for _ in range(1000):
        sim.step([MotorCmd(), MotorCmd(), MotorCmd(tau=5.0)], 0.001)
    upper = sim.leg_model.upper[2]
    q = sim.true_state()[0][2]
    # Equilibrium penetration about tau / stiffness = 5 / 2000 rad (plus gravity).
    assert upper < q < upper + 0.01
    off = LegSim(t.without_limits(), "FR", (0.0, 0.8, -1.5))
    for _ in range(1000):
        off.step([MotorCmd(), MotorCmd(), MotorCmd(tau=5.0)], 0.001)
    assert off.true_state()[0][2] > upper + 0.5


def test_sensors_quantize_q_and_add_seeded_noise(urdf):
    t = truth(urdf)
    a = LegSim(t, "FR", (0.0, 0.8, -1.5), seed=5)
    b = LegSim(t, "FR", (0.0, 0.8, -1.5), seed=5)
    c = LegSim(t, "FR", (0.0, 0.8, -1.5), seed=6)
    for sim in (a, b, c):
        sim.step([MotorCmd()] * 3, 0.001)
    assert a.sensors() == b.sensors()
    assert a.sensors().dq != c.sensors().dq
    res = t.encoder_resolution
    for v in a.sensors().q:
        assert abs(v / res - round(v / res)) < 1e-6
    true_q, true_dq = a.true_state()
    assert np.abs(np.array(a.sensors().q) - true_q).max() <= res / 2 + 1e-12
    noise = np.array(a.sensors().dq) - true_dq
    assert 0 < np.abs(noise).max() < 6 * t.velocity_noise_std


def test_substeps_follow_the_truth_dt(urdf):
    sim = LegSim(truth(urdf, integrator_dt=0.0003), "FR", (0.0, 0.8, -1.5))
    sim.step([MotorCmd()] * 3, 0.001)
    # ceil(1 / 0.3) = 4 equal substeps of 0.25 ms.
    assert sim.model.opt.timestep == pytest.approx(0.00025)
    assert sim.time == pytest.approx(0.001)


def run(sim, commands, n):
    out = []
    for k in range(n):
        sim.step(commands(k), 0.001)
        out.append(sim.true_state()[0])
    return np.array(out)


def tracking_commands(k):
    t = k * 0.001
    return [MotorCmd(q=0.2 * math.sin(3 * t), dq=0.6 * math.cos(3 * t), kp=40.0, kd=1.5),
            MotorCmd(q=0.8 + 0.4 * math.sin(2 * t), dq=0.0, kp=40.0, kd=1.5, tau=0.3),
            MotorCmd(mode=MODE_BRAKE) if 300 < k < 400 else MotorCmd(q=-1.5, dq=0.0, kp=20.0, kd=1.0)]


def test_fast_periods_equal_the_substep_law_to_round_off(urdf):
    t = truth(urdf, velocity_noise_std=0.0)
    fast = LegSim(t, "FR", (0.0, 0.8, -1.5))
    slow = LegSim(t, "FR", (0.0, 0.8, -1.5), fast=False)
    a, b = run(fast, tracking_commands, 1000), run(slow, tracking_commands, 1000)
    assert fast.fast_periods == 1000 and slow.slow_periods == 1000
    assert np.abs(a - b).max() < 1e-10
    assert fast.applied == pytest.approx(slow.applied, abs=1e-9)


def test_near_a_stop_the_period_is_run_substep_by_substep(urdf):
    t = truth(urdf, velocity_noise_std=0.0)
    fast = LegSim(t, "FR", (0.0, 0.8, -1.5))
    slow = LegSim(t, "FR", (0.0, 0.8, -1.5), fast=False)

    def into_stop(k):
        return [MotorCmd(), MotorCmd(), MotorCmd(tau=5.0)]

    a, b = run(fast, into_stop, 500), run(slow, into_stop, 500)
    # The calf reached its stop: those periods fell back to the slow way, and the result is
    # the substep law's.
    assert fast.slow_periods > 100 and fast.fast_periods > 0
    assert np.abs(a - b).max() < 1e-10


def four_leg_commands(k):
    """A different program per leg, each taking another way through a period: FR servoed
    (fast), FL pushed into its calf stop (slow), RR braking then servoed, RL tracking with
    a torque offset."""
    t = k * 0.001
    return [
        MotorCmd(tau=0.3 * math.sin(2.7 * t)), MotorCmd(q=0.8 + 0.4 * math.sin(2 * t), kp=40.0, kd=1.5),
        MotorCmd(q=-1.5, kp=20.0, kd=1.0),
        MotorCmd(), MotorCmd(), MotorCmd(tau=5.0),
        *([BRAKE] * 3 if 300 < k < 600 else [MotorCmd(q=0.1, kp=30.0, kd=1.0)] * 3),
        MotorCmd(q=0.2 * math.sin(3 * t), dq=0.6 * math.cos(3 * t), kp=40.0, kd=1.5), MotorCmd(tau=-0.5),
        MotorCmd(q=-1.2, kp=60.0, kd=2.0),
    ]


@pytest.mark.parametrize(
    "changes, friction_model, tolerance",
    [({"viscous": (0.05,) * 3, "coulomb": (0.0,) * 3}, "frictionloss", 0.0),
     ({}, "smooth", 0.0),
     ({}, "frictionloss", 1e-9)],
    ids=["no-dry-friction", "smooth-friction", "frictionloss"],
)
def test_each_of_four_legs_is_the_leg_simulated_alone(urdf, changes, friction_model, tolerance):
    """The four legs share one MuJoCo model but are separate trees on the welded trunk, and
    each leg chooses the fast or the slow way from its own state: every leg's state and
    sensors (noise included, its own stream) equal those of that leg simulated alone, bit for
    bit. MuJoCo's frictionloss constraints are solved together, to the solver's tolerance
    (measured 5e-13 rad), hence the bound of that case."""
    t = truth(urdf, **changes)
    legs = ("FR", "FL", "RR", "RL")
    robot = LegSim(t, legs, (0.0, 0.8, -1.5), seed=4, friction_model=friction_model)
    alone = [LegSim(t, leg, (0.0, 0.8, -1.5), seed=4, friction_model=friction_model) for leg in legs]
    mixed = 0
    for k in range(1000):
        cmds = four_leg_commands(k)
        before = [s.fast_periods for s in alone]
        robot.step(cmds, 0.001)
        for i, sim in enumerate(alone):
            sim.step(cmds[3 * i : 3 * i + 3], 0.001)
        went_fast = [s.fast_periods > b for s, b in zip(alone, before)]
        mixed += any(went_fast) and not all(went_fast)
        q, dq = robot.true_state()
        s = robot.sensors()
        for i, sim in enumerate(alone):
            lq, ldq = sim.true_state()
            assert np.abs(q[3 * i : 3 * i + 3] - lq).max() <= tolerance, (k, legs[i])
            assert np.abs(dq[3 * i : 3 * i + 3] - ldq).max() <= tolerance, (k, legs[i])
            if tolerance == 0.0:
                one = sim.sensors()
                assert (s.q[3 * i : 3 * i + 3], s.dq[3 * i : 3 * i + 3], s.tau_est[3 * i : 3 * i + 3],
                        s.temperature[3 * i : 3 * i + 3]) == (one.q, one.dq, one.tau_est, one.temperature)
    # Periods did mix fast and slow legs (fast ones stepped by MuJoCo's affine law beside
    # slow ones stepped from Python), and every leg moved.
    if friction_model != "smooth":
        assert mixed > 100
    moved = np.abs(robot.true_state()[0] - np.tile((0.0, 0.8, -1.5), 4)).reshape(4, 3).max(axis=1)
    assert moved.min() > 0.1, moved


def test_legs_have_their_own_noise_streams_and_fr_keeps_the_robot_seed(urdf):
    t = truth(urdf)
    robot = LegSim(t, ("FR", "FL", "RR", "RL"), (0.0, 0.8, -1.5), seed=9)
    fr = LegSim(t, "FR", (0.0, 0.8, -1.5), seed=9)
    for sim in (robot, fr):
        sim.step([BRAKE] * sim.n_joints, 0.001)
    noise = np.array(robot.sensors().dq) - robot.true_state()[1]
    assert robot.sensors().dq[:3] == fr.sensors().dq
    assert len({tuple(noise[3 * i : 3 * i + 3]) for i in range(4)}) == 4


def test_legs_are_simulated_in_leg_order_each_once(urdf):
    sim = LegSim(truth(urdf), ["RL", "FR", "RL"], (0.0, 0.8, -1.5))
    assert sim.legs == ("FR", "RL") and sim.n_joints == 6
    assert sim.leg_model.joint_names[3:] == ("RL_hip_joint", "RL_thigh_joint", "RL_calf_joint")
    with pytest.raises(ValueError, match="3 motor commands for 6"):
        sim.step([MotorCmd()] * 3, 0.001)
