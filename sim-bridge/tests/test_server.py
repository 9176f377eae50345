"""The UDP server: in process (LegServer.handle) and as a process over loopback."""

from __future__ import annotations

import dataclasses
import json
import math
import signal
import socket
import subprocess
import sys
import time

import pytest
from conftest import SIM_BRIDGE, TRUTH, write_truth

from a1sim import codec
from a1sim import truth as truth_file
from a1sim.codec import MODE_BRAKE, LowCmd, MotorCmd
from a1sim.leg import LegSim, RobotSim
from a1sim.model import LEGS
from a1sim.server import STANDING_POSE, LegServer, RobotServer

# A reply from a lockstep server on an idle loopback takes well under a millisecond; this
# only bounds how long a broken server can hang the test.
REPLY_TIMEOUT = 10.0


def make_server(urdf, robot="a1", leg="FR", clock="lockstep", noise=True, **kw):
    t = dataclasses.replace(truth_file.load(TRUTH), urdf=urdf)
    if not noise:
        t = t.without_noise()
    return LegServer(LegSim(t, leg, STANDING_POSE), robot, leg, clock, **kw)


def robot_server(urdf, legs=LEGS, seed=2):
    """A lockstep server of `legs` with every effect of the truth on (friction, stops,
    noise), dry friction mock-motor's tanh law."""
    t = dataclasses.replace(truth_file.load(TRUTH), urdf=urdf)
    return RobotServer(RobotSim(t, legs, STANDING_POSE, seed, friction_model="smooth"))


def tau_est_bound() -> float:
    """How far a reported tauEst may be from the applied torque: 4 sigma of the truth's
    torque noise plus the wire's 1/256 N m."""
    return 4 * truth_file.load(TRUTH).torque_noise_std + 1 / 256


def torque_cmd(first_motor=0, tau=(0.0, 0.0, 0.0)):
    cmd = LowCmd()
    for j in range(3):
        cmd.motors[first_motor + j] = MotorCmd(tau=tau[j])
    return cmd


def test_each_valid_command_gets_one_state_and_one_period(urdf):
    server = make_server(urdf)
    raw = codec.encode_low_cmd(torque_cmd(tau=(0.0, 0.0, 2.0)))
    ticks = []
    for _ in range(5):
        reply = server.handle(raw)
        assert reply is not None and len(reply) == 771
        ticks.append(codec.decode_low_state(reply).tick)
    assert ticks == [1, 2, 3, 4, 5]
    assert server.stats.commands_received == 5 and server.stats.states_sent == 5
    assert server.stats.time_simulated_s == pytest.approx(0.005)


def test_malformed_datagrams_get_no_answer_and_are_counted_by_kind(urdf):
    server = make_server(urdf)
    good = codec.encode_low_cmd(LowCmd())
    bad_crc = bytearray(good)
    bad_crc[100] ^= 1
    bad_level = codec.encode_low_cmd(LowCmd(level_flag=0))
    for datagram in (good[:-1], good + b"\0", bytes(bad_crc), bad_level, b""):
        assert server.handle(datagram) is None
    m = server.stats.malformed
    assert m == {"total": 5, "wrong_length": 3, "bad_head": 0, "bad_crc": 1, "bad_level_flag": 1}
    assert server.stats.commands_received == 0
    # Malformed datagrams do not advance lockstep time.
    assert server.sim.time == 0.0
    assert codec.decode_low_state(server.handle(good)).tick == 1


def test_state_reports_the_leg_and_the_fixed_pose_of_the_others(urdf):
    server = make_server(urdf, leg="RL", noise=False)
    cmd = torque_cmd(first_motor=9, tau=(0.0, 0.0, 1.0))
    cmd.motors[4].mode = 0x0A
    st = codec.decode_low_state(server.handle(codec.encode_low_cmd(cmd)))
    q_true = server.sim.true_state()[0]
    for j in range(3):
        assert st.motors[9 + j].q == pytest.approx(q_true[j], abs=1e-5)
        assert st.motors[9 + j].mode == 0x0A
    assert st.motors[11].tau_est == 1.0
    for slot in range(9):
        assert st.motors[slot].q == pytest.approx(STANDING_POSE[slot % 3], abs=1e-7)
        assert st.motors[slot].dq == 0.0
    assert st.imu.quaternion == (1.0, 0.0, 0.0, 0.0)
    assert st.imu.accelerometer[2] == pytest.approx(9.81, abs=1e-6)
    assert all(m.q == 0.0 for m in st.motors[12:])


