"""URDF text of the robot, generated from its `RobotSpec`.

Links `base_link`, `link_1` .. `link_6` and `tool0` (the flange frame, fixed to
`link_6`); revolute joints `joint_1` .. `joint_6` with their limits [rad] and velocities
[rad/s]. Each link carries its collision primitives twice, as `<visual>` and as
`<collision>`; cylinders are turned so that their URDF z axis runs along the configured
axis. The text loads in pinocchio (`pin.buildModelFromXML`) and in PyBullet (`loadURDF`
of a temporary file).
"""

from __future__ import annotations

from xml.sax.saxutils import quoteattr

import numpy as np

from twin.geometry import matrix_to_rpy, rpy_to_matrix
from twin.robot_spec import RobotSpec, Shape

__all__ = ["urdf_from_spec", "matrix_to_rpy", "rpy_to_matrix"]

# Rough link masses [kg] for PyBullet's dynamics (the kinematics never use them).
_MASS_KG = {"base_link": 150.0, "link_1": 90.0, "link_2": 40.0, "link_3": 30.0, "link_4": 10.0, "link_5": 3.0,
            "link_6": 0.5}


def _f(v: float) -> str:
    return f"{float(v):.17g}"


def _vec(v: tuple[float, ...] | np.ndarray) -> str:
    return " ".join(_f(x) for x in v)


def _geometry(s: Shape) -> str:
    if s.kind == "box":
        return f'<box size="{_vec(s.size)}"/>'
    return f'<cylinder radius="{_f(s.size[0])}" length="{_f(s.size[1])}"/>'


def _shape_xml(s: Shape) -> list[str]:
    T = s.T_link_shape()
    origin = f'<origin xyz="{_vec(T[:3, 3])}" rpy="{_vec(matrix_to_rpy(T[:3, :3]))}"/>'
    geom = _geometry(s)
    return [
        f"    <visual name={quoteattr(s.name)}>{origin}<geometry>{geom}</geometry>"
        '<material name="abb-orange"><color rgba="0.95 0.45 0.05 1"/></material></visual>',
        f"    <collision name={quoteattr(s.name)}>{origin}<geometry>{geom}</geometry></collision>",
    ]


def _inertial(link: str, shapes: tuple[Shape, ...]) -> str:
    mass = _MASS_KG.get(link, 0.01)
    c = np.mean([s.position for s in shapes], axis=0) if shapes else np.zeros(3)
    i = max(mass * 0.01, 1e-5)
    return (
        f'    <inertial><origin xyz="{_vec(c)}" rpy="0 0 0"/><mass value="{_f(mass)}"/>'
        f'<inertia ixx="{_f(i)}" ixy="0" ixz="0" iyy="{_f(i)}" iyz="0" izz="{_f(i)}"/></inertial>'
    )


def urdf_from_spec(spec: RobotSpec) -> str:
    """The robot's URDF text."""
    lines = ['<?xml version="1.0"?>', f"<robot name={quoteattr(spec.name)}>"]
    links = ("base_link", *spec.link_names, "tool0")
    for link in links:
        shapes = spec.shapes.get(link, ())
        lines.append(f"  <link name={quoteattr(link)}>")
        lines.append(_inertial(link, shapes))  # every link, base too (PyBullet warns without)
        for s in shapes:
            lines.extend(_shape_xml(s))
        lines.append("  </link>")
    parent = "base_link"
    for i, name in enumerate(spec.joint_names):
        child = spec.link_names[i]
        lines += [
            f'  <joint name={quoteattr(name)} type="revolute">',
            f"    <parent link={quoteattr(parent)}/><child link={quoteattr(child)}/>",
            f'    <origin xyz="{_vec(spec.origins[i])}" rpy="0 0 0"/>',
            f'    <axis xyz="{_vec(spec.axes[i])}"/>',
            f'    <limit lower="{_f(spec.lower[i])}" upper="{_f(spec.upper[i])}" '
            f'velocity="{_f(spec.max_speed[i])}" effort="1000"/>',
            "  </joint>",
        ]
        parent = child
    Tf = spec.T_link6_flange()
    lines += [
        '  <joint name="joint_6-tool0" type="fixed">',
        f'    <parent link={quoteattr(parent)}/><child link="tool0"/>',
        f'    <origin xyz="{_vec(Tf[:3, 3])}" rpy="{_vec(matrix_to_rpy(Tf[:3, :3]))}"/>',
        "  </joint>",
        "</robot>",
    ]
    return "\n".join(lines) + "\n"
