"""The MuJoCo model of one A1 leg hanging from a fixed trunk, built from the project's URDF.

The URDF is reduced to the trunk and the chosen leg (the other three legs are removed: with
the trunk welded to the world they do not affect the leg's dynamics), visual and collision
geometry are dropped (the emulated leg touches nothing, as in mock-motor), and MuJoCo fuses
the fixed joints (foot into calf, shoulder into hip, trunk into the world). Torque motors
(ctrlrange +-torque_limit) drive the three joints; armature, viscous damping and, with the
"frictionloss" friction model, dry friction come from the truth file. MuJoCo's own joint
limits are switched off: the hard stops are mock-motor's penalty spring-damper, applied by
the simulation (see leg.py).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from .truth import Truth

LEGS = ("FR", "FL", "RR", "RL")
JOINTS = ("hip", "thigh", "calf")


class ModelError(ValueError):
    """The URDF cannot give the requested leg."""


@dataclass
class LegModel:
    model: mujoco.MjModel
    leg: str
    joint_names: tuple[str, str, str]
    lower: np.ndarray
    upper: np.ndarray


def reduced_urdf(urdf_text: str, leg: str, origin: str = "URDF") -> str:
    """The URDF with only the non-leg links and the chosen leg, and no geometry."""
    if leg not in LEGS:
        raise ModelError(f"unknown leg {leg!r}, expected one of {', '.join(LEGS)}")
    try:
        root = ET.fromstring(urdf_text)
    except ET.ParseError as e:
        raise ModelError(f"{origin} is not valid XML: {e}") from None
    if root.tag != "robot":
        raise ModelError(f"{origin}: root element is <{root.tag}>, expected <robot>")
    others = tuple(f"{o}_" for o in LEGS if o != leg)
    removed_links = set()
    for link in list(root.findall("link")):
        name = link.get("name", "")
        if name.startswith(others):
            root.remove(link)
            removed_links.add(name)
            continue
        for tag in ("visual", "collision"):
            for el in link.findall(tag):
                link.remove(el)
    for joint in list(root.findall("joint")):
        parent = joint.find("parent")
        child = joint.find("child")
        linked = {el.get("link") for el in (parent, child) if el is not None}
        if linked & removed_links:
            root.remove(joint)
    for el in list(root):
        if el.tag not in ("link", "joint"):
            root.remove(el)
    names = {j.get("name") for j in root.findall("joint")}
    missing = [f"{leg}_{j}_joint" for j in JOINTS if f"{leg}_{j}_joint" not in names]
    if missing:
        raise ModelError(f"{origin} has no joint {', '.join(missing)}")
    # MuJoCo's URDF options: keep the URDF's inertias exactly, fuse the fixed joints.
    ext = ET.SubElement(root, "mujoco")
    ET.SubElement(ext, "compiler", fusestatic="true", discardvisual="true", balanceinertia="false")
    return ET.tostring(root, encoding="unicode")


FRICTION_MODELS = ("frictionloss", "smooth")


def _foot_offset(urdf_text: str, leg: str) -> list[float]:
    """Origin of the foot in the calf frame (where a payload sits)."""
    for joint in ET.fromstring(urdf_text).findall("joint"):
        child = joint.find("child")
        if child is not None and child.get("link") == f"{leg}_foot":
            origin = joint.find("origin")
            xyz = origin.get("xyz", "0 0 0") if origin is not None else "0 0 0"
            return [float(v) for v in xyz.split()]
    raise ModelError(f"URDF has no {leg}_foot link for the payload")


def build(truth: Truth, leg: str = "FR", friction_model: str = "frictionloss",
          implicit_damping: bool = False) -> LegModel:
    """Compiles the leg. friction_model "frictionloss" is MuJoCo's dry-friction constraint;
    "smooth" leaves dry friction to the simulation (mock-motor's tanh law, leg.py)."""
    if friction_model not in FRICTION_MODELS:
        raise ModelError(f"unknown friction model {friction_model!r}, expected one of {', '.join(FRICTION_MODELS)}")
    urdf = Path(truth.urdf)
    try:
        text = urdf.read_text()
    except OSError as e:
        raise ModelError(f"cannot read URDF {urdf}: {e.strerror}") from None
    spec = mujoco.MjSpec.from_string(reduced_urdf(text, leg, str(urdf)))
    names = tuple(f"{leg}_{j}_joint" for j in JOINTS)

    spec.option.timestep = truth.integrator_dt
    spec.option.integrator = (
        mujoco.mjtIntegrator.mjINT_RK4 if truth.integrator_kind == "rk4" else mujoco.mjtIntegrator.mjINT_EULER
    )
    spec.option.gravity = [0.0, 0.0, -9.81]
    # mock-motor integrates viscous friction explicitly; MuJoCo's Euler treats joint damping
    # implicitly unless told not to.
    if not implicit_damping:
        spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_EULERDAMP

    limits = []
    for i, name in enumerate(names):
        joint = spec.joint(name)
        if joint is None:
            raise ModelError(f"{urdf}: joint {name} missing after compilation")
        limits.append(tuple(joint.range))
        joint.armature = truth.armature[i]
        joint.damping = [truth.viscous[i], 0.0, 0.0]  # linear term only
        joint.frictionloss = truth.coulomb[i] if friction_model == "frictionloss" else 0.0
        joint.limited = mujoco.mjtLimited.mjLIMITED_FALSE
        act = spec.add_actuator()
        act.name = f"{name}_motor"
        act.target = name
        act.trntype = mujoco.mjtTrn.mjTRN_JOINT
        # force = ctrl + b0 + b1 q + b2 dq, clamped to the peak torque: the servo law itself
        # when b1 = -Kp, b2 = -Kd (leg.py sets them per period), plain torque when b = 0.
        act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        act.gainprm[0] = 1.0
        act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-truth.torque_limit, truth.torque_limit]

    if truth.payload_mass > 0.0:
        calf = spec.body(f"{leg}_calf")
        payload = calf.add_body()
        payload.name = f"{leg}_payload"
        payload.pos = _foot_offset(text, leg)
        payload.mass = truth.payload_mass
        payload.inertia = [1e-9, 1e-9, 1e-9]
        payload.explicitinertial = True

    model = spec.compile()
    if model.nv != 3:
        raise ModelError(f"{urdf}: the reduced {leg} leg has {model.nv} degrees of freedom, expected 3")
    for i, name in enumerate(names):
        if model.jnt_dofadr[model.joint(name).id] != i:
            raise ModelError(f"{urdf}: joint {name} is not degree of freedom {i}")
    lower = np.array([lo for lo, _ in limits])
    upper = np.array([hi for _, hi in limits])
    return LegModel(model, leg, names, lower, upper)
