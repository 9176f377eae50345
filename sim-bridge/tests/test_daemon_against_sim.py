"""The daemon (a1legd, proposed controller, config/mujoco.toml) against sim-bridge for 10 s,
and the same daemon configuration against mock-motor: both must track within one bound.

Both robots run the realtime clock as separate processes on loopback; only the robot
differs. Tracking is read from the daemon's own recording (MCAP, JSON channels /state and
/command joined by tick) with the mcap package, independently of the daemon's code.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
from conftest import ROOT, SIM_BRIDGE, TRUTH, workspace_binary
from mcap.reader import make_reader
from test_cross_check_mock_motor import mock_motor_binary

RUN_SECONDS = 10.0
# Adaptation and the reference model's transient: tracking is judged after this much RUN.
SETTLE_SECONDS = 3.0
# The bounds both robots must meet after settling, rad, over all joints: RMS and largest
# |q - q_d|. Measured (tuned preset, lambda 14): with the realistic sensors and the Kalman
# velocity estimate, three runs each, RMS 0.0034 to 0.0036, largest 0.016 to 0.018 against
# either robot; earlier, ideal sensors and the raw velocity, eight runs, RMS 0.0035 to 0.0083,
# largest 0.016 to 0.087. The bounds leave at least 1.7x the worst run for timing on a
# loaded machine.
TRACKING_RMS_BOUND = 0.02
TRACKING_MAX_BOUND = 0.15


def daemon_binary() -> Path:
    return workspace_binary("a1legd", "A1LEGD_BIN")


def daemon_config(tmp_path: Path, port: int) -> Path:
    """config/mujoco.toml with the robot's actual port and the outputs in tmp_path."""
    source = ROOT / "config" / "mujoco.toml"
    replacements = {
        "address": f'"127.0.0.1:{port}"',
        "dir": f'"{tmp_path / "recordings"}"',
        "socket": f'"{tmp_path / "status.sock"}"',
        "status_line": "false",
    }
    lines = []
    for line in source.read_text().splitlines():
        key = line.split("=")[0].strip()
        if "=" in line and key in replacements:
            line = f"{key} = {replacements[key]}"
        lines.append(line)
    path = tmp_path / "daemon.toml"
    path.write_text("\n".join(lines) + "\n")
    doc = tomllib.loads(path.read_text())
    assert doc["robot"]["address"] == f"127.0.0.1:{port}" and doc["emulator"]["enabled"] is False
    return path


def realtime_priority(priority: int):
    """A preexec_fn putting the child under SCHED_FIFO where permitted (as root), so that a
    busy machine does not starve the emulated robot; without the privilege it does nothing."""

    def apply():
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except PermissionError:
            pass

    return apply


class Robot:
    def __init__(self, argv, announce, stream, cwd=None):
        # Below the daemon's RT loop (80), above everything else.
        self.proc = subprocess.Popen(argv, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     preexec_fn=realtime_priority(70))
        pipe = self.proc.stdout if stream == "stdout" else self.proc.stderr
        line = pipe.readline()
        if announce not in line:
            self.proc.kill()
            raise AssertionError(f"{argv[0]} did not start: {line!r} {self.proc.communicate(timeout=10)}")
        self.port = int(line.strip().rsplit(":", 1)[1].split()[0].rstrip(")"))

    def stop(self):
        self.proc.send_signal(signal.SIGTERM)
        return self.proc.wait(timeout=30)


def start_sim(tmp_path):
    return Robot([sys.executable, "-m", "a1sim", "--listen", "127.0.0.1:0", "--clock", "realtime",
                  "--truth", str(TRUTH), "--seed", "1", "--stats-json", str(tmp_path / "robot.json")],
                 "listening on", "stdout", cwd=SIM_BRIDGE)


def start_mock(tmp_path):
    return Robot([str(mock_motor_binary()), "--listen", "127.0.0.1:0", "--clock", "realtime",
                  "--truth", str(TRUTH), "--seed", "1", "--stats-json", str(tmp_path / "robot.json")],
                 "serving", "stderr")


def tracking(recording: Path) -> dict:
    """Joins /state and /command by tick; returns errors of the RUN ticks after settling."""
    states, commands = {}, {}
    with recording.open("rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(topics=["/state", "/command"]):
            doc = json.loads(message.data)
            (states if channel.topic == "/state" else commands)[doc["tick"]] = doc
    run = sorted(t for t, s in states.items() if s["state"] == "run" and t in commands)
    assert run, f"{recording}: no tick in state run (states seen: {sorted({s['state'] for s in states.values()})})"
    t0 = states[run[0]]["time_ns"]
    settled = [t for t in run if states[t]["time_ns"] - t0 >= SETTLE_SECONDS * 1e9]
    err = np.array([[abs(a - b) for a, b in zip(states[t]["q"], commands[t]["q_d"])] for t in settled])
    return {
        "run_s": (states[run[-1]]["time_ns"] - t0) / 1e9,
        "max": float(err.max()) if len(err) else float("nan"),
        "rms": float(np.sqrt((err**2).mean())) if len(err) else float("nan"),
        "faults": sorted({s["fault"] for s in states.values()}),
    }


def run_daemon_against(tmp_path: Path, start_robot) -> dict:
    tmp_path.mkdir(parents=True, exist_ok=True)
    robot = start_robot(tmp_path)
    try:
        cfg = daemon_config(tmp_path, robot.port)
        out = subprocess.run(
            [str(daemon_binary()), "--config", str(cfg), "--duration", str(RUN_SECONDS),
             "--summary-json", str(tmp_path / "summary.json")],
            capture_output=True, text=True, timeout=120,
        )
    finally:
        robot.stop()
    assert out.returncode == 0, out.stderr[-3000:]
    recordings = sorted((tmp_path / "recordings").glob("*.mcap"))
    assert len(recordings) == 1, f"expected one recording in {tmp_path / 'recordings'}, found {recordings}"
    result = tracking(recordings[0])
    result["summary"] = json.loads((tmp_path / "summary.json").read_text())
    return result


def test_daemon_tracks_sim_bridge_within_the_mock_motor_bound(tmp_path):
    sim = run_daemon_against(tmp_path / "sim", start_sim)
    mock = run_daemon_against(tmp_path / "mock", start_mock)
    for name, r in (("mock-motor", mock), ("sim-bridge", sim)):
        # Shown with `pytest -s`: the figures the bounds are set against.
        print(f"{name}: RMS {r['rms']:.4f} rad, largest {r['max']:.4f} rad")
        # Most of the 10 s are tracking: the ramp to the start takes about a second.
        assert r["run_s"] > RUN_SECONDS - 3.0, (name, r["run_s"])
        assert r["faults"] == ["none"], (name, r["faults"])
        assert r["rms"] <= TRACKING_RMS_BOUND, (name, r)
        assert r["max"] <= TRACKING_MAX_BOUND, (name, r)
