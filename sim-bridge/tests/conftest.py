"""Shared helpers: paths, URDF and truth-file variants, a loopback client."""

from __future__ import annotations

import socket
import sys
import sysconfig
from pathlib import Path

import pytest

SIM_BRIDGE = Path(__file__).resolve().parents[1]
ROOT = SIM_BRIDGE.parent
DATA = Path(__file__).resolve().parent / "data"
TRUTH = ROOT / "assets" / "truth" / "a1-2022.toml"

sys.path.insert(0, str(SIM_BRIDGE))

# The URDF of the true robot once it is in the repository; example-robot-data's A1 (the
# nominal set) until then. Either way both engines in a test load the same file.
PROJECT_URDF = ROOT / "assets" / "urdf" / "a1_2022.urdf"
EXAMPLE_ROBOT_DATA_URDF = (
    Path(sysconfig.get_paths()["purelib"])
    / "cmeel.prefix/share/example-robot-data/robots/a1_description/urdf/a1.urdf"
)


def leg_urdf_path() -> Path:
    for candidate in (PROJECT_URDF, EXAMPLE_ROBOT_DATA_URDF):
        if candidate.is_file():
            return candidate
    raise FileNotFoundError(
        f"no A1 URDF: neither {PROJECT_URDF} nor {EXAMPLE_ROBOT_DATA_URDF} exists "
        "(run scripts/setup-venv for example-robot-data)"
    )


def truth_text(*, friction: bool = True, limits: bool = True, noise: bool = True, lag: bool = True,
               encoder_resolution: float | None = None, urdf: Path | None = None) -> str:
    """The repository's truth file with the URDF made absolute and effects switched off
    (`noise`: the velocity and torque noise; `lag`: the velocity estimate's lag)."""
    import tomllib

    text = TRUTH.read_text()
    doc = tomllib.loads(text)
    lines = []
    for line in text.splitlines():
        key = line.split("=")[0].strip()
        if key == "urdf":
            line = f'urdf = "{urdf or leg_urdf_path()}"'
        elif not friction and key in ("viscous", "coulomb"):
            line = f"{key} = [0.0, 0.0, 0.0]"
        elif not noise and key in ("velocity_noise_std", "torque_noise_std"):
            line = f"{key} = 0.0"
        elif not lag and key == "velocity_lag":
            line = "velocity_lag = 0.0"
        elif encoder_resolution is not None and key == "encoder_resolution":
            line = f"encoder_resolution = {encoder_resolution!r}"
        elif not limits and key == "enabled":
            line = "enabled = false"
        lines.append(line)
    out = "\n".join(lines) + "\n"
    assert tomllib.loads(out).keys() == doc.keys()
    return out


def write_truth(tmp_path: Path, name: str = "truth.toml", **kw) -> Path:
    path = tmp_path / name
    path.write_text(truth_text(**kw))
    return path


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def port_is_bound(port: int) -> bool:
    """True once some process has bound 127.0.0.1:port (probes without sending anything)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return True
    return False


@pytest.fixture
def urdf() -> Path:
    return leg_urdf_path()


def workspace_binary(name: str, env_var: str) -> Path:
    """A binary of the Rust workspace: `$env_var`, else the newest of target/{debug,release}
    under $CARGO_TARGET_DIR and the workspace root (scripts/test builds every binary before
    these tests run). Missing is an error naming where it looked, never a skip."""
    import os

    env = os.environ.get(env_var)
    if env:
        path = Path(env)
        if not path.is_file():
            raise FileNotFoundError(f"{env_var}={env} does not exist")
        return path
    dirs = [ROOT / "target"]
    if os.environ.get("CARGO_TARGET_DIR"):
        dirs.insert(0, Path(os.environ["CARGO_TARGET_DIR"]))
    candidates = [d / profile / name for d in dirs for profile in ("debug", "release")]
    found = [c for c in candidates if c.is_file()]
    if not found:
        raise FileNotFoundError(
            f"{name} binary not found (looked for {', '.join(str(c) for c in candidates)}); "
            f"build it with `cargo build --workspace --bins` or set {env_var}"
        )
    # The newest build is the one that matches the source.
    return max(found, key=lambda p: p.stat().st_mtime)
