"""sim-bridge against mock-motor: the same commands over UDP, in lockstep, to both emulators.

Both read the same truth file (friction 0, hard stops off, ideal sensors: no velocity or
torque noise, no velocity lag, encoder resolution 0 so q leaves the robot unquantized) and
integrate with the same semi-implicit Euler substeps, evaluating the same motor law at every
substep. Only the rigid-body algorithms differ (MuJoCo's CRB/RNE against leg-dynamics'), and
those agree to round-off.

Bound. The physics: a per-substep relative discrepancy of a few 1e-16 in the acceleration
(|ddq| < 200 rad/s^2) changes dq by < 1e-16 rad/s per 0.25 ms substep; over 8000 substeps
that is < 1e-12 rad/s in dq and < 2e-12 rad in q, growing at most by e^(lambda T) with the
leg's (small) divergence rate over T = 2 s; the same scheme against Pinocchio measures 6e-15
rad (test_dynamics_vs_pinocchio). PHYSICS_BOUND = 1e-9 rad leaves three orders for that
growth. The wire: q and dq travel as f32, so each side's value is the f64 one rounded to the
nearest f32 (error <= half a unit in the last place). Two f64 values within PHYSICS_BOUND
therefore arrive within PHYSICS_BOUND + one f32 spacing at their magnitude (1.2e-7 rad near
1 rad): that is the asserted bound, sample by sample, for 2000 periods.

Four legs (mock-motor --legs all against sim-bridge --legs all, a different sequence per leg):
the same bound, leg by leg. mock-motor runs a plant per leg; sim-bridge runs the four legs as
separate trees of one MuJoCo model, each computed with the one-leg model's operations (its
mass-matrix block and forces bit for bit, test_dynamics_vs_pinocchio; its trajectory that of
the leg simulated alone, test_leg), so each leg's discrepancy is the one-leg case's.

Measured: the f32 q, dq and tauEst of the two emulators are identical at every sample of every
sequence, one leg or four. The armature test shows the bound can fail: a 1 % armature change
in sim-bridge alone exceeds it.
"""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import SIM_BRIDGE, workspace_binary, write_truth

from a1sim import codec
from a1sim.codec import LowCmd, MotorCmd

PHYSICS_BOUND = 1e-9
PERIODS = 2000  # 2 s at 1 ms
REPLY_TIMEOUT = 10.0


def mock_motor_binary() -> Path:
    return workspace_binary("mock-motor", "MOCK_MOTOR_BIN")