def per_leg_commands(k, changed_leg=None):
    """A program of its own for each leg: the thigh pushed one way or the other with a
    torque of its own, the hip servoed, the calf braked; `changed_leg` gets a strong calf
    torque and a servoed thigh instead."""
    cmd = LowCmd()
    for i, leg in enumerate(LEGS):
        sign = 1.0 if i % 2 == 0 else -1.0
        cmd.motors[3 * i] = MotorCmd(q=0.1 * sign, dq=0.0, kp=20.0, kd=1.0)
        cmd.motors[3 * i + 1] = MotorCmd(tau=sign * (2.0 + i))
        cmd.motors[3 * i + 2] = MotorCmd(mode=MODE_BRAKE)
        if leg == changed_leg:
            cmd.motors[3 * i + 1] = MotorCmd(q=0.5 * math.sin(0.01 * k), dq=0.0, kp=40.0, kd=1.5)
            cmd.motors[3 * i + 2] = MotorCmd(tau=-4.0)
    return codec.encode_low_cmd(cmd)


def test_four_legs_each_move_under_their_own_commands(urdf):
    server = robot_server(urdf)
    assert server.slots == list(range(12))
    for k in range(150):
        st = codec.decode_low_state(server.handle(per_leg_commands(k)))
    q_true = server.sim.true_state()[0]
    for i, leg in enumerate(LEGS):
        sign = 1.0 if i % 2 == 0 else -1.0
        hip, thigh, calf = st.motors[3 * i : 3 * i + 3]
        # Each slot is its own leg's joint, as simulated.
        for j in range(3):
            assert st.motors[3 * i + j].q == pytest.approx(q_true[3 * i + j], abs=1e-5), (leg, j)
        # The thigh went the way of its own torque, the hip towards its own set point.
        assert (thigh.q - STANDING_POSE[1]) * sign > 0.05, (leg, thigh.q)
        # Its own torque, to the sensor's noise (the legs' torques differ by 1 N m).
        assert abs(thigh.tau_est - sign * (2.0 + i)) <= tau_est_bound() < 0.5, (leg, thigh.tau_est)
        assert 0.05 < hip.q * sign < 0.2, (leg, hip.q)
        assert calf.mode == MODE_BRAKE and hip.mode == thigh.mode == 0x0A
    # The thighs moved by different amounts: no two legs report the same motion.
    assert len({round(st.motors[3 * i + 1].q, 4) for i in range(4)}) == 4


