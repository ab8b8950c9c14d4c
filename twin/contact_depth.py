"""How deep the shoe's mesh lies inside the working tool's real surface, from the joints the robot executed.

The twin's judgement of a contact path (`twin.optimiser.verify`) and the simulated plant's
force (`plant_bridge.devices.sim.robot`) both ask the same question at every point of a path:
with the robot at joints q, the shoe carried by the gripper (`cell.T_flange_shoe()`), how
deep does the shoe's surface lie in the tool?

- a felt roller (`kind = "roller"`): its unpressed cylinder, axis through `centre`, radius
  (the true, worn radius where it is known), width. A point p lies
  `radius - |v - (v . axis) axis|` deep (v = p - centre) where `|v . axis| <= width / 2`
  (`twin.optimiser.penetration.felt_depths`, exact to its samples: the surface strays at most
  `ShoeSurface.sag_m` deeper between them);
- the sponge (`kind = "sponge"`): a disc of foam whose face lies at the tool's contact point
  with outward normal `axis` (`[tools.sponge]`, `cell.T_base_contact`), radius `radius_mm`,
  `thickness_mm` deep (40 mm unless the tool says). A point p lies `-(p - face) . axis` deep
  where p is past the face and within the radius of the face's axis (at most the
  thickness: deeper is through the foam). The depth is linear on a triangle, so a face
  wholly inside the disc is deepest at a corner; a face that crosses the disc's rim is
  deepest at a corner inside, where an edge crosses the rim, or at the top of the ellipse
  its plane cuts from the rim's cylinder: exact on the mesh;
- the spray gun touches nothing: no depth (None).

The depth of the shoe is the largest over its surface: 0 where it does not reach the tool.
`ContactGauge` keeps a shoe's sampled surface and answers a whole path at once (vectorised,
vertices preselected with a KD-tree per chunk of neighbouring points), so a point costs
microseconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from twin.cell import Cell
from twin.optimiser.penetration import ShoeSurface, felt_depths, near_chunks
from twin.robot import Robot

__all__ = [
    "DEFAULT_SPONGE_THICKNESS_MM",
    "ToolSurface",
    "tool_surface",
    "sponge_depths",
    "tool_depths",
    "shoe_poses",
    "ContactGauge",
]

DEFAULT_SPONGE_THICKNESS_MM = 40.0  # the foam disc of the cream machine (the twin's world draws it so)


@dataclass(frozen=True)
class ToolSurface:
    """A tool's real surface in the robot base frame [m].

    A roller: `centre` on its axis, `axis` along it, `radius_m`, `width_m` the felt's width.
    The sponge: `centre` the face's centre, `axis` its outward normal (towards the shoe),
    `radius_m` the face's radius, `width_m` the foam's thickness.
    """

    name: str
    kind: str  # "roller" | "sponge"
    centre: np.ndarray
    axis: np.ndarray
    radius_m: float
    width_m: float


def tool_surface(cell: Cell, tool: str, radius_mm: float | None = None) -> ToolSurface | None:
    """The working surface of `tool` (None for the spray gun); a roller's `radius_mm` if it is worn."""
    t = cell.tool(tool)
    T = cell.T_base_contact(tool)
    if t.kind == "roller":
        nominal = t.radius_mm / 1000.0
        radius = nominal if radius_mm is None else float(radius_mm) / 1000.0
        centre = T[:3, 3] - nominal * T[:3, 2]  # the felt wears, its axis stays
        return ToolSurface(tool, "roller", centre, T[:3, 1].copy(), radius,
                           float(t.params.get("width_mm", 2.0 * t.radius_mm)) / 1000.0)
    if t.kind == "sponge":
        return ToolSurface(tool, "sponge", T[:3, 3].copy(), T[:3, 2].copy(), t.radius_mm / 1000.0,
                           float(t.params.get("thickness_mm", DEFAULT_SPONGE_THICKNESS_MM)) / 1000.0)
    return None


