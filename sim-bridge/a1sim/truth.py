"""The truth file (assets/truth/*.toml): what the emulated robot really is.

The same file configures mock-motor (crates/leg-plant/src/truth.rs owns the format); this
reader accepts the same keys, rejects unknown ones and names what was wrong.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path

INTEGRATORS = ("semi-implicit-euler", "rk4")

_TOP = {"urdf", "armature", "viscous", "coulomb", "coulomb_smoothing", "payload_mass",
        "motor", "sensors", "limits", "integrator"}
_SECTIONS = {
    "motor": {"torque_limit", "velocity_limit", "brake_damping"},
    "sensors": {"encoder_resolution", "velocity_lag", "velocity_noise_std", "torque_noise_std"},
    "limits": {"enabled", "stiffness", "damping"},
    "integrator": {"kind", "dt"},
}
_OPTIONAL = {"coulomb_smoothing"}


class TruthError(ValueError):
    """A truth file that cannot be used; the message names the file and the field."""


@dataclass(frozen=True)
class Truth:
    urdf: Path
    armature: tuple[float, float, float]
    viscous: tuple[float, float, float]
    coulomb: tuple[float, float, float]
    # Velocity scale of mock-motor's tanh-smoothed dry friction, rad/s (None: not given).
    coulomb_smoothing: float | None
    payload_mass: float
    torque_limit: float
    velocity_limit: float
    brake_damping: float
    # Encoder resolution, rad (q is reported rounded to a multiple of it).
    encoder_resolution: float
    # Time constant of the motor's own velocity estimate (a first-order lag of the joint
    # velocity), s; 0: no lag.
    velocity_lag: float
    # Standard deviation of the Gaussian noise on the reported velocity, rad/s.
    velocity_noise_std: float
    # Standard deviation of the Gaussian noise on the reported torque estimate, N m.
    torque_noise_std: float
    limits_enabled: bool
    limits_stiffness: float
    limits_damping: float
    integrator_kind: str
    integrator_dt: float

    def without_friction(self) -> Truth:
        return replace(self, viscous=(0.0, 0.0, 0.0), coulomb=(0.0, 0.0, 0.0))

    def without_limits(self) -> Truth:
        return replace(self, limits_enabled=False)

    def without_noise(self) -> Truth:
        """The velocity and torque noise off; the velocity lag (deterministic) stays."""
        return replace(self, velocity_noise_std=0.0, torque_noise_std=0.0)


def load(path: str | Path) -> Truth:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise TruthError(f"cannot read truth file {path}: {e.strerror}") from None
    return parse(text, path.parent, str(path))


def parse(text: str, base_dir: Path, origin: str = "<text>") -> Truth:
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise TruthError(f"truth file {origin} is not valid TOML: {e}") from None

    def fail(field: str, found: object, expected: str) -> TruthError:
        return TruthError(f"truth file {origin}: `{field}` is {found!r}, expected {expected}")

    def check_keys(table: dict, allowed: set[str], prefix: str) -> None:
        for key in table:
            if key not in allowed:
                raise TruthError(f"truth file {origin}: unknown key `{prefix}{key}`")
        for key in sorted(allowed - set(table) - _OPTIONAL):
            raise TruthError(f"truth file {origin}: missing key `{prefix}{key}`")

    check_keys(doc, _TOP, "")
    for section, keys in _SECTIONS.items():
        if not isinstance(doc[section], dict):
            raise fail(section, doc[section], "a table")
        check_keys(doc[section], keys, f"{section}.")

    def number(field: str, strictly_positive: bool = False) -> float:
        table, _, key = field.rpartition(".")
        v = (doc[table] if table else doc)[key]
        ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        ok = ok and (v > 0 if strictly_positive else v >= 0)
        if not ok:
            raise fail(field, v, "a finite number > 0" if strictly_positive else "a finite number >= 0")
        return float(v)

    def triple(field: str) -> tuple[float, float, float]:
        v = doc[field]
        if not (isinstance(v, list) and len(v) == 3):
            raise fail(field, v, "a list of 3 numbers (hip, thigh, calf)")
        out = []
        for x in v:
            if not (isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x >= 0):
                raise fail(field, v, "3 finite numbers >= 0")
            out.append(float(x))
        return tuple(out)  # type: ignore[return-value]

    if not isinstance(doc["urdf"], str):
        raise fail("urdf", doc["urdf"], "a path string")
    kind = doc["integrator"]["kind"]
    if kind not in INTEGRATORS:
        raise fail("integrator.kind", kind, " or ".join(INTEGRATORS))
    enabled = doc["limits"]["enabled"]
    if not isinstance(enabled, bool):
        raise fail("limits.enabled", enabled, "true or false")
    return Truth(
        urdf=(base_dir / doc["urdf"]),
        armature=triple("armature"),
        viscous=triple("viscous"),
        coulomb=triple("coulomb"),
        coulomb_smoothing=number("coulomb_smoothing", True) if "coulomb_smoothing" in doc else None,
        payload_mass=number("payload_mass"),
        torque_limit=number("motor.torque_limit", True),
        velocity_limit=number("motor.velocity_limit", True),
        brake_damping=number("motor.brake_damping"),
        encoder_resolution=number("sensors.encoder_resolution"),
        velocity_lag=number("sensors.velocity_lag"),
        velocity_noise_std=number("sensors.velocity_noise_std"),
        torque_noise_std=number("sensors.torque_noise_std"),
        limits_enabled=enabled,
        limits_stiffness=number("limits.stiffness"),
        limits_damping=number("limits.damping"),
        integrator_kind=kind,
        integrator_dt=number("integrator.dt", True),
    )
