"""The variable tool centre point (paper section 8, equation 10) and the minimal-rotation roll.

On a felt roller the contact can lie anywhere on the circumference. Paper step 1 is "find
the contact position that minimises the movement from the current position": if the
shoe need not turn between two points, it only slides. `contact_angles` puts, for every
point, the contact at the angle phi about the roller's axis that undoes the turn of the
path's frame about that axis since the previous point (the simplified procedure for
concave paths: `Q_y` aligns the path frame's y with the roller's axis), centred in and
clipped to the roller's usable arc; the optimiser then refines phi with the other
criteria (`twin.optimiser.redundancy`).

Paper step 2, "calculate virtual points according to the actual TCP": the robot runs one
tooldata (the nominal contact) through the whole path, so each point is sent as the
target that puts the nominal TCP where the shoe must be for the contact actually used.
With the shoe's pose T_base_shoe known, the virtual point is the nominal TCP in the
shoe's frame, `virtual_targets`; equation 10,

    x_w = x + (r - d) R_shoe^T (z(0) - z(phi)),

is the same point written with the roller's radius r less the pressing depth d, the
contact normals z(0) and z(phi) in the base, and the target x (`eq10_virtual_point`).
"""

from __future__ import annotations

import numpy as np

from twin.optimiser.tasks import ToolContact

__all__ = ["z_angle", "y_angle", "minimal_roll", "contact_angles", "virtual_targets", "eq10_virtual_point"]


def z_angle(X: np.ndarray) -> np.ndarray:
    """Angle of the rotation about z closest to each rotation X (..., 3, 3)."""
    return np.arctan2(X[..., 1, 0] - X[..., 0, 1], X[..., 0, 0] + X[..., 1, 1])


def y_angle(X: np.ndarray) -> np.ndarray:
    """Angle of the rotation about y closest to each rotation X (..., 3, 3)."""
    return np.arctan2(X[..., 0, 2] - X[..., 2, 0], X[..., 0, 0] + X[..., 2, 2])


def minimal_roll(R_shoe_tool: np.ndarray) -> np.ndarray:
    """(N,) roll about the tool axis, from 0 at the first point, that keeps the shoe from turning
    about the tool's axis as the path's frame turns (parallel transport along the path)."""
    R = np.asarray(R_shoe_tool)
    if len(R) < 2:
        return np.zeros(len(R))
    step = z_angle(np.swapaxes(R[1:], 1, 2) @ R[:-1])
    return np.concatenate([[0.0], np.cumsum(step)])


def contact_angles(R_shoe_tool: np.ndarray, arc_rad: float | tuple[float, float]) -> np.ndarray:
    """(N,) contact angles phi on the roller (paper section 8, step 1), within the usable arc.

    phi follows the path frame's turn about the roller axis (the tool's y), so the shoe
    keeps its orientation; the range is centred on the middle of the arc (`arc_rad`: +-a,
    or (lower, upper)), and where the path turns further than the arc allows the rest is
    left to the shoe.
    """
    lo, hi = (-arc_rad, arc_rad) if np.isscalar(arc_rad) else arc_rad  # type: ignore[misc]
    R = np.asarray(R_shoe_tool)
    if len(R) < 2:
        return np.full(len(R), float(np.clip(0.0, lo, hi)))
    step = y_angle(np.swapaxes(R[:-1], 1, 2) @ R[1:])
    phi = np.concatenate([[0.0], np.cumsum(step)])
    phi -= 0.5 * (phi.max() + phi.min()) - float(np.clip(0.0, lo, hi))
    return np.clip(phi, lo, hi)


def virtual_targets(T_base_shoe: np.ndarray, T_base_tcp_nominal: np.ndarray) -> np.ndarray:
    """(N, 4, 4) the nominal TCP in the shoe's frame at each shoe pose: the robtargets (paper step 2)."""
    Ti = np.zeros_like(T_base_shoe)
    R = T_base_shoe[:, :3, :3]
    Ti[:, :3, :3] = R.transpose(0, 2, 1)
    Ti[:, :3, 3] = -np.einsum("nji,nj->ni", R, T_base_shoe[:, :3, 3])
    Ti[:, 3, 3] = 1.0
    return Ti @ T_base_tcp_nominal


def eq10_virtual_point(
    target: np.ndarray, R_base_shoe: np.ndarray, tool: ToolContact, phi: float
) -> np.ndarray:
    """Equation 10 for one point: the virtual target x_w in the shoe frame for contact angle phi.

    The nominal TCP of the robot program is the unpressed nominal contact; the actual
    contact is pressed by the depth, so the offset has the pressed radius plus the depth
    along the nominal normal.
    """
    z0 = tool.T_base_contact[:3, 2]
    zphi = tool.frames(np.array([phi]))[0, :3, 2]
    r = tool.radius_m - tool.depth_m
    offset = r * (z0 - zphi) + tool.depth_m * z0
    return np.asarray(target, dtype=float) + R_base_shoe.T @ offset
