"""The robot as configured: `RobotSpec` (joints, limits, speeds, flange, OPW, collision `Shape`s).

The fixed description read from `config/robot.toml` (`RobotSpec.from_dict`), which both the
kinematics (`twin.robot.Robot`) and the URDF text (`twin.urdf.urdf_from_spec`) are built from.
Angles [rad], speeds [rad/s], lengths [m]; the config gives degrees where its keys say `_deg`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from twin import opw
from twin.config_values import float_list
from twin.errors import ConfigError
from twin.geometry import frame_from_z, rpy_to_matrix, transform

__all__ = ["Shape", "RobotSpec"]


@dataclass(frozen=True)
class Shape:
    """A collision primitive of a link, in the link's joint frame.

    `size`: box [sx, sy, sz]; cylinder [radius, length] centred at `position`, along `axis`.
    """

    name: str
    kind: str  # "box" | "cylinder"
    size: tuple[float, ...]
    position: tuple[float, float, float]
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)

    def T_link_shape(self) -> np.ndarray:
        """The primitive's own frame in its link frame (a cylinder's z runs along `axis`)."""
        R = frame_from_z(self.axis) if self.kind == "cylinder" else np.eye(3)
        return transform(R, self.position)




def _shape(d: Mapping[str, Any], where: str) -> Shape:
    if "box" in d:
        kind, size = "box", float_list(d, "box", n=3, where=where)
    elif "cylinder" in d:
        kind, size = "cylinder", float_list(d, "cylinder", n=2, where=where)
    else:
        raise ConfigError(where, "a shape needs `box = [sx, sy, sz]` or `cylinder = [radius, length]`")
    if min(size) <= 0:
        raise ConfigError(where, f"shape sizes must be positive, got {list(size)}")
    axis = float_list(d, "axis", n=3, where=where) if "axis" in d else (0.0, 0.0, 1.0)
    if np.linalg.norm(axis) < 1e-9:
        raise ConfigError(where, "axis must not be the zero vector")
    axis = tuple(float(a) for a in np.asarray(axis) / np.linalg.norm(axis))
    return Shape(str(d.get("name", kind)), kind, size, float_list(d, "position", n=3, where=where), axis)  # type: ignore[arg-type]


@dataclass(frozen=True)
class RobotSpec:
    """The robot as configured: 6 revolute joints, limits [rad], speeds [rad/s], flange, OPW, shapes."""

    name: str
    joint_names: tuple[str, ...]
    axes: tuple[tuple[float, float, float], ...]
    origins: tuple[tuple[float, float, float], ...]  # joint position in the previous joint frame [m]
    lower: tuple[float, ...]  # [rad]
    upper: tuple[float, ...]  # [rad]
    max_speed: tuple[float, ...]  # [rad/s]
    flange_position: tuple[float, float, float]  # tool0 in link_6 [m]
    flange_rpy: tuple[float, float, float]  # [rad]
    opw: opw.OpwParams
    shapes: Mapping[str, tuple[Shape, ...]]  # link name -> collision primitives
    accel_ramp_s: float = 0.25  # [s] time to reach full speed in `joint_trajectory`

    @property
    def link_names(self) -> tuple[str, ...]:
        return tuple(f"link_{i + 1}" for i in range(len(self.joint_names)))

    def T_link6_flange(self) -> np.ndarray:
        return transform(rpy_to_matrix(self.flange_rpy), self.flange_position)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "robot.toml") -> RobotSpec:
        """Read the `robot.toml` table; raise `ConfigError` saying what is wrong."""
        if not d:
            raise ConfigError(where, "the robot configuration is empty (no robot.toml?)")
        joints = d.get("joints")
        if not isinstance(joints, list) or len(joints) != 6:
            raise ConfigError(where, "need exactly 6 [[joints]] tables, joint 1 to 6")
        names, axes, origins, lower, upper, speed = [], [], [], [], [], []
        for i, j in enumerate(joints):
            w = f"{where} [[joints]][{i}]"
            if not isinstance(j, Mapping):
                raise ConfigError(w, "a joint is a table: name, axis, origin, limits_deg, max_speed_deg_s")
            names.append(str(j.get("name", f"joint_{i + 1}")))
            ax = np.asarray(float_list(j, "axis", n=3, where=w))
            if np.linalg.norm(ax) < 1e-9:
                raise ConfigError(w, "axis must not be the zero vector")
            axes.append(tuple(float(a) for a in ax / np.linalg.norm(ax)))
            origins.append(float_list(j, "origin", n=3, where=w))
            lo, hi = float_list(j, "limits_deg", n=2, where=w)
            if not lo < hi:
                raise ConfigError(w, f"limits_deg must be [lower, upper] with lower < upper, got {[lo, hi]}")
            lower.append(np.radians(lo))
            upper.append(np.radians(hi))
            try:
                v = float(j["max_speed_deg_s"])
            except (KeyError, TypeError, ValueError):
                raise ConfigError(w, "max_speed_deg_s must be a positive number") from None
            if v <= 0:
                raise ConfigError(w, f"max_speed_deg_s must be positive, got {v}")
            speed.append(np.radians(v))
        if len(set(names)) != 6:
            raise ConfigError(where, f"joint names must be distinct, got {names}")
        fl = d.get("flange", {})
        if not isinstance(fl, Mapping):
            raise ConfigError(where, "[flange] must be a table with position and rpy_deg")
        fl = {"position": fl.get("position", (0.0, 0.0, 0.0)), "rpy_deg": fl.get("rpy_deg", (0.0, 0.0, 0.0))}
        links = d.get("links", {})
        if not isinstance(links, Mapping):
            raise ConfigError(where, "[links] must be a table of link tables")
        valid_links = {"base_link", "tool0", *(f"link_{i + 1}" for i in range(6))}
        shapes: dict[str, tuple[Shape, ...]] = {}
        for link, t in links.items():
            if not isinstance(t, Mapping) or not isinstance(t.get("shapes", []), list):
                raise ConfigError(
                    f"{where} [links.{link}]", "needs `shapes = [ {box = ...} | {cylinder = ...} ]`"
                )
            if link not in valid_links:
                raise ConfigError(f"{where} [links.{link}]", f"unknown link; valid: {sorted(valid_links)}")
            shapes[link] = tuple(
                _shape(s, f"{where} [links.{link}].shapes[{k}]") for k, s in enumerate(t.get("shapes", []))
            )
        ramp = float(d.get("accel_ramp_s", 0.25))
        if ramp < 0:
            raise ConfigError(where, f"accel_ramp_s must be >= 0, got {ramp}")
        return cls(
            name=str(d.get("name", "robot")),
            joint_names=tuple(names),
            axes=tuple(axes),  # type: ignore[arg-type]
            origins=tuple(origins),  # type: ignore[arg-type]
            lower=tuple(float(x) for x in lower),
            upper=tuple(float(x) for x in upper),
            max_speed=tuple(float(x) for x in speed),
            flange_position=float_list(fl, "position", n=3, where=f"{where} [flange]"),  # type: ignore[arg-type]
            flange_rpy=tuple(float(np.radians(a)) for a in float_list(fl, "rpy_deg", n=3, where=f"{where} [flange]")),  # type: ignore[arg-type]
            opw=opw.OpwParams.from_dict(d.get("opw", {}), f"{where} [opw]"),
            shapes=shapes,
            accel_ramp_s=ramp,
        )
