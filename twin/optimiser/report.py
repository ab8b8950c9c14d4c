"""`report.json` of `finishing-cell optimise` (CONTRACT.md section 6) and the contract's check.

    {"robot": "irb2400-16", "shoe_in_flange": {"position", "quaternion"},
     "paths": [{"path", "tool", "feasible", "reason", "joint_travel", "min_clearance",
                "min_manipulability", "tolerance_deg", "depth_mm",
                "points": [{"target", "normal", "axis", "joints", "tcp": {"position", "quaternion"},
                            "contact_depth_mm"}], ...}]}

`target` and `normal` are in the shoe's frame: `normal` is the surface's true outward unit
normal at `target`; `axis` the direction the tool should press along there, as the
template's orientation angles make it (`-normal` without tilt; a roller always presses
along the normal, so its axis is `-normal`); `tolerance_deg` how far the tool's z may turn
off `axis` on this path (the step's `tilt=`, else the tool's default). `tcp` is the
contact frame actually used (for a roller with the variable TCP, the point on the
circumference), in the base frame, z out of the tool towards the shoe, moved by the
pressing depth `depth_mm`. `contact_depth_mm` is how deep the shoe's surface lies in the
working tool's surface at that point as measured from the joints (null for the spray gun,
or where nothing measured it); the twin's verification replaces it with its own measurement.
Beside the contract's keys each path carries `step_index`, `step`, `module`, `method`,
`speed_mm_s`, `duration_s`, `contact_angles_deg` and `contact_depths_mm` (the same depths as a
list); a point out of reach has `joints: null`.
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
    axes = -np.asarray(r.normals) if r.axes is None else r.axes
    depths = None if r.contact_depths_m is None else np.asarray(r.contact_depths_m) * 1000.0
    for i in range(len(r.targets)):
        q = r.q[i]
        T = r.tcp[i]
        points.append({
            "target": _vec(r.targets[i], 7),
            "normal": _vec(r.normals[i], 9),
            "axis": _vec(axes[i], 9),
            "joints": None if not np.all(np.isfinite(q)) else _vec(q, 9),
            "tcp": {"position": _vec(T[:3, 3], 7), "quaternion": _vec(matrix_to_quat(T[:3, :3]), 9)},
            "contact_depth_mm": None if depths is None else _num(depths[i], 4),
        })
    return {
        "path": r.path,
        "tool": r.tool,
        "feasible": bool(r.feasible),
        "reason": r.reason,
        "joint_travel": _num(r.joint_travel, 6),
        "min_clearance": _num(r.min_clearance, 6),
        "min_manipulability": _num(r.min_manipulability, 6),
        "tolerance_deg": _num(r.tolerance_deg, 6),
        "depth_mm": _num(r.depth_m * 1000.0, 4),
        "points": points,
        "step_index": r.step_index,
        "step": r.step,
        "module": r.module,
        "method": r.method,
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
    report: dict[str, Any], robot: Robot, position_tol_m: float = 0.0005, angle_slack_deg: float = 0.1
) -> list[str]:
    """The contract's check of every feasible path, with pinocchio's forward kinematics.

    FK(joints) composed with `shoe_in_flange` must put `target` on `tcp.position` within
    0.5 mm and the tcp's z axis within the path's `tolerance_deg` (+ `angle_slack_deg`) of
    `axis`, every joint inside its limits. Returns one line a failing point (empty: the report passes).
    """
    sif = report["shoe_in_flange"]
    T_fs = Pose(tuple(sif["position"]), tuple(sif["quaternion"])).matrix()  # type: ignore[arg-type]
    out = []
    for p in report["paths"]:
        if not p["feasible"]:
            continue
        limit = float(p.get("tolerance_deg") or 0.0) + angle_slack_deg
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
            axis = np.asarray(pt["axis"], dtype=float)
            c = float(np.clip((T_bs[:3, :3] @ axis) @ z / np.linalg.norm(axis), -1.0, 1.0))
            ang = math.degrees(math.acos(c))
            if err > position_tol_m:
                out.append(f"{where}: target {err * 1000:.3f} mm from the tcp")
            if ang > limit:
                out.append(f"{where}: the tcp's z axis is {ang:.3f} deg off the axis (tolerance {limit:.2f})")
    return out
