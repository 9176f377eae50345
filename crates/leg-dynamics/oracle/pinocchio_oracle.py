#!/usr/bin/env python3
"""Reference values for leg-dynamics from Pinocchio (pin==4.1.0).

Loads the URDF (ours and Unitree's from example-robot-data), reduces it to one 3-DoF leg with
buildReducedModel and evaluates, at fixed states within the joint limits: M, g, C, C qdot,
RNEA, ABA under zero torque, K, U, momentum, foot position and Jacobian, and the torque and
energy regressors with Pinocchio's dynamic parameters. Writes pinocchio_reference.json next to
this file (or to the path given as the first argument).

Run with the project venv: .venv/bin/python crates/leg-dynamics/oracle/pinocchio_oracle.py
"""

import json
import sys
import sysconfig
from pathlib import Path

import numpy as np
import pinocchio as pin

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[2]
ERD_A1 = "cmeel.prefix/share/example-robot-data/robots/a1_description/urdf/a1.urdf"
LEGS = ["FR", "FL", "RR", "RL"]
N_STATES = 20
SEED = 20240611


def urdf_path(source):
    if source == "example-robot-data":
        return Path(sysconfig.get_paths()["purelib"]) / ERD_A1
    return ROOT / source


def leg_model(path, leg):
    full = pin.buildModelFromUrdf(str(path))
    keep = [f"{leg}_hip_joint", f"{leg}_thigh_joint", f"{leg}_calf_joint"]
    lock = [full.getJointId(n) for n in full.names[1:] if n not in keep]
    reduced = pin.buildReducedModel(full, lock, pin.neutral(full))
    names = list(reduced.names[1:])
    if names != keep:
        raise RuntimeError(f"reduced model joints {names}, expected {keep}")
    return reduced


def states(model, rng):
    lo, hi = model.lowerPositionLimit, model.upperPositionLimit
    out = []
    for k in range(N_STATES):
        if k == 0:
            # At rest in the middle of the range: gravity only.
            q, v, a = (lo + hi) / 2, np.zeros(3), np.zeros(3)
        else:
            q = lo + (hi - lo) * rng.uniform(0.02, 0.98, 3)
            v = rng.uniform(-8.0, 8.0, 3)
            a = rng.uniform(-40.0, 40.0, 3)
        out.append((q, v, a))
    return out


def evaluate(model, leg, q, v, a):
    data = model.createData()
    m = pin.crba(model, data, q)
    m = np.triu(m) + np.triu(m, 1).T
    g = pin.computeGeneralizedGravity(model, data, q).copy()
    nle = pin.nonLinearEffects(model, data, q, v).copy()
    c = pin.computeCoriolisMatrix(model, data, q, v).copy()
    tau = pin.rnea(model, data, q, v, a).copy()
    ddq_free = pin.aba(model, data, q, v, np.zeros(3)).copy()
    kinetic = pin.computeKineticEnergy(model, data, q, v)
    potential = pin.computePotentialEnergy(model, data, q)
    y = pin.computeJointTorqueRegressor(model, data, q, v, a).copy()
    phi_k = pin.computeKineticEnergyRegressor(model, data, q, v).copy()
    phi_u = pin.computePotentialEnergyRegressor(model, data, q).copy()
    foot = model.getFrameId(f"{leg}_foot")
    pin.framesForwardKinematics(model, data, q)
    foot_pos = data.oMf[foot].translation.copy()
    jac = pin.computeFrameJacobian(model, data, q, foot, pin.LOCAL_WORLD_ALIGNED)[:3, :]
    return {
        "q": q.tolist(),
        "dq": v.tolist(),
        "ddq": a.tolist(),
        "mass_matrix": m.tolist(),
        "gravity": g.tolist(),
        "coriolis_matrix": c.tolist(),
        "coriolis": (nle - g).tolist(),
        "inverse_dynamics": tau.tolist(),
        "forward_dynamics": ddq_free.tolist(),
        "kinetic_energy": float(kinetic),
        "potential_energy": float(potential),
        "momentum": (m @ v).tolist(),
        "foot_position": foot_pos.tolist(),
        "foot_jacobian": np.asarray(jac).tolist(),
        "torque_regressor": y.tolist(),
        "kinetic_energy_regressor": np.asarray(phi_k).ravel().tolist(),
        "potential_energy_regressor": np.asarray(phi_u).ravel().tolist(),
    }


def main():
    out_path = Path(sys.argv[1]) if len(sys.argv) > 1 else HERE / "pinocchio_reference.json"
    cases = [("assets/urdf/a1_nominal.urdf", leg) for leg in LEGS]
    cases += [("assets/urdf/a1_2022.urdf", "FR"), ("assets/urdf/a1_2022.urdf", "RL")]
    cases += [("example-robot-data", "FR"), ("example-robot-data", "RL")]
    rng = np.random.default_rng(SEED)
    models = []
    for source, leg in cases:
        model = leg_model(urdf_path(source), leg)
        theta = np.concatenate([model.inertias[i].toDynamicParameters() for i in (1, 2, 3)])
        models.append({
            "urdf": source,
            "leg": leg,
            "gravity": float(-model.gravity.linear[2]),
            "params_full10": theta.tolist(),
            "lower_limits": model.lowerPositionLimit.tolist(),
            "upper_limits": model.upperPositionLimit.tolist(),
            "states": [evaluate(model, leg, q, v, a) for q, v, a in states(model, rng)],
        })
    doc = {
        "generator": "crates/leg-dynamics/oracle/pinocchio_oracle.py",
        "pinocchio_version": pin.__version__,
        "conventions": "body frames = joint frames; params per body [m, m cx, m cy, m cz, "
                       "Ixx, Ixy, Iyy, Ixz, Iyz, Izz] about the joint origin; coriolis = "
                       "nonLinearEffects - gravity; forward_dynamics under zero torque",
        "models": models,
    }
    # One model per line keeps diffs readable and the file small.
    text = json.dumps(doc, separators=(",", ":")).replace('{"urdf"', '\n{"urdf"')
    out_path.write_text(text + "\n")


if __name__ == "__main__":
    main()