def test_a_legs_slots_do_not_depend_on_another_legs_commands(urdf):
    """Two four-leg robots get the same commands except for FL's; a one-leg robot per leg
    gets that leg's commands. Every leg but FL reports exactly (noise included: each leg
    has its own stream) what it reports in the other four-leg robot and alone."""
    same, changed = robot_server(urdf), robot_server(urdf)
    alone = {leg: robot_server(urdf, legs=leg) for leg in LEGS}
    for k in range(300):
        a = codec.decode_low_state(same.handle(per_leg_commands(k)))
        b = codec.decode_low_state(changed.handle(per_leg_commands(k, changed_leg="FL")))
        for i, leg in enumerate(LEGS):
            one = codec.decode_low_state(alone[leg].handle(per_leg_commands(k)))
            legs_slots = slice(3 * i, 3 * i + 3)
            assert a.motors[legs_slots] == one.motors[legs_slots], (k, leg)
            if leg != "FL":
                assert b.motors[legs_slots] == a.motors[legs_slots], (k, leg)
            # The one-leg robot's other slots stand.
            rest = [m for slot, m in enumerate(one.motors[:12]) if slot // 3 != i]
            assert all(m.q == pytest.approx(STANDING_POSE[n % 3], abs=1e-7) and m.dq == 0.0
                       for n, m in enumerate(rest))
    fl = slice(3, 6)
    assert abs(b.motors[5].q - a.motors[5].q) > 0.1 and b.motors[fl] != a.motors[fl]


def test_before_any_command_the_leg_brakes(urdf):
    server = make_server(urdf)
    st = codec.decode_low_state(server._state)
    assert [m.mode for m in st.motors[:3]] == [MODE_BRAKE] * 3


def test_watchdog_brakes_until_the_next_command(urdf):
    server = make_server(urdf, clock="realtime", watchdog=0.05)
    raw = codec.encode_low_cmd(torque_cmd(tau=(0.0, 0.0, 2.0)))
    server.handle(raw, now=10.0)
    server.check_watchdog(10.04)
    assert not server.braking
    server.check_watchdog(10.06)
    assert server.braking and server.stats.watchdog_trips == 1
    server.advance()
    assert server.sim.applied[2] != 2.0
    st = codec.decode_low_state(server._state)
    assert [m.mode for m in st.motors[:3]] == [MODE_BRAKE] * 3
    st = codec.decode_low_state(server.handle(raw, now=10.1))
    assert [m.mode for m in st.motors[:3]] == [0x0A] * 3
    server.advance()
    assert server.sim.applied[2] == 2.0


def test_go1_variant(urdf):
    server = make_server(urdf, robot="go1")
    reply = server.handle(codec.encode_low_cmd(LowCmd(), "go1"))
    assert len(reply) == 807 and codec.decode_low_state(reply, "go1").tick == 1
    assert server.handle(codec.encode_low_cmd(LowCmd(), "a1")) is None


class Process:
    """`python -m a1sim` on a free loopback port."""

    def __init__(self, args):
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "a1sim", "--listen", "127.0.0.1:0", *args],
            cwd=SIM_BRIDGE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        line = self.proc.stdout.readline()
        if "listening on" not in line:
            self.proc.kill()
            raise AssertionError(f"a1sim did not start: {line!r} {self.proc.stderr.read()}")
        self.announce = line
        self.port = int(line.split("listening on ")[1].split()[0].rsplit(":", 1)[1])

    def stop(self):
        self.proc.send_signal(signal.SIGTERM)
        return self.proc.wait(timeout=30)


@pytest.fixture
def client():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(REPLY_TIMEOUT)
    yield sock
    sock.close()


def test_lockstep_process_answers_and_counts_over_loopback(tmp_path, client):
    stats = tmp_path / "stats.json"
    proc = Process(["--clock", "lockstep", "--truth", str(write_truth(tmp_path)),
                    "--stats-json", str(stats), "--seed", "3"])
    try:
        addr = ("127.0.0.1", proc.port)
        good = codec.encode_low_cmd(torque_cmd(tau=(0.5, 0.0, 0.0)))
        ticks = []
        for k in range(50):
            if k % 10 == 5:
                client.sendto(good[:-3], addr)  # truncated: no answer
            client.sendto(good, addr)
            data, _ = client.recvfrom(2048)
            ticks.append(codec.decode_low_state(data).tick)
        assert ticks == list(range(1, 51))
        # Nothing else is queued: malformed datagrams were not answered.
        client.settimeout(0.2)
        with pytest.raises(socket.timeout):
            client.recvfrom(2048)
    finally:
        assert proc.stop() == 0
    counters = json.loads(stats.read_text())
    assert counters["commands_received"] == 50
    assert counters["states_sent"] == 50
    assert counters["malformed"]["total"] == 5 and counters["malformed"]["wrong_length"] == 5
    assert counters["time_simulated_s"] == pytest.approx(0.05)


def run_lockstep_session(tmp_path, seed, n=100):
    proc = Process(["--clock", "lockstep", "--truth", str(write_truth(tmp_path)), "--seed", str(seed)])
    replies = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.settimeout(REPLY_TIMEOUT)
        try:
            for k in range(n):
                sock.sendto(codec.encode_low_cmd(torque_cmd(tau=(0.0, 0.01 * k, 0.0))), ("127.0.0.1", proc.port))
                replies.append(sock.recvfrom(2048)[0])
        finally:
            proc.stop()
    return replies


