"""Shoe meshes users give (STL, OBJ, PLY): read, checked for a shoe in metres, wound outward.

A mesh a user gives is the right shoe; its left is its mirror. A scan comes in its own
frame: `twin.shoes.registration` puts it in the shoe's frame by registering it to the
type's last (`load_mesh(path, in_frame=True)` instead checks that a mesh already is in
the shoe's frame). Each check that fails raises a `ShoeError` subclass saying what to
change in the CAD export.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import trimesh

from twin.shoes.errors import ShoeError
from twin.shoes.sizing import mirror_y, validate_side
from twin.shoes.winding import orient_outward

__all__ = [
    "MESH_SUFFIXES",
    "MeshReadError",
    "MeshEmptyError",
    "MeshScaleError",
    "MeshFrameError",
    "MeshNonManifoldError",
    "MeshDegenerateError",
    "load_mesh",
    "check_mesh",
    "cached_user_mesh",
]

MESH_SUFFIXES = (".stl", ".obj", ".ply")
_SHOE_EXTENT_M = (0.05, 1.0)  # a mesh's largest extent must lie in this range
_MAX_DEGENERATE_FRACTION = 0.01


class MeshReadError(ShoeError):
    """The file is missing, unreadable, or not one of the supported formats."""

    def __init__(self, path: str, reason: str) -> None:
        super().__init__(f"{path}: cannot read the shoe mesh: {reason}")
        self.path = path
        self.reason = reason


class MeshEmptyError(ShoeError):
    def __init__(self, path: str) -> None:
        super().__init__(f"{path}: the shoe mesh has no faces")
        self.path = path


class MeshScaleError(ShoeError):
    """The mesh's size is not a shoe's in metres."""

    def __init__(self, path: str, extent_m: float, hint: str) -> None:
        lo, hi = _SHOE_EXTENT_M
        super().__init__(
            f"{path}: the shoe mesh is {extent_m:.4g} units long; a shoe in metres is {lo:g} to {hi:g} m: "
            f"{hint}"
        )
        self.path = path
        self.extent_m = extent_m
        self.hint = hint


class MeshFrameError(ShoeError):
    """The mesh is not in the shoe's frame (origin at the centre of the top opening)."""

    def __init__(self, path: str, distance_m: float) -> None:
        super().__init__(
            f"{path}: the shoe frame's origin lies {distance_m:.3f} m outside the mesh's bounding box; "
            "the mesh must be in the last's frame, origin at the centre of the top opening, z up"
        )
        self.path = path
        self.distance_m = distance_m


class MeshNonManifoldError(ShoeError):
    def __init__(self, path: str, edges: int) -> None:
        super().__init__(
            f"{path}: the shoe mesh is non-manifold: {edges} edge(s) shared by more than two faces; "
            "repair it in the CAD tool (one surface, every edge between at most two faces)"
        )
        self.path = path
        self.edges = edges


class MeshDegenerateError(ShoeError):
    def __init__(self, path: str, degenerate: int, faces: int) -> None:
        super().__init__(
            f"{path}: the shoe mesh is degenerate: {degenerate} of {faces} faces have no area "
            f"(at most {_MAX_DEGENERATE_FRACTION:.0%} are dropped silently)"
        )
        self.path = path
        self.degenerate = degenerate
        self.faces = faces


def _scale_hint(extent: float) -> str:
    if extent > _SHOE_EXTENT_M[1]:
        for factor, unit in ((0.001, "millimetres"), (0.01, "centimetres"), (0.0254, "inches")):
            if _SHOE_EXTENT_M[0] * 2 <= extent * factor <= _SHOE_EXTENT_M[1] / 2:
                return f"looks like {unit}, scale by {factor:g}"
        return "scale it to metres"
    return "too small for a shoe in metres; check the export units and scale it to metres"


