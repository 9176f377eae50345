"""The truth-file reader: the repository's file, and clear errors for bad ones."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import TRUTH

from a1sim import truth as truth_file
from a1sim.truth import TruthError

TEXT = TRUTH.read_text()


def test_repository_truth_file_reads():
    t = truth_file.load(TRUTH)
    assert t.urdf == TRUTH.parent / "../urdf/a1_2022.urdf"
    assert t.armature == (0.01, 0.01, 0.01)
    assert t.torque_limit == 33.5 and t.velocity_limit == 21.0
    assert t.integrator_kind == "semi-implicit-euler" and t.integrator_dt > 0


def test_switching_effects_off():
    t = truth_file.load(TRUTH)
    assert t.without_friction().viscous == (0.0, 0.0, 0.0)
    assert t.without_friction().coulomb == (0.0, 0.0, 0.0)
    assert t.without_limits().limits_enabled is False
    assert t.limits_enabled is True


def parse(text: str):
    return truth_file.parse(text, Path("/base"), "t.toml")


def test_unknown_key_is_named():
    with pytest.raises(TruthError, match="unknown key `bogus`"):
        parse(TEXT.replace("payload_mass = 0.0", "payload_mass = 0.0\nbogus = 1"))
    with pytest.raises(TruthError, match="unknown key `motor.peak`"):
        parse(TEXT.replace("[motor]", "[motor]\npeak = 3"))


def test_missing_key_is_named():
    with pytest.raises(TruthError, match="missing key `motor.brake_damping`"):
        parse("\n".join(line for line in TEXT.splitlines() if not line.startswith("brake_damping")))


def test_negative_value_is_named_with_what_was_found():
    with pytest.raises(TruthError, match=r"`motor.brake_damping` is -1.0, expected a finite number >= 0"):
        parse(TEXT.replace("brake_damping = 1.0", "brake_damping = -1.0"))
    with pytest.raises(TruthError, match="`armature`"):
        parse(TEXT.replace("armature = [0.01, 0.01, 0.01]", "armature = [0.01, 0.01]"))


def test_unknown_integrator_is_rejected():
    with pytest.raises(TruthError, match="leapfrog"):
        parse(TEXT.replace('"semi-implicit-euler"', '"leapfrog"'))


def test_invalid_toml_and_missing_file():
    with pytest.raises(TruthError, match="not valid TOML"):
        parse("urdf = ")
    with pytest.raises(TruthError, match="/nonexistent/truth.toml"):
        truth_file.load("/nonexistent/truth.toml")
