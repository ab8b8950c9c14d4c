"""An independent forward kinematics of the ABB IRB 2400/16 and the cell's frames, for tests.

Written from the robot's public facts with plain numpy rotations; it calls nothing of `twin`
(no `twin.robot`, pinocchio or `twin.opw`) and reads the cell's frames straight from
`config/cell.toml` with `tomllib`, so a test comparing the optimiser's output with it has an
oracle of its own.

Robot facts (ABB IRB 2400/16, ABB's zero: upper arm vertical, forearm horizontal along base +x):
joint 2 at (0.100, 0, 0.615) m from the base, joint 3 0.705 m above joint 2, joint 4 at
(0.258, 0, 0.135) from joint 3, joint 5 0.497 m along x from joint 4, the flange 0.085 m beyond
joint 5; axes z, y, y, x, y, x (right-handed, positive as ABB counts: joint 2 tilts the upper arm
forward, joint 3 and joint 5 tilt down); at all-zero joints the flange is at x = 0.940 m,
z = 1.455 m. The flange frame is ABB's tool0: z out of the flange (base +x at zero), x along
base -z at zero.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["fk", "rot", "quat_matrix", "pose", "config", "T_flange_shoe", "T_base_machine", "angle_deg",
           "invert"]

CONFIG = Path(__file__).resolve().parent.parent / "config"

_ORIGINS = ((0.0, 0.0, 0.0), (0.100, 0.0, 0.615), (0.0, 0.0, 0.705), (0.258, 0.0, 0.135), (0.497, 0.0, 0.0),
            (0.085, 0.0, 0.0))
_AXES = "zyyxyx"


def rot(axis: str, angle_rad: float) -> np.ndarray:
    """3x3 right-handed rotation about base axis 'x', 'y' or 'z'."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    if axis == "x":
        return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    if axis == "y":
        return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _T(R: np.ndarray | None = None, p: Sequence[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    T[:3, 3] = p
    return T


def fk(q: Sequence[float]) -> np.ndarray:
    """T_base_flange (tool0) at joints q [rad], ABB's zero and signs."""
    q = [float(x) for x in q]
    assert len(q) == 6
    T = np.eye(4)
    for origin, axis, angle in zip(_ORIGINS, _AXES, q, strict=True):
        T = T @ _T(p=origin) @ _T(rot(axis, angle))
    return T @ _T(rot("y", math.pi / 2))  # tool0: z along the last axis (x), x along -z


def quat_matrix(q: Sequence[float]) -> np.ndarray:
    """3x3 rotation of a unit quaternion [w, x, y, z] (ABB order)."""
    w, x, y, z = (float(v) for v in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def pose(position: Sequence[float], quaternion: Sequence[float]) -> np.ndarray:
    return _T(quat_matrix(quaternion), position)


def invert(T: np.ndarray) -> np.ndarray:
    R, p = T[:3, :3], T[:3, 3]
    return _T(R.T, -R.T @ p)


def config(name: str = "cell.toml") -> dict[str, Any]:
    with (CONFIG / name).open("rb") as f:
        return tomllib.load(f)


def T_flange_shoe(cell: dict[str, Any] | None = None) -> np.ndarray:
    """The shoe's frame in the flange frame, as the gripper table of cell.toml gives it."""
    g = (cell or config())["gripper"]["shoe_in_flange"]
    return pose(g["position"], g["quaternion"])


def T_base_machine(machine: str, cell: dict[str, Any] | None = None) -> np.ndarray:
    m = (cell or config())["machines"][machine]
    return pose(m["position"], m.get("quaternion", (1.0, 0.0, 0.0, 0.0)))


def angle_deg(a: Sequence[float], b: Sequence[float]) -> float:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    c = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


# ---------------------------------------------------------------------- RAPID, read as a controller would
_NUM = r"[-+]?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?"
_POSE = rf"\[\[({_NUM}),({_NUM}),({_NUM})\],\[({_NUM}),({_NUM}),({_NUM}),({_NUM})\]\]"


def _pose_mm(groups: Sequence[str]) -> np.ndarray:
    v = [float(g) for g in groups]
    return pose([x / 1000.0 for x in v[:3]], v[3:7])


def rapid_flange_poses(module: str, system: str = "") -> tuple[list[np.ndarray], list[tuple[int, ...]], np.ndarray]:
    """(T_base_flange of every robtarget in order, their confdata, the stationary tool's frame) of a
    robtarget module: a stationary tool (tooldata robhold FALSE: its frame in the base), a robot-held
    work object (wobjdata robhold TRUE: uframe and oframe in the flange), robtargets the tool's frame
    in the object frame; so T_base_flange = T_tool inv(T_target) inv(T_uframe T_oframe). The tool the
    moves name is declared in the module or, as a PERS of the task, in the system module `system`."""
    import re

    used = re.search(r"^\s*Move[JL]\s+p0\s*,\s*\w+\s*,\s*\w+\s*,\s*(\w+)", module, re.M)
    assert used, "the first move names its tool"
    tool = re.search(rf"tooldata\s+{used.group(1)}\s*:=\s*\[FALSE,{_POSE}", module + "\n" + system, re.I)
    wobj = re.search(rf"wobjdata\s+\w+\s*:=\s*\[TRUE,TRUE,\"[^\"]*\",{_POSE},{_POSE}", module)
    assert tool and wobj, "a stationary tool and a robot-held work object"
    T_tool = _pose_mm(tool.groups())
    T_wobj = _pose_mm(wobj.groups()[:7]) @ _pose_mm(wobj.groups()[7:])
    flanges, confs = [], []
    for m in re.finditer(rf"robtarget\s+p(\d+)\s*:=\s*\[\[({_NUM}),({_NUM}),({_NUM})\],\[({_NUM}),({_NUM}),"
                         rf"({_NUM}),({_NUM})\],\[(-?\d+),(-?\d+),(-?\d+),(-?\d+)\]", module):
        assert int(m.group(1)) == len(flanges), "robtargets p0, p1, ... in order"
        flanges.append(T_tool @ invert(_pose_mm(m.groups()[1:8])) @ invert(T_wobj))
        confs.append(tuple(int(g) for g in m.groups()[8:12]))
    return flanges, confs, T_tool


# ---------------------------------------------------------------------- the tools, from cell.toml
def tool_geometry(tool: str, cell: dict[str, Any] | None = None) -> dict[str, Any]:
    """A tool's working geometry in the robot base frame: kind, centre, axis (roller: its rotation
    axis; sponge: the face normal; gun: the spray direction), contact direction, sizes [m]."""
    cell = cell or config()
    t = cell["tools"][tool]
    T = T_base_machine(t["machine"], cell)
    R = T[:3, :3]
    d = np.asarray(t.get("contact_direction", t["axis"]), dtype=float)
    return {"kind": t["kind"], "centre": R @ np.asarray(t["centre"], dtype=float) + T[:3, 3],
            "axis": R @ np.asarray(t["axis"], dtype=float), "contact_direction": R @ (d / np.linalg.norm(d)),
            "radius": float(t.get("radius_mm", 0.0)) / 1000.0, "width": float(t.get("width_mm", 0.0)) / 1000.0,
            "standoff": float(t.get("standoff", 0.0)), "standoff_tolerance": float(t.get("standoff_tolerance", 0.03)),
            "compliance_n_per_mm": float(t.get("compliance_n_per_mm", 0.0)),
            "conform": float(t.get("conform_mm", 0.0)) / 1000.0, "depth_mm": t.get("depth_mm")}


def pressing_depth(tool: str, force_n: float | None, cell: dict[str, Any] | None = None) -> float:
    """[m] force over the felt's or foam's compliance (paper section 3); the spray gun touches
    nothing; without a force a sponge is pressed its config `depth_mm`, else 2 mm (the plan
    compiler's assumption, README), a roller not at all."""
    g = tool_geometry(tool, cell)
    if g["kind"] == "spray":
        return 0.0
    if force_n is None:
        return float(g["depth_mm"] if g["depth_mm"] is not None else (2.0 if g["kind"] == "sponge" else 0.0)) / 1e3
    return float(force_n) / g["compliance_n_per_mm"] / 1000.0


def template_tilt_deg(shoe_model: str, path: str, tool: str | None = None) -> float | None:
    """How far the template turns the tool's axis off the normal (roll and pitch of the paper's fig. 8,
    Rz(yaw) Ry(pitch) Rx(roll) on z: cos tilt = cos pitch cos roll), `tool`'s own angles where the
    template gives them (`tool_angles_deg`); None for an unknown template."""
    t = config(f"shoes/{shoe_model}.toml").get("templates", {}).get(path)
    if t is None:
        return None
    own = t.get("tool_angles_deg", {}).get(tool) if tool else None
    if own is not None:
        r, p = math.radians(float(own[0])), math.radians(float(own[1]))
    else:
        r, p = math.radians(float(t.get("roll_deg", 0.0))), math.radians(float(t.get("pitch_deg", 0.0)))
    return math.degrees(math.acos(max(-1.0, min(1.0, math.cos(r) * math.cos(p)))))


# ---------------------------------------------------------------------- the mesh's own geometry
def smooth_normals(mesh: Any, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(closest surface points, the mesh's outward normals there: its vertex normals interpolated
    over the closest triangle), by trimesh alone."""
    import trimesh

    closest, _dist, tri = trimesh.proximity.closest_point(mesh, np.asarray(points, dtype=float))
    bary = trimesh.triangles.points_to_barycentric(mesh.triangles[tri], closest)
    bary = np.clip(np.nan_to_num(bary, nan=1.0 / 3.0), 0.0, None)
    bary /= bary.sum(axis=1, keepdims=True)
    n = np.einsum("ij,ijk->ik", bary, mesh.vertex_normals[mesh.faces[tri]])
    n /= np.linalg.norm(n, axis=1)[:, None]
    return closest, n


def surface_samples(mesh: Any, n: int = 120_000, seed: int = 3) -> np.ndarray:
    """Points on the mesh's surface (its vertices and n seeded samples), for the deepest contact."""
    import trimesh

    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.vstack([np.asarray(mesh.vertices), pts])


# ---------------------------------------------------------------------- an optimised program, checked
POSITION_TOL_M = 0.0005  # CONTRACT section 6: the target on the contact within 0.5 mm
ANGLE_SLACK_DEG = 0.1  # CONTRACT section 6: the tool's axis within tolerance_deg (+0.1)
DEPTH_TOL_M = 0.001  # CONTRACT section 6: how deep the shoe lies in the tool within 1 mm of depth_mm
RAPID_POSITION_TOL_M = 5e-5  # the module's robtargets carry 1 um, quaternions 9 digits
RAPID_ANGLE_TOL_DEG = 0.01


def _quadrant(angle_rad: float) -> int:
    return math.floor(math.degrees(angle_rad) / 90.0 + 1e-9)


def program_breaches(report: dict[str, Any], modules: dict[str, str], steps: Sequence[Any], mesh: Any,
                     shoe_model: str = "oxford", samples: np.ndarray | None = None, system: str = "") -> list[str]:
    """Every feasible path of an optimiser report, against an oracle of its own; one line a breach.

    Uses from the report only each path's joints and module name; `steps` are the optimiser's input
    (tool, force, tolerance, the projected template paths, whose points lie on `mesh`). For every
    joint vector: the RAPID module's robtarget resolves to the same flange (and ABB's confdata
    quadrants); the independent FK composed with the gripper's frame (cell.toml) puts the template's
    point on the tool's working surface (cell.toml: a roller's felt pressed by force/compliance, the
    sponge's face pressed by its depth, the gun's stand-off), the mesh's own normal there against
    the tool's direction within the template's tilt and the step's tolerance; on a roller, no part of
    the mesh lies deeper in the felt than the pressing depth (+1 mm). `system`: the system module
    of the tools' PERS tooldata that the path modules use."""
    cell = config()
    T_fs = T_flange_shoe(cell)
    samples = surface_samples(mesh) if samples is None else samples
    lower, upper = _limits()
    by_key = {(p["step_index"], p["path"]): p for p in report["paths"]}
    out: list[str] = []
    for step in steps:
        g = tool_geometry(step.tool, cell)
        depth = pressing_depth(step.tool, step.force_n, cell)
        tol = float(step.orientation_tolerance_deg) + ANGLE_SLACK_DEG
        for path in step.paths:
            entry = by_key[(step.index, path.name)]
            if not entry["feasible"]:
                continue
            where = f"step {step.index} {path.name} on {step.tool}"
            q = np.asarray([pt["joints"] for pt in entry["points"]], dtype=float)
            if q.shape != (len(path.points), 6):
                out.append(f"{where}: {q.shape[0]} joint vectors for {len(path.points)} points")
                continue
            flanges, confs, T_tool = rapid_flange_poses(modules[entry["module"]], system)
            out += _tool_frame_breaches(where, g, T_tool)
            if len(flanges) != len(q):
                out.append(f"{where}: {len(flanges)} robtargets for {len(q)} joint vectors")
            tilt = template_tilt_deg(shoe_model, path.name, step.tool)
            want_deg = 0.0 if g["kind"] == "roller" or tilt is None else tilt  # a roller presses along the normal
            _closest, normals = smooth_normals(mesh, path.points)
            for i, qi in enumerate(q):
                at = f"{where} point {i + 1}"
                if np.any(qi < lower - 1e-9) or np.any(qi > upper + 1e-9):
                    out.append(f"{at}: joints outside their limits")
                T_bf = fk(qi)
                if i < len(flanges):
                    out += _rapid_breaches(at, T_bf, flanges[i], confs[i], qi)
                T_bs = T_bf @ T_fs
                p = T_bs[:3, :3] @ path.points[i] + T_bs[:3, 3]
                n = T_bs[:3, :3] @ normals[i]
                out += _contact_breaches(at, g, depth, p, n, want_deg, tol)
                if g["kind"] == "roller":
                    deepest = _roller_penetration(g, T_bs, samples)
                    if deepest > depth + DEPTH_TOL_M:
                        out.append(f"{at}: the shoe lies {deepest * 1e3:.2f} mm deep in the felt, "
                                   f"pressing depth {depth * 1e3:.2f} mm")
    return out


def _limits() -> tuple[np.ndarray, np.ndarray]:
    j = config("robot.toml")["joints"]
    return (np.radians([x["limits_deg"][0] for x in j]), np.radians([x["limits_deg"][1] for x in j]))


def _tool_frame_breaches(where: str, g: dict[str, Any], T_tool: np.ndarray) -> list[str]:
    """The module's stationary tool is the tool's nominal, unpressed contact of cell.toml."""
    if g["kind"] == "roller":
        p = g["centre"] + g["radius"] * g["contact_direction"]
    elif g["kind"] == "spray":
        p = g["centre"] + g["standoff"] * g["axis"]
    else:
        p = g["centre"]
    z = g["contact_direction"] if g["kind"] == "roller" else g["axis"]
    out = []
    if np.linalg.norm(T_tool[:3, 3] - p) > RAPID_POSITION_TOL_M:
        out.append(f"{where}: the module's tooldata sits at {T_tool[:3, 3]}, cell.toml's contact at {p}")
    if angle_deg(T_tool[:3, 2], z) > RAPID_ANGLE_TOL_DEG:
        out.append(f"{where}: the module's tooldata z is {T_tool[:3, 2]}, cell.toml's {z}")
    return out


def _rapid_breaches(at: str, T_bf: np.ndarray, T_rapid: np.ndarray, conf: tuple[int, ...], q: np.ndarray) -> list[str]:
    out = []
    err = float(np.linalg.norm(T_bf[:3, 3] - T_rapid[:3, 3]))
    rot = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(T_bf[:3, :3].T @ T_rapid[:3, :3]) - 1.0) / 2.0))))
    if err > RAPID_POSITION_TOL_M or rot > RAPID_ANGLE_TOL_DEG:
        out.append(f"{at}: the robtarget's flange is {err * 1e3:.3f} mm, {rot:.3f} deg from the joints' flange")
    want = (_quadrant(q[0]), _quadrant(q[3]), _quadrant(q[5]))
    if tuple(conf[:3]) != want:
        out.append(f"{at}: confdata cf1, cf4, cf6 {conf[:3]}, the joints' quadrants are {want}")
    return out