class Emulator:
    """A lockstep emulator process on a free loopback port, announced on its output."""

    def __init__(self, argv: list[str], announce: str, stream: str, cwd: Path | None = None):
        self.proc = subprocess.Popen(argv, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        pipe = self.proc.stdout if stream == "stdout" else self.proc.stderr
        line = pipe.readline()
        if announce not in line:
            self.proc.kill()
            out, err = self.proc.communicate(timeout=10)
            raise AssertionError(f"{argv[0]} did not start: {line!r} {out} {err}")
        self.port = int(line.strip().rsplit(":", 1)[1].split()[0].rstrip(")"))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(REPLY_TIMEOUT)

    def exchange(self, datagram: bytes) -> codec.LowState:
        self.sock.sendto(datagram, ("127.0.0.1", self.port))
        data, _ = self.sock.recvfrom(2048)
        return codec.decode_low_state(data)

    def stop(self) -> int:
        self.sock.close()
        self.proc.send_signal(signal.SIGTERM)
        return self.proc.wait(timeout=30)


def open_loop(k: int) -> list[MotorCmd]:
    """Pure torque (Kp = Kd = 0): the leg falls from the standing pose and swings."""
    t = k * 0.001
    tau = (0.3 * np.sin(2.7 * t), 0.2 * np.sin(2.3 * t + 0.3), 0.04 * np.sin(1.9 * t))
    return [MotorCmd(tau=float(x)) for x in tau]


def servo(k: int) -> list[MotorCmd]:
    """The full servo law: moving set points, Kp, Kd and feed-forward."""
    t = k * 0.001
    q_des = (0.2 * np.sin(3.0 * t), 0.8 + 0.4 * np.sin(2.0 * t), -1.5 + 0.3 * np.cos(4.0 * t))
    dq_des = (0.6 * np.cos(3.0 * t), 0.8 * np.cos(2.0 * t), -1.2 * np.sin(4.0 * t))
    return [MotorCmd(q=float(q_des[j]), dq=float(dq_des[j]), kp=40.0, kd=1.5, tau=0.5 if j == 1 else 0.0)
            for j in range(3)]


def f32_spacing(x: np.ndarray) -> np.ndarray:
    return np.spacing(np.abs(x).astype(np.float32)).astype(np.float64)


def run_both(tmp_path: Path, sequence, sim_armature: float | None = None, effects: bool = False,
             sim_args: tuple[str, ...] = (), legs: str = "FR") -> tuple[dict, dict, dict, dict]:
    """Runs both emulators on the same commands; `sim_armature` gives sim-bridge a different
    armature (to show the comparison can fail); `effects` keeps friction and hard stops on.
    `legs` ("FR" or "all") is both emulators' --legs; `sequence(k)` gives the records of
    motor slots 0, 1, ... (3 per simulated leg), and the traces hold those slots."""
    truth = write_truth(tmp_path, friction=effects, limits=effects, noise=False, lag=False,
                        encoder_resolution=0.0)
    sim_truth = truth
    if sim_armature is not None:
        sim_truth = tmp_path / "sim-truth.toml"
        a = sim_armature
        sim_truth.write_text(truth.read_text().replace("armature = [0.01, 0.01, 0.01]", f"armature = [{a}, {a}, {a}]"))
        assert sim_truth.read_text() != truth.read_text()
    mm_stats, sim_stats = tmp_path / "mock-motor.json", tmp_path / "sim.json"
    mock = Emulator(
        [str(mock_motor_binary()), "--listen", "127.0.0.1:0", "--robot", "a1", "--clock", "lockstep",
         "--legs", legs, "--truth", str(truth), "--stats-json", str(mm_stats)],
        "serving", "stderr",
    )
    try:
        sim = Emulator(
            [sys.executable, "-m", "a1sim", "--listen", "127.0.0.1:0", "--robot", "a1", "--clock", "lockstep",
             "--legs", legs, "--truth", str(sim_truth), "--stats-json", str(sim_stats), *sim_args],
            "listening on", "stdout", cwd=SIM_BRIDGE,
        )
    except BaseException:
        mock.stop()
        raise
    traces = {"mock": {"q": [], "dq": [], "tau": []}, "sim": {"q": [], "dq": [], "tau": []}}
    try:
        for k in range(PERIODS):
            cmd = LowCmd()
            records = sequence(k)
            n = len(records)
            cmd.motors[0:n] = records
            raw = codec.encode_low_cmd(cmd)
            for name, emu in (("mock", mock), ("sim", sim)):
                st = emu.exchange(raw)
                traces[name]["q"].append([m.q for m in st.motors[:n]])
                traces[name]["dq"].append([m.dq for m in st.motors[:n]])
                traces[name]["tau"].append([m.tau_est for m in st.motors[:n]])
    finally:
        rc_mock, rc_sim = mock.stop(), sim.stop()
    assert (rc_mock, rc_sim) == (0, 0)
    mock_trace = {k: np.array(v) for k, v in traces["mock"].items()}
    sim_trace = {k: np.array(v) for k, v in traces["sim"].items()}
    return mock_trace, sim_trace, json.loads(mm_stats.read_text()), json.loads(sim_stats.read_text())


def excess_over_bound(mock: np.ndarray, sim: np.ndarray) -> np.ndarray:
    bound = PHYSICS_BOUND + f32_spacing(np.maximum(np.abs(mock), np.abs(sim)))
    return np.abs(mock - sim) - bound


def assert_within_the_bound(mock: dict, sim: dict) -> None:
    """q and dq within PHYSICS_BOUND + one f32 spacing and tauEst as below, at every sample
    of every traced joint (a column per motor slot), each leg on its own."""
    legs = ("FR", "FL", "RR", "RL")
    for key in ("q", "dq"):
        bound = PHYSICS_BOUND + f32_spacing(np.maximum(np.abs(mock[key]), np.abs(sim[key])))
        excess = excess_over_bound(mock[key], sim[key])
        worst = np.unravel_index(np.argmax(excess), excess.shape)
        assert excess.max() <= 0, (
            f"{key} differs by {abs(mock[key] - sim[key])[worst]:.3e} at period {worst[0]}, "
            f"leg {legs[worst[1] // 3]} joint {worst[1] % 3} (bound {bound[worst]:.3e})"
        )
    # tauEst is the applied torque truncated to 1/256 N m: equal unless a truncation boundary
    # falls between two applied torques that differ by round-off.
    for leg in range(mock["tau"].shape[1] // 3):
        joints = slice(3 * leg, 3 * leg + 3)
        assert np.abs(mock["tau"][:, joints] - sim["tau"][:, joints]).max() <= 1 / 256, legs[leg]
        assert np.mean(mock["tau"][:, joints] != sim["tau"][:, joints]) < 0.01, legs[leg]


def assert_counted(mm_stats: dict, sim_stats: dict) -> None:
    for stats in (mm_stats, sim_stats):
        assert stats["commands_received"] == PERIODS and stats["states_sent"] == PERIODS
        assert stats["malformed"]["total"] == 0
        assert stats["time_simulated_s"] == pytest.approx(PERIODS * 0.001)


@pytest.mark.parametrize("sequence", [open_loop, servo], ids=["open-loop-torque", "servo-law"])
def test_trajectories_agree_with_mock_motor(tmp_path, sequence):
    mock, sim, mm_stats, sim_stats = run_both(tmp_path, sequence)
    # The motion is large, so agreement is not trivial.
    assert np.ptp(sim["q"], axis=0).min() > 0.2
    assert_within_the_bound(mock, sim)
    assert_counted(mm_stats, sim_stats)


def four_legs(k: int) -> list[MotorCmd]:
    """A different program per leg (12 records, FR FL RR RL): FR open-loop torque, FL the
    servo law, RR open-loop torque of other frequencies and signs, RL the servo law about
    other set points with other gains."""
    t = k * 0.001
    rr = (-0.25 * np.sin(3.1 * t + 0.5), -0.15 * np.sin(1.7 * t), 0.05 * np.sin(2.9 * t + 1.0))
    q_des = (-0.15 * np.sin(2.5 * t), 1.0 + 0.3 * np.sin(3.0 * t), -1.3 - 0.3 * np.sin(2.2 * t))
    dq_des = (-0.375 * np.cos(2.5 * t), 0.9 * np.cos(3.0 * t), -0.66 * np.cos(2.2 * t))
    rl = [MotorCmd(q=float(q_des[j]), dq=float(dq_des[j]), kp=25.0, kd=1.0, tau=-0.3 if j == 2 else 0.0)
          for j in range(3)]
    return [*open_loop(k), *servo(k), *(MotorCmd(tau=float(x)) for x in rr), *rl]


def test_four_legs_agree_with_mock_motor_leg_by_leg(tmp_path):
    """mock-motor --legs all (four plants) against sim-bridge --legs all (four trees of one
    MuJoCo model), a different command sequence per leg: every leg within the one-leg bound.
    The bound carries over leg by leg: each of mock-motor's legs is its own plant, and each
    of sim-bridge's legs is computed with the one-leg model's very operations (its block of
    the mass matrix and its forces are bit for bit the one-leg model's,
    test_dynamics_vs_pinocchio; its state is the leg simulated alone, test_leg). The rear
    legs are mirrored in both as the URDF has them; a leg-order or mirroring mistake on
    either side would move a leg by far more than the bound."""
    mock, sim, mm_stats, sim_stats = run_both(tmp_path, four_legs, legs="all")
    assert sim["q"].shape == (PERIODS, 12)
    # Every joint of every leg moves a lot, and the legs move differently.
    assert np.ptp(sim["q"], axis=0).min() > 0.2
    per_leg = sim["q"].reshape(PERIODS, 4, 3)
    for a in range(4):
        for b in range(a + 1, 4):
            assert np.abs(per_leg[:, a] - per_leg[:, b]).max() > 0.1, (a, b)
    assert_within_the_bound(mock, sim)
    assert_counted(mm_stats, sim_stats)


def test_the_bound_catches_a_one_percent_armature_difference(tmp_path):
    mock, sim, _, _ = run_both(tmp_path, open_loop, sim_armature=0.0101)
    assert excess_over_bound(mock["q"], sim["q"]).max() > 0


def into_the_stops(k: int) -> list[MotorCmd]:
    """The hip pushed against its upper stop, the calf swung into its upper stop, the thigh
    servoed: exercises the hard stops and dry friction."""
    t = k * 0.001
    return [MotorCmd(tau=0.3 * np.sin(2.7 * t)),
            MotorCmd(q=0.8 + 0.5 * np.sin(2.0 * t), dq=0.0, kp=30.0, kd=1.0),
            MotorCmd(tau=3.0 * np.sin(1.5 * t))]


@pytest.mark.parametrize("sequence", [servo, into_the_stops], ids=["servo-law", "into-the-stops"])
def test_with_friction_and_hard_stops_the_smooth_friction_model_agrees_too(tmp_path, sequence):
    """With --friction-model smooth sim-bridge applies mock-motor's tanh dry friction and
    penalty stops itself; viscous friction is MuJoCo's joint damping (explicit). Same bound."""
    mock, sim, _, _ = run_both(tmp_path, sequence, effects=True, sim_args=("--friction-model", "smooth"))
    assert np.ptp(sim["q"], axis=0).min() > 0.2
    for key in ("q", "dq"):
        assert excess_over_bound(mock[key], sim[key]).max() <= 0, key
    if sequence is into_the_stops:
        # The calf did reach its upper stop (-0.916 rad) and was held near it.
        assert -0.93 < sim["q"][:, 2].max() < -0.90


def test_mujoco_frictionloss_differs_within_the_friction_band(tmp_path):
    """MuJoCo's frictionloss is a (soft) constraint, not mock-motor's tanh law: the two dry
    friction torques differ by at most 2 x 0.2 N m. Against the servo's Kp = 40 N m/rad that
    moves a joint by at most 0.4 / 40 = 0.01 rad quasi-statically (measured about 1e-3)."""
    mock, sim, _, _ = run_both(tmp_path, servo, effects=True)
    diff = np.abs(mock["q"] - sim["q"]).max()
    assert 0 < diff <= 2 * 0.2 / 40.0
