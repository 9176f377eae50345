"""The truth-file reader: the repository's file, and clear errors for bad ones."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
from conftest import TRUTH

from a1sim import truth as truth_file
from a1sim.truth import TruthError

TEXT = TRUTH.read_text()
IDEAL = TRUTH.parent / "a1-2022-ideal.toml"
SENSOR_KEYS = ("encoder_resolution", "velocity_lag", "velocity_noise_std", "torque_noise_std")


def test_repository_truth_file_reads():
    t = truth_file.load(TRUTH)
    assert t.urdf == TRUTH.parent / "../urdf/a1_2022.urdf"
    assert t.armature == (0.01, 0.01, 0.01)
    assert t.torque_limit == 33.5 and t.velocity_limit == 21.0
    assert t.integrator_kind == "semi-implicit-euler" and t.integrator_dt > 0
    assert t.encoder_resolution == 1.0e-5
    assert t.velocity_lag == 0.002
    assert t.velocity_noise_std == 0.1 and t.torque_noise_std == 0.1


def test_the_ideal_twin_differs_only_in_its_sensors():
    realistic, ideal = truth_file.load(TRUTH), truth_file.load(IDEAL)
    assert ideal.velocity_lag == 0.0 and ideal.torque_noise_std == 0.0
    assert ideal.velocity_noise_std < realistic.velocity_noise_std
    sensors = {key: getattr(realistic, key) for key in SENSOR_KEYS}
    assert dataclasses.replace(ideal, **sensors) == realistic


def test_switching_effects_off():
    t = truth_file.load(TRUTH)
    assert t.without_friction().viscous == (0.0, 0.0, 0.0)
    assert t.without_friction().coulomb == (0.0, 0.0, 0.0)
    assert t.without_limits().limits_enabled is False
    assert t.limits_enabled is True
    quiet = t.without_noise()
    assert quiet.velocity_noise_std == 0.0 and quiet.torque_noise_std == 0.0
    # The lag is no noise: it stays.
    assert quiet.velocity_lag == t.velocity_lag > 0
    assert dataclasses.replace(quiet, velocity_noise_std=t.velocity_noise_std,
                               torque_noise_std=t.torque_noise_std) == t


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


@pytest.mark.parametrize("key", SENSOR_KEYS)
def test_every_sensor_key_is_required(key):
    with pytest.raises(TruthError, match=f"truth file t.toml: missing key `sensors.{key}`"):
        parse("\n".join(line for line in TEXT.splitlines() if not line.startswith(f"{key} =")))


@pytest.mark.parametrize("key", SENSOR_KEYS)
@pytest.mark.parametrize("value, shown", [("-0.5", "-0.5"), ("nan", "nan"), ("inf", "inf"), ('"0.1"', "'0.1'"),
                                          ("true", "True")])
def test_every_sensor_key_is_a_finite_number_at_least_zero(key, value, shown):
    lines = [f"{key} = {value}" if line.startswith(f"{key} =") else line for line in TEXT.splitlines()]
    text = "\n".join(lines)
    assert text != TEXT
    with pytest.raises(TruthError, match=rf"truth file t.toml: `sensors.{key}` is {shown}, "
                                         r"expected a finite number >= 0"):
        parse(text)


@pytest.mark.parametrize("key", SENSOR_KEYS)
def test_every_sensor_key_may_be_zero(key):
    lines = [f"{key} = 0" if line.startswith(f"{key} =") else line for line in TEXT.splitlines()]
    assert getattr(parse("\n".join(lines)), key) == 0.0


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