def _in_disc(
    p: np.ndarray, c: np.ndarray, n: np.ndarray, radius: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(depth past the face, within the disc's radius and past the face, squared distance from the disc's axis),
    all (k, M), of points p (M, 3) from
    faces of centres c (k, 3) and normals n (k, 3) (by matrix products, as `penetration._to_segment`)."""
    depth = np.einsum("kc,kc->k", n, c)[:, None] - n @ p.T
    v2 = np.einsum("mc,mc->m", p, p)[None] - 2.0 * (c @ p.T) + np.einsum("kc,kc->k", c, c)[:, None]
    radial2 = v2 - depth**2
    return depth, (radial2 <= radius * radius) & (depth >= 0.0), radial2


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("pc,pc->p", a, b)


def _deepest_on_rim(tri: np.ndarray, n: np.ndarray, radius: float) -> np.ndarray:
    """(P,) the deepest point past the face of triangles tri (P, 3, 3) (from the face's centre, n (P, 3) its
    normal) on the disc's rim cylinder, -inf where they do not meet it: where an edge crosses the cylinder, and
    the top of the ellipse the triangle's plane cuts from it if that lies in the triangle. With the corners
    inside, these are every extreme point of (triangle and cylinder), so the depth's largest value (it is
    linear) is among them.
    """
    best = np.full(len(tri), -np.inf)
    r2 = radius * radius
    an = [_dot(tri[:, j], n) for j in range(3)]  # the corners along the normal
    for a, b in ((0, 1), (1, 2), (2, 0)):
        A, d = tri[:, a], tri[:, b] - tri[:, a]
        dn = an[b] - an[a]
        # |P(A + t d)|^2 = r^2, P the projection onto the face's plane
        qa = _dot(d, d) - dn * dn
        qb = 2.0 * (_dot(A, d) - an[a] * dn)
        qc = _dot(A, A) - an[a] * an[a] - r2
        disc = qb * qb - 4.0 * qa * qc
        ok = (qa > 1e-18) & (disc >= 0.0)
        root = np.sqrt(np.where(ok, disc, 0.0))
        den = np.where(ok, 2.0 * qa, 1.0)
        for sign in (-1.0, 1.0):
            t = (-qb + sign * root) / den
            hit = ok & (t >= 0.0) & (t <= 1.0)
            best = np.where(hit, np.maximum(best, -(an[a] + t * dn)), best)
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    m = np.cross(e1, e2)
    mn = _dot(m, n)
    pm = m - mn[:, None] * n
    pm_len = np.sqrt(np.maximum(_dot(pm, pm), 0.0))
    m_len = np.sqrt(_dot(m, m))
    ok = (np.abs(mn) > 1e-12 * m_len) & (pm_len > 1e-12 * m_len)
    w = (radius * np.sign(mn) / np.where(ok, pm_len, 1.0))[:, None] * pm  # on the rim, where m's plane is deepest
    s_n = (_dot(m, tri[:, 0]) - _dot(m, w)) / np.where(ok, mn, 1.0)
    ex = w + s_n[:, None] * n - tri[:, 0]
    d11, d12, d22 = _dot(e1, e1), _dot(e1, e2), _dot(e2, e2)
    d1x, d2x = _dot(e1, ex), _dot(e2, ex)
    den = np.where(ok, d11 * d22 - d12 * d12, 1.0)
    u, v = (d22 * d1x - d12 * d2x) / den, (d11 * d2x - d12 * d1x) / den
    tol = 1e-9
    hit = ok & (u >= -tol) & (v >= -tol) & (u + v <= 1.0 + tol)
    return np.where(hit, np.maximum(best, -s_n), best)


def _may_reach_foam(surface: ShoeSurface, idx: np.ndarray, c: np.ndarray, n: np.ndarray, radius: float) -> np.ndarray:
    """Those of the vertices `idx` that are, with the faces round them, in reach of the foam at some pose of a chunk
    (face centres c (k, 3), normals n (k, 3)).

    A face round vertex v lies within its longest edge e_v of v, so if v lies more than e_v behind
    every pose's face, or more than e_v outside every pose's disc, nothing of those faces is in the
    foam: v and its faces can go (about half of the vertices the ball round the chunk holds). Measured
    from the chunk's mean face: a pose's depth and distance from the axis differ from the mean
    face's by at most |c - c_mean| + |n - n_mean| |v - c_mean| (twice the second for the distance).
    """
    if len(idx) == 0:
        return idx
    mid, axis = c.mean(axis=0), n.mean(axis=0)
    axis /= np.linalg.norm(axis)
    shift = float(np.linalg.norm(c - mid, axis=1).max())
    turn = float(np.linalg.norm(n - axis, axis=1).max())
    v = surface.vertices[idx] - mid
    along = v @ axis  # minus the depth past the mean face
    lever = np.sqrt(np.einsum("mc,mc->m", v, v))
    radial = np.sqrt(np.maximum(lever**2 - along**2, 0.0))
    edge = surface.vertex_edge_m[idx] + 1e-9
    ahead = -along + shift + turn * lever + edge > 0.0
    inside = radial - shift - 2.0 * turn * lever <= radius + edge
    return idx[ahead & inside]


def sponge_depths(surface: ShoeSurface, sponge: ToolSurface, T_base_shoe: np.ndarray) -> np.ndarray:
    """(N,) [m] how deep the shoe lies past the sponge's face within its disc, per shoe pose (N, 4, 4).

    At most the foam's thickness (deeper is through it); 0 where the shoe does not reach the
    foam; NaN where the pose is NaN. Exact on the mesh's triangles.
    """
    T = np.asarray(T_base_shoe, dtype=float)
    out = np.full(len(T), np.nan)
    r, th = sponge.radius_m, sponge.width_m
    # a face with no corner this near the face's centre holds nothing in the foam
    for k, c, n, idx in near_chunks(surface, sponge.centre, sponge.axis, T, math.hypot(r, th)):
        out[k] = 0.0
        idx = _may_reach_foam(surface, idx, c, n, r)
        if len(idx) == 0:
            continue
        depth, inside, radial2 = _in_disc(surface.vertices[idx], c, n, r)  # (k, M)
        best = np.max(np.where(inside, depth, 0.0), axis=1, initial=0.0)
        col = surface._col
        col[idx] = np.arange(len(idx))
        try:
            faces = surface.faces_of(idx)
            cc = col[surface.faces[faces]]  # (F, 3) each face's corners among the selected vertices
        finally:
            col[idx] = -1
        keep = (cc >= 0).all(axis=1)
        faces, cc = faces[keep], cc[keep]
        # only a face with a corner deeper than the shallowest point's best can change any best (below), and
        # only one with a corner within its longest edge of the rim's cylinder can meet the disc
        near_axis = np.sqrt(np.maximum(radial2.min(axis=0), 0.0))[cc].min(axis=1) <= r + surface.edge_m[faces]
        keep = near_axis & (depth.max(axis=0)[cc].max(axis=1) > min(float(best.min(initial=0.0)), th))
        faces, cc = faces[keep], cc[keep]
        # linear on a face: one wholly inside is deepest at a corner (counted); one that crosses the rim
        # can hold a point deeper than `best` only if one of its corners is deeper
        d3, in3 = depth[:, cc], inside[:, cc]  # (k, F, 3)
        pi, fi = np.nonzero(~in3.all(axis=2) & (np.minimum(d3.max(axis=2), th) > np.minimum(best, th)[:, None]))
        if len(pi):
            tri = surface.vertices[surface.faces[faces[fi]]] - c[pi][:, None]  # (P, 3, 3)
            np.maximum.at(best, pi, np.maximum(_deepest_on_rim(tri, n[pi], r), 0.0))
        out[k] = np.minimum(best, th)
    return out


def tool_depths(surface: ShoeSurface, tool: ToolSurface, T_base_shoe: np.ndarray) -> np.ndarray:
    """(N,) [m] how deep the shoe lies in the tool's real surface at each shoe pose (N, 4, 4)."""
    if tool.kind == "roller":
        return felt_depths(surface, tool, T_base_shoe)
    if tool.kind == "sponge":
        return sponge_depths(surface, tool, T_base_shoe)
    raise ValueError(f"{tool.name}: a {tool.kind} has no contact depth")


