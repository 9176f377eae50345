"""The motor law, the actuator limits, the hard stops and the sensors of the simulated leg."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from conftest import TRUTH

from a1sim import truth as truth_file
from a1sim.codec import MODE_BRAKE, POS_STOP_F, VEL_STOP_F, MotorCmd
from a1sim.leg import BRAKE, LegSim, _compile_law, leg_seed, limit_torque, motor_law


def truth(urdf, **changes):
    return dataclasses.replace(truth_file.load(TRUTH), urdf=urdf, **changes)


def quiet(urdf, **changes):
    """The truth without sensor noise (velocity and torque; the velocity lag stays)."""
    return truth(urdf, **changes).without_noise()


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
    t = quiet(urdf)
    sim = LegSim(t, "FR", (0.0, 0.8, -1.5))
    free = LegSim(t, "FR", (0.0, 0.8, -1.5))
    for _ in range(20):
        sim.step([MotorCmd(), MotorCmd(), MotorCmd(tau=3.0)], 0.001)
        free.step([MotorCmd()] * 3, 0.001)
    assert sim.true_state()[1][2] > free.true_state()[1][2] + 1.0
    assert sim.sensors().tau_est[2] == 3.0


def test_pd_command_holds_the_leg_at_the_set_point(urdf):
    sim = LegSim(quiet(urdf), "FR", (0.0, 0.8, -1.5))
    target = (0.1, 0.6, -1.2)
    cmd = [MotorCmd(q=q, dq=0.0, kp=60.0, kd=2.0) for q in target]
    for _ in range(2000):
        sim.step(cmd, 0.001)
    q, dq = sim.true_state()
    # The steady-state error is gravity / Kp: well under 0.05 rad at Kp 60.
    assert np.abs(q - target).max() < 0.05
    assert np.abs(dq).max() < 1e-3


def test_an_out_of_range_torque_is_limited_to_the_peak(urdf):
    sim = LegSim(quiet(urdf), "FR", (0.0, 0.8, -1.5))
    sim.step([MotorCmd(tau=-100.0), MotorCmd(), MotorCmd()], 0.001)
    assert sim.applied[0] == -33.5
    assert sim.sensors().tau_est[0] == -33.5


def test_nan_set_point_brakes(urdf):
    t = quiet(urdf)
    nan = LegSim(t, "FR", (0.0, 0.8, -1.5))
    brake = LegSim(t, "FR", (0.0, 0.8, -1.5))
    for _ in range(50):
        nan.step([MotorCmd(q=math.nan, kp=10.0)] + [MotorCmd()] * 2, 0.001)
        brake.step([BRAKE] + [MotorCmd()] * 2, 0.001)
    assert nan.applied[0] != 0.0
    assert nan.applied == brake.applied
    np.testing.assert_array_equal(nan.true_state()[0], brake.true_state()[0])


def test_brake_mode_damps_the_fall(urdf):
    t = quiet(urdf)
    braked = LegSim(t, "FR", (0.0, 0.8, -1.5))
    free = LegSim(t, "FR", (0.0, 0.8, -1.5))
    for _ in range(100):
        braked.step([MotorCmd(mode=MODE_BRAKE)] * 3, 0.001)
        free.step([MotorCmd()] * 3, 0.001)
    assert abs(braked.true_state()[1][1]) < abs(free.true_state()[1][1])


def test_hard_stop_holds_the_joint_near_its_limit(urdf):
    t = quiet(urdf)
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


def open_loop(k):
    """Pure torque (Kp = Kd = 0): the leg falls from the standing pose and swings."""
    s = k * 0.001
    return [MotorCmd(tau=0.3 * math.sin(2.7 * s)), MotorCmd(tau=0.2 * math.sin(2.3 * s + 0.3)),
            MotorCmd(tau=0.04 * math.sin(1.9 * s))]


def sensed_run(t, seed, n=500):
    """n periods of 1 ms of the open-loop torques: (sensors, true q, true dq, applied torque)
    after each."""
    sim = LegSim(t, "FR", (0.0, 0.8, -1.5), seed=seed)
    out = []
    for k in range(n):
        sim.step(open_loop(k), 0.001)
        q, dq = sim.true_state()
        out.append((sim.sensors(), q, dq, np.array(sim.applied)))
    return out


def test_sensors_quantize_q_add_seeded_noise_and_truncate_tau_to_the_wire(urdf):
    t = truth(urdf, velocity_lag=0.0)
    assert t.velocity_noise_std > 0 and t.torque_noise_std > 0
    a, b, c = sensed_run(t, 5), sensed_run(t, 5), sensed_run(t, 6)
    assert [x[0] for x in a] == [x[0] for x in b], "same seed, same run"
    np.testing.assert_array_equal(a[-1][2], c[-1][2], "the noise does not touch the physics")
    assert a[-1][0].dq != c[-1][0].dq and a[-1][0].tau_est != c[-1][0].tau_est, "the noise depends on the seed"
    res = t.encoder_resolution
    velocity_noise, torque_noise = [], []
    for s, q, dq, applied in a:
        steps = np.array(s.q) / res
        np.testing.assert_allclose(steps, np.round(steps), rtol=0, atol=1e-6)
        assert np.abs(np.array(s.q) - q).max() <= res / 2 + 1e-12
        wire = np.array(s.tau_est) * 256.0
        np.testing.assert_array_equal(wire, np.trunc(wire))
        velocity_noise.extend(np.array(s.dq) - dq)
        torque_noise.extend(np.array(s.tau_est) - applied)
    # 1500 samples each: the sample std is within 4 % of the true one at 2 sigma; the
    # truncation to 1/256 N m adds a negligible (1/256)^2 / 3 to the torque's variance.
    for what, noise, expected in (("velocity", velocity_noise, t.velocity_noise_std),
                                  ("torque", torque_noise, t.torque_noise_std)):
        std = np.std(noise)
        assert abs(std - expected) < 0.1 * expected, f"{what} noise std {std}"
        assert abs(np.mean(noise)) < 0.1 * expected, f"{what} noise mean {np.mean(noise)}"


def test_without_noise_the_sensors_report_the_lagged_velocity_and_the_truncated_torque(urdf):
    t = quiet(urdf)
    lag = t.velocity_lag
    assert lag > 0
    run = sensed_run(t, 1)
    blend = 1.0 - math.exp(-0.001 / lag)
    expected = np.zeros(3)  # at rest, as the leg starts
    largest_gap = 0.0
    for s, _, dq, applied in run:
        expected += blend * (dq - expected)
        assert np.abs(np.array(s.dq) - expected).max() < 1e-12, (s.dq, expected)
        largest_gap = max(largest_gap, np.abs(np.array(s.dq) - dq).max())
        assert s.tau_est == tuple(math.trunc(x * 256.0) / 256.0 for x in applied)
    assert largest_gap > 1e-3, f"the lag shows: {largest_gap}"
    # Without the lag the sensor reports the joint velocity itself (the same update with a
    # blend of 1: to round-off).
    for s, _, dq, _ in sensed_run(dataclasses.replace(t, velocity_lag=0.0), 1, 50):
        np.testing.assert_allclose(s.dq, dq, rtol=0, atol=1e-12)


def test_the_noise_sequence_does_not_depend_on_the_levels(urdf):
    """Per leg and measurement (one at construction, one per step) 6 draws from the leg's
    stream: 3 scale the velocity noise, then 3 the torque noise, whatever the levels."""
    base = truth(urdf, velocity_lag=0.0)
    seed, n = 7, 20
    draws = np.random.default_rng(leg_seed(seed, "FR")).standard_normal(6 * (n + 1)).reshape(n + 1, 6)
    runs = {}
    for v_std, t_std in ((0.0, 0.0), (0.1, 0.0), (0.0, 0.1), (0.3, 0.2)):
        t = dataclasses.replace(base, velocity_noise_std=v_std, torque_noise_std=t_std)
        runs[v_std, t_std] = run = sensed_run(t, seed, n)
        for k, (s, _, dq, applied) in enumerate(run):
            np.testing.assert_allclose(s.dq, dq + v_std * draws[k + 1, :3], rtol=0, atol=1e-12)
            tau = applied + t_std * draws[k + 1, 3:]
            np.testing.assert_array_equal(s.tau_est, np.trunc(tau * 256.0) / 256.0)
    # The levels do not touch the physics.
    ideal = runs[0.0, 0.0]
    for run in runs.values():
        for (_, q, dq, applied), (_, q0, dq0, applied0) in zip(run, ideal):
            np.testing.assert_array_equal(q, q0)
            np.testing.assert_array_equal(dq, dq0)
            np.testing.assert_array_equal(applied, applied0)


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
    t = quiet(urdf)
    fast = LegSim(t, "FR", (0.0, 0.8, -1.5))
    slow = LegSim(t, "FR", (0.0, 0.8, -1.5), fast=False)
    a, b = run(fast, tracking_commands, 1000), run(slow, tracking_commands, 1000)
    assert fast.fast_periods == 1000 and slow.slow_periods == 1000
    assert np.abs(a - b).max() < 1e-10
    assert fast.applied == pytest.approx(slow.applied, abs=1e-9)


def test_near_a_stop_the_period_is_run_substep_by_substep(urdf):
    t = quiet(urdf)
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
    t = truth(urdf, velocity_lag=0.0)
    robot = LegSim(t, ("FR", "FL", "RR", "RL"), (0.0, 0.8, -1.5), seed=9)
    fr = LegSim(t, "FR", (0.0, 0.8, -1.5), seed=9)
    for sim in (robot, fr):
        sim.step([BRAKE] * sim.n_joints, 0.001)
    noise = np.array(robot.sensors().dq) - robot.true_state()[1]
    assert robot.sensors().dq[:3] == fr.sensors().dq
    assert robot.sensors().tau_est[:3] == fr.sensors().tau_est
    assert len({tuple(noise[3 * i : 3 * i + 3]) for i in range(4)}) == 4
    tau_noise = np.array(robot.sensors().tau_est) - np.array(robot.applied)
    assert len({tuple(tau_noise[3 * i : 3 * i + 3]) for i in range(4)}) == 4


def test_legs_are_simulated_in_leg_order_each_once(urdf):
    sim = LegSim(truth(urdf), ["RL", "FR", "RL"], (0.0, 0.8, -1.5))
    assert sim.legs == ("FR", "RL") and sim.n_joints == 6
    assert sim.leg_model.joint_names[3:] == ("RL_hip_joint", "RL_thigh_joint", "RL_calf_joint")
    with pytest.raises(ValueError, match="3 motor commands for 6"):
        sim.step([MotorCmd()] * 3, 0.001)
