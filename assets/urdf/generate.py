#!/usr/bin/env python3
"""Writes a1_nominal.urdf and a1_2022.urdf (trunk + four legs, no meshes) from the documented
numbers (docs/a1-leg-model.md). Front-right values are mirrored: left legs negate y, rear hips
negate x (as Unitree's xacro does). Run from anywhere: python3 assets/urdf/generate.py"""

from pathlib import Path

HERE = Path(__file__).resolve().parent

# (mass, com xyz, ixx, ixy, ixz, iyy, iyz, izz) for the FR leg.
SETS = {
    "nominal": {
        "hip": (0.696, (-0.003311, -0.000635, 3.1e-05),
                (4.69246e-4, 9.409e-6, -3.42e-7, 8.0749e-4, 4.66e-7, 5.52929e-4)),
        "thigh": (1.013, (-0.003237, 0.022327, -0.027326),
                  (5.529065e-3, -4.825e-6, 3.43869e-4, 5.139339e-3, -2.2448e-5, 1.367788e-3)),
        "calf": (0.166, (0.006435, 0.0, -0.107388),
                 (2.997972e-3, 0.0, -1.41163e-4, 3.014022e-3, 0.0, 3.2426e-5)),
    },
    "2022": {
        "hip": (0.595, (-0.003875, -0.001622, 4.2e-05),
                (4.02747e-4, 8.709e-6, -2.97e-7, 6.91123e-4, 5.45e-7, 4.87919e-4)),
        "thigh": (0.888, (-0.003574, 0.019529, -0.030323),
                  (5.251806e-3, 2.168e-6, 3.46889e-4, 5.000475e-3, 2.8174e-5, 1.1102e-3)),
        "calf": (0.151, (0.007105, -0.000239, -0.096933),
                 (2.344758e-3, 0.0, -1.41275e-4, 2.360755e-3, 0.0, 3.1158e-5)),
    },
}
FOOT = (0.06, (0.0, 0.0, 0.0), (9.6e-6, 0.0, 0.0, 9.6e-6, 0.0, 9.6e-6))
# Trunk inertial of Unitree's committed URDF (example-robot-data a1.urdf).
TRUNK = (6.0, (0.0, 0.0041, -0.0005), (0.0158533, -3.66e-05, -6.11e-05, 0.0377999, -2.75e-05, 0.0456542))
LIMITS = {
    "hip": (-0.8028514559173915, 0.8028514559173915),
    "thigh": (-1.0471975511965976, 4.1887902047863905),
    "calf": (-2.6965336943312392, -0.9162978572970231),
}
LEGS = ["FR", "FL", "RR", "RL"]


def fmt(x):
    return repr(float(x)) if x != 0 else "0"


def mirrored(inertial, sx, sy):
    """Mirror a link's inertial: sx = -1 negates x, sy = -1 negates y."""
    m, (cx, cy, cz), (ixx, ixy, ixz, iyy, iyz, izz) = inertial
    return (m, (sx * cx, sy * cy, cz), (ixx, sx * sy * ixy, sx * ixz, iyy, sy * iyz, izz))


def inertial_xml(inertial):
    m, c, (ixx, ixy, ixz, iyy, iyz, izz) = inertial
    return (
        "    <inertial>\n"
        f'      <origin rpy="0 0 0" xyz="{fmt(c[0])} {fmt(c[1])} {fmt(c[2])}"/>\n'
        f'      <mass value="{fmt(m)}"/>\n'
        f'      <inertia ixx="{fmt(ixx)}" ixy="{fmt(ixy)}" ixz="{fmt(ixz)}" iyy="{fmt(iyy)}" '
        f'iyz="{fmt(iyz)}" izz="{fmt(izz)}"/>\n'
        "    </inertial>\n"
    )


def link(name, inertial):
    return f'  <link name="{name}">\n{inertial_xml(inertial)}  </link>\n'


def joint(name, kind, parent, child, xyz, axis=None, limits=None):
    out = f'  <joint name="{name}" type="{kind}">\n'
    out += f'    <origin rpy="0 0 0" xyz="{fmt(xyz[0])} {fmt(xyz[1])} {fmt(xyz[2])}"/>\n'
    out += f'    <parent link="{parent}"/>\n    <child link="{child}"/>\n'
    if axis:
        out += f'    <axis xyz="{axis}"/>\n'
    if limits:
        out += (f'    <limit effort="33.5" lower="{fmt(limits[0])}" upper="{fmt(limits[1])}" '
                f'velocity="21"/>\n')
    return out + "  </joint>\n"


def robot(set_name):
    params = SETS[set_name]
    out = ['<?xml version="1.0" ?>\n',
           f"<!-- Unitree A1, fixed trunk, inertial set '{set_name}' (docs/a1-leg-model.md); "
           "written by assets/urdf/generate.py -->\n",
           f'<robot name="a1_{set_name}">\n', link("trunk", TRUNK)]
    for leg in LEGS:
        sx = 1.0 if leg[0] == "F" else -1.0
        sy = 1.0 if leg[1] == "L" else -1.0
        out.append(joint(f"{leg}_hip_joint", "revolute", "trunk", f"{leg}_hip",
                         (sx * 0.1805, sy * 0.047, 0.0), "1 0 0", LIMITS["hip"]))
        out.append(link(f"{leg}_hip", mirrored(params["hip"], sx, -sy)))
        out.append(joint(f"{leg}_thigh_joint", "revolute", f"{leg}_hip", f"{leg}_thigh",
                         (0.0, sy * 0.0838, 0.0), "0 1 0", LIMITS["thigh"]))
        out.append(link(f"{leg}_thigh", mirrored(params["thigh"], 1.0, -sy)))
        out.append(joint(f"{leg}_calf_joint", "revolute", f"{leg}_thigh", f"{leg}_calf",
                         (0.0, 0.0, -0.2), "0 1 0", LIMITS["calf"]))
        out.append(link(f"{leg}_calf", mirrored(params["calf"], 1.0, -sy)))
        out.append(joint(f"{leg}_foot_fixed", "fixed", f"{leg}_calf", f"{leg}_foot",
                         (0.0, 0.0, -0.2)))
        out.append(link(f"{leg}_foot", FOOT))
    out.append("</robot>\n")
    return "".join(out)


if __name__ == "__main__":
    for set_name, file in [("nominal", "a1_nominal.urdf"), ("2022", "a1_2022.urdf")]:
        (HERE / file).write_text(robot(set_name))