def shoe_poses(robot: Robot, cell: Cell, q: np.ndarray) -> np.ndarray:
    """(N, 4, 4) the shoe in the base at joints q (N, 6), by the robot's forward kinematics; NaN rows stay NaN."""
    q = np.asarray(q, dtype=float).reshape(-1, 6)
    T_fs = cell.T_flange_shoe()
    out = np.full((len(q), 4, 4), np.nan)
    for i, qi in enumerate(q):
        if np.all(np.isfinite(qi)):
            out[i] = robot.fk(qi) @ T_fs
    return out


class ContactGauge:
    """A shoe's surface, sampled once, gauged against the tools of a cell.

    `depths_mm(tool, q)` is (N,) [mm] for a path's joints q (N, 6), or None for the spray
    gun; `radius_mm` is a roller's true (worn) radius, if not the cell's.
    """

    def __init__(self, cell: Cell, robot: Robot, vertices: np.ndarray, faces: np.ndarray) -> None:
        self.cell = cell
        self.robot = robot
        self.surface = ShoeSurface(vertices, faces)

    def depths_mm(self, tool: str, q: np.ndarray, radius_mm: float | None = None) -> np.ndarray | None:
        surface = tool_surface(self.cell, tool, radius_mm)
        if surface is None:
            return None
        return tool_depths(self.surface, surface, shoe_poses(self.robot, self.cell, q)) * 1000.0
