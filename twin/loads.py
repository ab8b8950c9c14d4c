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

__all__ = ["gripper_load", "shoe_load"]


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