def load_mesh(path: str | Path, in_frame: bool = True) -> trimesh.Trimesh:
    """A user's shoe surface (STL, OBJ or PLY; closed or open), checked and wound outward.

    The mesh must be in metres and, with `in_frame`, in the shoe's frame (without it, in
    any frame: a scan to register). Raises a `ShoeError` subclass: `MeshReadError`,
    `MeshEmptyError`, `MeshScaleError`, `MeshFrameError`, `MeshNonManifoldError` or
    `MeshDegenerateError`.
    """
    p = Path(path)
    where = str(p)
    if p.suffix.lower() not in MESH_SUFFIXES:
        known = ", ".join(MESH_SUFFIXES)
        raise MeshReadError(where, f"unsupported format {p.suffix or '(none)'!r}; use {known}")
    if not p.is_file():
        raise MeshReadError(where, "no such file")
    try:
        loaded = trimesh.load(str(p), force="mesh", process=True)
    except Exception as e:  # noqa: BLE001 - trimesh raises many kinds; translate once, here
        raise MeshReadError(where, f"{type(e).__name__}: {e}") from None
    if not isinstance(loaded, trimesh.Trimesh):
        raise MeshReadError(where, "the file holds no triangle mesh")
    if len(loaded.faces) == 0 or len(loaded.vertices) < 3:
        raise MeshEmptyError(where)
    return check_mesh(trimesh.Trimesh(np.array(loaded.vertices, dtype=float), np.array(loaded.faces), process=True),
                      where, in_frame)


def check_mesh(mesh: trimesh.Trimesh, where: str = "mesh", in_frame: bool = False) -> trimesh.Trimesh:
    """A shoe surface checked (faces, metres, manifold, degenerate faces; with `in_frame`, the
    shoe's frame) and wound outward, in place; returns the mesh. Raises a `ShoeError` subclass."""
    if len(mesh.faces) == 0:
        raise MeshEmptyError(where)

    extent = float(np.max(mesh.extents))
    if not (_SHOE_EXTENT_M[0] <= extent <= _SHOE_EXTENT_M[1]):
        raise MeshScaleError(where, extent, _scale_hint(extent))
    outside = np.maximum(mesh.bounds[0] - 0.0, 0.0) + np.maximum(0.0 - mesh.bounds[1], 0.0)
    if in_frame and float(np.linalg.norm(outside)) > 0.05:
        raise MeshFrameError(where, float(np.linalg.norm(outside)))

    degenerate = ~mesh.nondegenerate_faces(height=1e-12)
    if degenerate.sum() > _MAX_DEGENERATE_FRACTION * len(mesh.faces):
        raise MeshDegenerateError(where, int(degenerate.sum()), len(mesh.faces))
    if degenerate.any():
        mesh.update_faces(~degenerate)
        mesh.remove_unreferenced_vertices()
    _, counts = np.unique(mesh.edges_sorted, axis=0, return_counts=True)
    if np.any(counts > 2):
        raise MeshNonManifoldError(where, int(np.sum(counts > 2)))
    return orient_outward(mesh)


@functools.lru_cache(maxsize=16)
def _cached_mesh(path: str, mtime_ns: int, side: str) -> trimesh.Trimesh:
    mesh = load_mesh(path, in_frame=False) if side == "right" else mirror_y(_cached_mesh(path, mtime_ns, "right"))
    mesh.vertices.flags.writeable = False
    mesh.faces.flags.writeable = False
    return mesh


def cached_user_mesh(path: str | Path, side: str = "right") -> trimesh.Trimesh:
    """The shared, read-only surface of a user's mesh file, checked, in its own frame (re-read
    when the file changes). `twin.shoes.registration.registered_mesh` puts it in the shoe's frame."""
    p = Path(path)
    try:
        mtime = p.resolve().stat().st_mtime_ns
    except (OSError, ValueError):  # ValueError: a path with a NUL byte
        return load_mesh(p, in_frame=False)  # raises the right MeshReadError
    return _cached_mesh(str(p.resolve()), mtime, validate_side(side))
