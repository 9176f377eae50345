"""config/mujoco.toml is a configuration the daemon accepts (its own validator says so)."""

from __future__ import annotations

import subprocess
import tomllib

from conftest import ROOT, workspace_binary

from a1sim.cli import parser

CONFIG = ROOT / "config" / "mujoco.toml"


def test_daemon_accepts_the_mujoco_config():
    out = subprocess.run([str(workspace_binary("a1leg", "A1LEG_BIN")), "check-config", str(CONFIG)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "127.0.0.1:8007" in out.stdout


def test_mujoco_config_points_at_sim_bridge_not_the_embedded_emulator():
    doc = tomllib.loads(CONFIG.read_text())
    # The daemon talks to where `python -m a1sim` listens by default.
    assert doc["robot"]["address"] == parser().get_default("listen")
    assert doc["emulator"]["enabled"] is False
