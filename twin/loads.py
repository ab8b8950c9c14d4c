"""What the robot carries, as RAPID loaddata: the gripper (a stationary tool's tload) and the shoe on its last.

ABB's rule for a stationary tool and a robot-held work object: the tooldata's `tload` is the load
of the gripper holding the work object, and the work object itself is a `loaddata` set by
`GripLoad`. The gripper's mass and centre of gravity come from config (`[gripper] mass_kg`,
`cog`), its inertia from a solid cylinder of the gripper's radius out to the shoe. The shoe on its
last: the mesh's volume at `[gripper] load_density_kg_m3`, its centre of mass and principal
moments of inertia (trimesh's, from the closed mesh), carried into the flange frame.
"""

from __future__ import annotations

import numpy as np
import trimesh

from twin.cell import Cell
from twin.geometry import matrix_to_quat
from twin.rapid import Load

__all__ = ["gripper_load", "shoe_load", "load_record", "load_from_record", "LOAD_FIELDS"]

# a load as a command's flat record (every protocol carries flat numbers: RWS writes each as cell_macros' num
# `a_load__<field>`, which the take routine assembles into the loaddata it gives GripLoad)
LOAD_FIELDS = ("mass_kg", "cog_x_mm", "cog_y_mm", "cog_z_mm", "aom_q1", "aom_q2", "aom_q3", "aom_q4",
               "ix_kgm2", "iy_kgm2", "iz_kgm2")


def load_record(load: Load) -> dict[str, float]:
    """`load` as the take command's flat record (`LOAD_FIELDS`; the centre of gravity in mm, as RAPID has it)."""
    values = (load.mass_kg, *(1000.0 * c for c in load.cog), *load.aom, *load.inertia)
    return {k: round(float(v), 6) for k, v in zip(LOAD_FIELDS, values, strict=True)}


def load_from_record(record: object) -> Load:
    """The Load of a take command's record; ValueError naming what is wrong (a field missing, a mass <= 0, an
    orientation that is not a unit quaternion)."""
    if not isinstance(record, dict):
        raise ValueError(f"load must be a record of {', '.join(LOAD_FIELDS)}, got {record!r}")
    missing = [k for k in LOAD_FIELDS if k not in record]
    if missing:
        raise ValueError(f"load lacks {', '.join(missing)}")
    try:
        v = {k: float(record[k]) for k in LOAD_FIELDS}
    except (TypeError, ValueError):
        raise ValueError(f"load's fields must be numbers, got {record!r}") from None
    if not all(np.isfinite(list(v.values()))):
        raise ValueError(f"load's fields must be finite, got {record!r}")
    if v["mass_kg"] <= 0.0:
        raise ValueError(f"load's mass must be > 0 kg (a GripLoad of no mass is load0), got {v['mass_kg']}")
    q = np.array([v["aom_q1"], v["aom_q2"], v["aom_q3"], v["aom_q4"]])
    if abs(float(np.linalg.norm(q)) - 1.0) > 1e-3:
        raise ValueError(f"load's orientation must be a unit quaternion, got {q.tolist()}")
    return Load(v["mass_kg"], (v["cog_x_mm"] / 1000.0, v["cog_y_mm"] / 1000.0, v["cog_z_mm"] / 1000.0),
                tuple(float(x) for x in q), (v["ix_kgm2"], v["iy_kgm2"], v["iz_kgm2"]))  # type: ignore[arg-type]


def gripper_load(cell: Cell) -> Load:
    """The gripper as a solid cylinder along the flange's z from the flange to the shoe, its mass at `cog`."""
    g = cell.gripper
    m, r = g.mass_kg, g.radius
    length = float(np.linalg.norm(cell.T_flange_shoe()[:3, 3]))
    ixy = m * (3.0 * r * r + length * length) / 12.0
    return Load(m, tuple(float(x) for x in g.cog), (1.0, 0.0, 0.0, 0.0), (ixy, ixy, m * r * r / 2.0))


def shoe_load(cell: Cell, mesh: trimesh.Trimesh) -> Load:
    """The shoe on its last (its mesh, shoe frame [m]) as a load in the flange frame."""
    if not mesh.is_volume:
        raise ValueError("the shoe's mesh is not a closed volume: its mass is unknown")
    rho = cell.gripper.load_density_kg_m3
    T = cell.T_flange_shoe()
    cog = T[:3, :3] @ np.asarray(mesh.center_mass) + T[:3, 3]
    moments = np.asarray(mesh.principal_inertia_components) * rho  # trimesh's density is 1
    axes = np.asarray(mesh.principal_inertia_vectors).T  # columns: the principal axes, shoe frame
    if np.linalg.det(axes) < 0.0:
        axes[:, 2] *= -1.0
    w, x, y, z = matrix_to_quat(T[:3, :3] @ axes)
    return Load(float(mesh.volume * rho), tuple(float(c) for c in cog), (float(w), float(x), float(y), float(z)),
                tuple(float(i) for i in moments))