def test_lockstep_is_deterministic_for_a_seed(tmp_path):
    a = run_lockstep_session(tmp_path, seed=11)
    b = run_lockstep_session(tmp_path, seed=11)
    c = run_lockstep_session(tmp_path, seed=12)
    assert a == b
    assert a != c  # the sensor noise differs


def test_realtime_process_advances_with_the_wall_clock(tmp_path, client):
    stats = tmp_path / "stats.json"
    # SCHED_FIFO where permitted, so a busy machine does not starve the physics.
    proc = Process(["--clock", "realtime", "--truth", str(write_truth(tmp_path)),
                    "--stats-json", str(stats), "--watchdog-ms", "50", "--rt-priority", "50"])
    try:
        addr = ("127.0.0.1", proc.port)
        good = codec.encode_low_cmd(torque_cmd())
        # From before the first command to after the second state: it brackets the time
        # between the two states being made.
        t_first = time.monotonic()
        client.sendto(good, addr)
        first = codec.decode_low_state(client.recvfrom(2048)[0]).tick
        time.sleep(0.5)
        client.sendto(good, addr)
        second = codec.decode_low_state(client.recvfrom(2048)[0]).tick
        wall_ms = (time.monotonic() - t_first) * 1000.0
    finally:
        assert proc.stop() == 0
    counters = json.loads(stats.read_text())
    # The physics advanced without commands (lockstep would not), and never ran ahead of the
    # wall clock (the tick counts whole ms of simulated time; +2 for the two readings'
    # rounding). On an idle machine it keeps up (about 500 ms); a loaded one may lag, so the
    # lower bound is loose.
    assert second - first <= wall_ms + 2
    assert second - first >= 100
    assert counters["commands_received"] == 2 and counters["states_sent"] == 2
    # 0.5 s without a command with a 50 ms watchdog.
    assert counters["watchdog_trips"] == 1


@pytest.mark.parametrize("args, legs", [([], LEGS), (["--legs", "rl,FR"], ("FR", "RL")), (["--leg", "RR"], ("RR",))],
                         ids=["default-all", "legs-list", "leg-alias"])
def test_process_simulates_the_legs_of_the_command_line(tmp_path, client, args, legs):
    proc = Process(["--clock", "lockstep", "--truth", str(write_truth(tmp_path, noise=False)), *args])
    try:
        assert f"legs {','.join(legs)})" in proc.announce
        cmd = LowCmd()
        for i in range(4):
            cmd.motors[3 * i + 1] = MotorCmd(tau=3.0)
        for _ in range(50):
            client.sendto(codec.encode_low_cmd(cmd), ("127.0.0.1", proc.port))
            st = codec.decode_low_state(client.recvfrom(2048)[0])
    finally:
        assert proc.stop() == 0
    for i, leg in enumerate(LEGS):
        thigh = st.motors[3 * i + 1]
        if leg in legs:
            assert thigh.q > STANDING_POSE[1] + 0.01 and thigh.tau_est == 3.0, leg
        else:
            assert thigh.q == pytest.approx(STANDING_POSE[1], abs=1e-7) and thigh.tau_est == 0.0, leg


def test_an_unknown_leg_is_refused():
    out = subprocess.run([sys.executable, "-m", "a1sim", "--legs", "FR,XX", "--duration", "0.1"],
                         cwd=SIM_BRIDGE, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "unknown leg 'XX'" in out.stderr


def test_bad_arguments_exit_2_with_a_message(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(TRUTH.read_text().replace("payload_mass = 0.0", "payload_mass = -1.0"))
    out = subprocess.run([sys.executable, "-m", "a1sim", "--truth", str(bad)], cwd=SIM_BRIDGE,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "payload_mass" in out.stderr and "-1.0" in out.stderr


def test_rt_priority_out_of_range_is_refused():
    out = subprocess.run([sys.executable, "-m", "a1sim", "--rt-priority", "0", "--duration", "0.1"],
                         cwd=SIM_BRIDGE, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "--rt-priority 0, expected 1..99" in out.stderr