def _contact_breaches(at: str, g: dict[str, Any], depth: float, p: np.ndarray, n: np.ndarray, want_deg: float,
                      tol_deg: float) -> list[str]:
    """The template's point p (base frame) on the tool's working surface, the mesh's normal n there
    `want_deg` (within `tol_deg`) off the direction the tool presses from."""
    out = []
    v = p - g["centre"]
    along = float(v @ g["axis"])
    radial = v - along * g["axis"]
    lateral = float(np.linalg.norm(radial))
    if g["kind"] == "roller":
        off = lateral - (g["radius"] - depth)  # the felt pressed in by the depth
        if abs(off) > POSITION_TOL_M:
            out.append(f"{at}: {off * 1e3:+.3f} mm off the pressed felt")
        if abs(along) > g["width"] / 2 + 1e-9:
            out.append(f"{at}: {along * 1e3:.1f} mm along the roller, off its {g['width'] * 1e3:.0f} mm felt")
        towards_shoe = radial / lateral
    elif g["kind"] == "sponge":
        if abs(along + depth) > POSITION_TOL_M:
            out.append(f"{at}: {(along + depth) * 1e3:+.3f} mm off the sponge's face pressed {depth * 1e3:.1f} mm")
        if lateral > g["radius"]:
            out.append(f"{at}: {lateral * 1e3:.1f} mm from the sponge's centre, off its face")
        towards_shoe = g["axis"]
    else:
        if lateral > POSITION_TOL_M:
            out.append(f"{at}: {lateral * 1e3:.3f} mm off the gun's axis")
        if abs(along - g["standoff"]) > g["standoff_tolerance"] + 1e-6:  # 1 um: the kinematics round trip
            out.append(f"{at}: {along * 1e3:.1f} mm in front of the nozzle, stand-off {g['standoff'] * 1e3:.0f} "
                       f"+- {g['standoff_tolerance'] * 1e3:.0f} mm")
        towards_shoe = g["axis"]
    ang = angle_deg(-n, towards_shoe)
    if abs(ang - want_deg) > tol_deg:
        out.append(f"{at}: the mesh's normal is {ang:.2f} deg off the tool's direction, want {want_deg:.2f} "
                   f"within {tol_deg:.2f}")
    return out


def _roller_penetration(g: dict[str, Any], T_base_shoe: np.ndarray, samples: np.ndarray) -> float:
    """[m] how deep the mesh (its samples) lies inside the unpressed felt cylinder, at most."""
    pts = samples @ T_base_shoe[:3, :3].T + T_base_shoe[:3, 3]
    v = pts - g["centre"]
    along = v @ g["axis"]
    band = np.abs(along) <= g["width"] / 2
    if not np.any(band):
        return 0.0
    radial = np.linalg.norm(v[band] - along[band, None] * g["axis"], axis=1)
    return float(max(0.0, g["radius"] - radial.min()))
