"""`report.json` of `finishing-cell optimise` (CONTRACT.md section 6) and the contract's check.

    {"robot": "irb2400-16", "shoe_in_flange": {"position", "quaternion"},
     "paths": [{"path", "tool", "feasible", "reason", "joint_travel", "min_clearance",
                "min_manipulability", "points": [{"target", "normal", "joints",
                "tcp": {"position", "quaternion"}}], ...}]}

`target` and `normal` are in the shoe's frame (`normal` is the outward direction the
tool's axis must be against: the surface normal, or the normal turned by the template's
roll and pitch when it has them); `tcp` is the contact frame actually used (for a
roller with the variable TCP, the point on the circumference), in the base frame, z out
of the tool towards the shoe, moved by the pressing depth. Beside the contract's keys
each path carries `step_index`, `step`, `module`, `method`, `depth_mm`, `speed_mm_s`,
`duration_s`, `contact_angles_deg` and `contact_depths_mm` (how deep the shoe lies in a roller's
felt at each point, `twin.optimiser.penetration`; null on other tools); a point out of reach has `joints: null`.
Numbers are rounded to what they mean (0.1 um, 1e-9 rad); non-finite figures are null.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from twin.geometry import Pose, matrix_to_quat, quat_to_matrix
from twin.optimiser.path_result import PathResult
from twin.robot import Robot

__all__ = ["path_entry", "shoe_report", "check_report"]


def _num(x: float, digits: int) -> float | None:
    x = float(x)
    return round(x, digits) if math.isfinite(x) else None


def _vec(v: np.ndarray, digits: int) -> list[float | None]:
    return [_num(x, digits) for x in v]


def path_entry(r: PathResult) -> dict[str, Any]:
    points = []
    for i in range(len(r.targets)):
        q = r.q[i]
        T = r.tcp[i]
        points.append({
            "target": _vec(r.targets[i], 7),
            "normal": _vec(r.normals[i], 9),
            "joints": None if not np.all(np.isfinite(q)) else _vec(q, 9),
            "tcp": {"position": _vec(T[:3, 3], 7), "quaternion": _vec(matrix_to_quat(T[:3, :3]), 9)},
        })
    return {
        "path": r.path,
        "tool": r.tool,
        "feasible": bool(r.feasible),
        "reason": r.reason,
        "joint_travel": _num(r.joint_travel, 6),
        "min_clearance": _num(r.min_clearance, 6),
        "min_manipulability": _num(r.min_manipulability, 6),
        "points": points,
        "step_index": r.step_index,
        "step": r.step,
        "module": r.module,
        "method": r.method,
        "depth_mm": _num(r.depth_m * 1000.0, 4),
        "speed_mm_s": _num(r.speed_mm_s, 3),
        "duration_s": _num(r.duration_s, 4),
        "contact_angles_deg": _vec(np.degrees(r.contact_angles), 4),
        "contact_depths_mm": None if r.contact_depths_m is None else _vec(r.contact_depths_m * 1000.0, 4),
    }


def shoe_report(robot_name: str, shoe_in_flange: Pose, results: Sequence[PathResult]) -> dict[str, Any]:
    return {
        "robot": robot_name,
        "shoe_in_flange": {"position": list(shoe_in_flange.position), "quaternion": list(shoe_in_flange.quaternion)},
        "paths": [path_entry(r) for r in results],
    }


def check_report(
    report: dict[str, Any], robot: Robot, position_tol_m: float = 0.0005, angle_tol_deg: float = 1.0
) -> list[str]:
    """The contract's check of every feasible path, with pinocchio's forward kinematics.

    FK(joints) composed with `shoe_in_flange` must put `target` on `tcp.position` within
    0.5 mm and turn `normal` against the tcp's z axis within 1 degree, every joint inside
    its limits. Returns one line a failing point (empty: the report passes).
    """
    sif = report["shoe_in_flange"]
    T_fs = Pose(tuple(sif["position"]), tuple(sif["quaternion"])).matrix()  # type: ignore[arg-type]
    out = []
    for p in report["paths"]:
        if not p["feasible"]:
            continue
        for i, pt in enumerate(p["points"]):
            where = f"{p['path']} on {p['tool']} point {i + 1}"
            q = pt["joints"]
            if q is None:
                out.append(f"{where}: no joints")
                continue
            if not robot.within_limits(q):
                out.append(f"{where}: joints outside their limits")
            T_bs = robot.fk(q) @ T_fs
            target = T_bs[:3, :3] @ np.asarray(pt["target"]) + T_bs[:3, 3]
            err = float(np.linalg.norm(target - np.asarray(pt["tcp"]["position"])))
            z = quat_to_matrix(pt["tcp"]["quaternion"])[:, 2]
            c = float(np.clip(-(T_bs[:3, :3] @ np.asarray(pt["normal"])) @ z, -1.0, 1.0))
            ang = math.degrees(math.acos(c))
            if err > position_tol_m:
                out.append(f"{where}: target {err * 1000:.3f} mm from the tcp")
            if ang > angle_tol_deg:
                out.append(f"{where}: normal {ang:.3f} deg off the tcp's z axis")
    return out
