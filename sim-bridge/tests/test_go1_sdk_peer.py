"""The official Go1 SDK (unitree-legged-sdk wheel) as the client of a1sim --robot go1: an
independent peer that checks the Go1 state encoding (the SDK drops states with a bad CRC
or head and keeps the last good one)."""

from __future__ import annotations

import socket
import time

import pytest
import unitree_legged_sdk.robot_interface as sdk
from conftest import write_truth
from test_server import Process

# Generous: only bounds how long a broken server can hang the test.
STATE_TIMEOUT = 10.0


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_go1_sdk_accepts_the_states(tmp_path):
    # One simulated leg, so that the state also carries a standing leg (slot 4, FL's thigh).
    proc = Process(["--robot", "go1", "--clock", "lockstep", "--legs", "FR",
                    "--truth", str(write_truth(tmp_path, noise=False))])
    try:
        udp = sdk.UDP(0xFF, free_port(), "127.0.0.1", proc.port)
        cmd, state = sdk.LowCmd(), sdk.LowState()
        udp.InitCmdData(cmd)
        calf = cmd.motorCmd[2]
        calf.tau = 1.0
        cmd.motorCmd[2] = calf
        for k in range(1, 21):
            udp.SetSend(cmd)
            udp.Send()
            deadline = time.monotonic() + STATE_TIMEOUT
            while True:
                udp.Recv()
                udp.GetRecv(state)
                if state.tick == k or time.monotonic() > deadline:
                    break
                time.sleep(0.001)
            assert state.tick == k
        assert state.levelFlag == 0xFF
        assert [state.motorState[i].mode for i in range(12)] == [0x0A] * 12
        assert state.motorState[2].tauEst == 1.0
        assert state.motorState[1].q == pytest.approx(0.8, abs=0.05)
        assert state.motorState[4].q == pytest.approx(0.8, abs=1e-6)
        assert list(state.imu.accelerometer) == pytest.approx([0.0, 0.0, 9.81], abs=1e-5)
    finally:
        proc.stop()
