"""The MuJoCo model of A1 legs hanging from a fixed trunk, built from the project's URDF.

The URDF is reduced to the trunk and the chosen legs (any set of the four; the others are
removed: with the trunk welded to the world a leg's dynamics do not depend on any other leg),
visual and collision geometry are dropped (the emulated legs touch nothing, not each other
nor the trunk, as in mock-motor; contacts are switched off as well), and MuJoCo fuses the
fixed joints (foot into calf, shoulder into hip, trunk into the world). Each leg is then its
own kinematic tree rooted at the world, built from its own joints and links of the URDF
(the rear legs are mirrored there, as Unitree's URDF has them, and as mock-motor reads them),
so each leg of a many-leg model has exactly the dynamics of the one-leg model of that leg.
Torque motors (ctrlrange +-torque_limit) drive the joints; armature, viscous damping and,
with the "frictionloss" friction model, dry friction come from the truth file. MuJoCo's own
joint limits are switched off: the hard stops are mock-motor's penalty spring-damper,
applied by the simulation (see leg.py).

Joint, degree of freedom and actuator k are the same: 3 per leg, the legs in LEGS order
(FR, FL, RR, RL), hip, thigh, calf within a leg.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from .truth import Truth

LEGS = ("FR", "FL", "RR", "RL")
JOINTS = ("hip", "thigh", "calf")


class ModelError(ValueError):
    """The URDF cannot give the requested legs."""


def parse_legs(text: str) -> tuple[str, ...]:
    """A set of legs as mock-motor's --legs reads it: "all", or leg names separated by commas
    (case-insensitive, e.g. "rl,FR"). In leg order, each leg once."""
    if text.strip().lower() == "all":
        return LEGS
    names = [part.strip().upper() for part in text.split(",")]
    for name in names:
        if name not in LEGS:
            raise ModelError(f"unknown leg {name!r} in {text!r}, expected all or names of {', '.join(LEGS)}")
    return tuple(leg for leg in LEGS if leg in names)


def leg_set(legs: str | Iterable[str]) -> tuple[str, ...]:
    """One leg's name or a collection of names as a set in leg order; an unknown name or no
    leg at all is refused."""
    names = [legs] if isinstance(legs, str) else list(legs)
    for name in names:
        if name not in LEGS:
            raise ModelError(f"unknown leg {name!r}, expected one of {', '.join(LEGS)}")
    if not names:
        raise ModelError("no leg to simulate")
    return tuple(leg for leg in LEGS if leg in names)


@dataclass
class LegModel:
    """The compiled model of the legs `legs`; joint k (3 per leg, in leg order) is degree of
    freedom k and actuator k, its limits lower[k], upper[k]."""

    model: mujoco.MjModel
    legs: tuple[str, ...]
    joint_names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray


def reduced_urdf(urdf_text: str, legs: str | Iterable[str], origin: str = "URDF") -> str:
    """The URDF with only the non-leg links and the chosen legs, and no geometry. The legs'
    links and joints are put in leg order, so that MuJoCo numbers their joints that way."""
    keep = leg_set(legs)
    try:
        root = ET.fromstring(urdf_text)
    except ET.ParseError as e:
        raise ModelError(f"{origin} is not valid XML: {e}") from None
    if root.tag != "robot":
        raise ModelError(f"{origin}: root element is <{root.tag}>, expected <robot>")
    others = tuple(f"{o}_" for o in LEGS if o not in keep)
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

    def leg_rank(el: ET.Element) -> int:
        """-1 for the trunk's parts, else the leg's place in LEGS (a stable sort keeps the
        URDF's order within each)."""
        name = el.get("name", "")
        return next((i for i, leg in enumerate(LEGS) if name.startswith(f"{leg}_")), -1)

    elements = list(root)
    for el in elements:
        root.remove(el)
    root.extend(sorted(elements, key=leg_rank))
    names = {j.get("name") for j in root.findall("joint")}
    missing = [f"{leg}_{j}_joint" for leg in keep for j in JOINTS if f"{leg}_{j}_joint" not in names]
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


def build(truth: Truth, legs: str | Iterable[str] = "FR", friction_model: str = "frictionloss",
          implicit_damping: bool = False) -> LegModel:
    """Compiles the legs `legs` (one leg's name or several) on the welded trunk.
    friction_model "frictionloss" is MuJoCo's dry-friction constraint; "smooth" leaves dry
    friction to the simulation (mock-motor's tanh law, leg.py)."""
    if friction_model not in FRICTION_MODELS:
        raise ModelError(f"unknown friction model {friction_model!r}, expected one of {', '.join(FRICTION_MODELS)}")
    legs = leg_set(legs)
    urdf = Path(truth.urdf)
    try:
        text = urdf.read_text()
    except OSError as e:
        raise ModelError(f"cannot read URDF {urdf}: {e.strerror}") from None
    spec = mujoco.MjSpec.from_string(reduced_urdf(text, legs, str(urdf)))
    names = tuple(f"{leg}_{j}_joint" for leg in legs for j in JOINTS)

    spec.option.timestep = truth.integrator_dt
    spec.option.integrator = (
        mujoco.mjtIntegrator.mjINT_RK4 if truth.integrator_kind == "rk4" else mujoco.mjtIntegrator.mjINT_EULER
    )
    spec.option.gravity = [0.0, 0.0, -9.81]
    # mock-motor integrates viscous friction explicitly; MuJoCo's Euler treats joint damping
    # implicitly unless told not to.
    if not implicit_damping:
        spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_EULERDAMP
    # No geometry is left, so nothing could collide; switched off so that it stays so (no leg
    # touches another or the trunk, as in mock-motor, whose legs are separate plants).
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT

    limits = []
    for i, name in enumerate(names):
        joint = spec.joint(name)
        if joint is None:
            raise ModelError(f"{urdf}: joint {name} missing after compilation")
        limits.append(tuple(joint.range))
        j = i % 3  # the truth's per-joint values hold for every leg
        joint.armature = truth.armature[j]
        joint.damping = [truth.viscous[j], 0.0, 0.0]  # linear term only
        joint.frictionloss = truth.coulomb[j] if friction_model == "frictionloss" else 0.0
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
        for leg in legs:
            calf = spec.body(f"{leg}_calf")
            payload = calf.add_body()
            payload.name = f"{leg}_payload"
            payload.pos = _foot_offset(text, leg)
            payload.mass = truth.payload_mass
            payload.inertia = [1e-9, 1e-9, 1e-9]
            payload.explicitinertial = True

    model = spec.compile()
    what = f"the reduced {'+'.join(legs)} {'leg' if len(legs) == 1 else 'legs'}"
    if model.nv != len(names):
        raise ModelError(f"{urdf}: {what} has {model.nv} degrees of freedom, expected {len(names)}")
    for i, name in enumerate(names):
        jid = model.joint(name).id
        if model.jnt_dofadr[jid] != i or model.jnt_qposadr[jid] != i:
            raise ModelError(f"{urdf}: joint {name} is not degree of freedom {i}")
        # Each leg hangs from the welded trunk (the world) as its own tree.
        if i % 3 == 0 and model.body_parentid[model.jnt_bodyid[jid]] != 0:
            raise ModelError(f"{urdf}: joint {name} does not hang from the fixed trunk")
    lower = np.array([lo for lo, _ in limits])
    upper = np.array([hi for _, hi in limits])
    return LegModel(model, legs, names, lower, upper)
