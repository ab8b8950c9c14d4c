"""Registering a customer's mesh (a scanned shoe, in its own frame) to its type's last.

A scan comes in the scanner's frame: any rotation, any translation. Before templates
are projected onto it, it is put in the shoe's frame by a rigid registration to the
model's last at the order's size (the right last: a mesh a user gives is the right shoe):

1. coarse: the principal axes of the scan's surface onto the last's, with the four
   sign flips of a proper rotation, each also turned a quarter about the long axis
   (a shoe is about as tall as it is wide, so the two short axes may swap), and the
   identity (a mesh already in the shoe's frame); each candidate is refined by a
   short point-to-point ICP (`trimesh.registration.icp`) against points on the last,
   and the one that fits best is kept;
2. fine: point-to-plane ICP against the last's surface until it settles.

The residual is the RMS distance from the scan's surface to the last's and, the other
way, from the last (without its flat opening, which a scan does not have) to the
scan's; the larger is compared with the model's `[registration] max_rms_mm` (default
4 mm: a shoe of the ordered type and size lies within a few millimetres of its last
(the upper's leather is 1 to 3 mm thick), while one size off is ~3 mm at the toe and
a different type or a blob is ~8 mm and more). A mesh that does not fit is refused with
`MeshFitError`, which gives the residual and what to check; a mesh in millimetres
(or centimetres, inches) is refused by the extent check (`MeshScaleError`).
"""

from __future__ import annotations

import functools
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from twin.errors import ConfigError
from twin.shoes.errors import ShoeError
from twin.shoes.last import LastParams, cached_last
from twin.shoes.meshes import check_mesh, load_mesh
from twin.shoes.sizing import mirror_y, validate_side, validate_size

__all__ = [
    "DEFAULT_MAX_RMS_MM",
    "MeshFitError",
    "Registration",
    "RegistrationSettings",
    "register",
    "fit_to_last",
    "registered_mesh",
]

DEFAULT_MAX_RMS_MM = 4.0
_COARSE_SAMPLES = 400
_COARSE_TARGET = 6000
_DENSE_TARGET = 25000
_FINE_SAMPLES = 2000
_CHECK_SAMPLES = 2000
_FINE_ITERATIONS = 30
_SIZE_HINT_FRACTION = 0.04  # a length this far off the last's: name the size it looks like


class MeshFitError(ShoeError):
    """The mesh does not fit the ordered type's last at the ordered size, even after registration."""

    def __init__(self, where: str, model: str, size_eu: float, rms_mm: float, max_rms_mm: float,
                 hint: str) -> None:
        super().__init__(
            f"{where}: the mesh does not fit the {model} last at size {size_eu:g}: its surface lies "
            f"{rms_mm:.1f} mm RMS from the last after registration (at most {max_rms_mm:g} mm): {hint}"
        )
        self.path = where
        self.model = model
        self.size_eu = size_eu
        self.rms_mm = rms_mm
        self.max_rms_mm = max_rms_mm
        self.hint = hint


@dataclass(frozen=True)
class RegistrationSettings:
    """The `[registration]` table of a shoe model."""

    max_rms_mm: float = DEFAULT_MAX_RMS_MM

    @classmethod
    def from_table(cls, table: Mapping[str, Any] | None, where: str = "[registration]") -> RegistrationSettings:
        t = dict(table or {})
        unknown = sorted(set(t) - {"max_rms_mm"})
        if unknown:
            raise ConfigError(where, f"unknown key(s) {', '.join(unknown)}; known: max_rms_mm")
        try:
            v = float(t.get("max_rms_mm", DEFAULT_MAX_RMS_MM))
        except (TypeError, ValueError):
            raise ConfigError(where, "max_rms_mm must be a number [mm]") from None
        if not 0.1 <= v <= 50.0:
            raise ConfigError(where, f"max_rms_mm must lie between 0.1 and 50 mm, not {v:g}")
        return cls(v)


@dataclass(frozen=True, eq=False)
class Registration:
    """A mesh put in the shoe's frame: `mesh` = `matrix` applied to the scan."""

    mesh: trimesh.Trimesh  # in the shoe's frame
    matrix: np.ndarray  # (4, 4) scan frame -> shoe frame
    rms_m: float  # the scan's surface to the last's
    reverse_rms_m: float  # the last's (without the opening) to the scan's

    @property
    def residual_m(self) -> float:
        return max(self.rms_m, self.reverse_rms_m)


# ----------------------------------------------------------------- the registration itself
def _principal(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre and principal axes (columns, longest first, a proper rotation) of a point set."""
    c = points.mean(axis=0)
    w, v = np.linalg.eigh(np.cov((points - c).T))
    v = v[:, np.argsort(w)[::-1]]
    if np.linalg.det(v) < 0:
        v[:, 2] *= -1.0
    return c, v


def _candidates(scan_pts: np.ndarray, last_pts: np.ndarray) -> list[np.ndarray]:
    cs, vs = _principal(scan_pts)
    cl, vl = _principal(last_pts)
    quarter = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    out = [np.eye(4)]
    for flip in ((1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1)):
        for turn in (np.eye(3), quarter):
            R = vl @ turn @ np.diag(flip) @ vs.T
            T = np.eye(4)
            T[:3, :3] = R
            T[:3, 3] = cl - R @ cs
            out.append(T)
    return out


def _rms(d: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(d))))


def _point_to_plane(points: np.ndarray, target: np.ndarray, normals: np.ndarray, initial: np.ndarray) -> np.ndarray:
    """Point-to-plane ICP of `points` onto a dense sample of a surface (`target`, its `normals`)
    from `initial`; the (4, 4) transform. Each point is pulled onto the tangent plane at its
    nearest sample, which for samples ~2 mm apart is the surface to a few hundredths of a mm."""
    tree = cKDTree(target)
    T = np.array(initial, dtype=float)
    for _ in range(_FINE_ITERATIONS):
        p = trimesh.transform_points(points, T)
        d, i = tree.query(p)
        q, n = target[i], normals[i]
        keep = d <= max(3.0 * float(np.median(d)), 2e-3)  # trim stray points (a scan's clutter)
        p, q, n = p[keep], q[keep], n[keep]
        A = np.hstack([np.cross(p, n), n])
        b = -np.einsum("ij,ij->i", p - q, n)
        x, *_ = np.linalg.lstsq(A, b, rcond=None)
        step = np.eye(4)
        step[:3, :3] = Rotation.from_rotvec(x[:3]).as_matrix()
        step[:3, 3] = x[3:]
        T = step @ T
        if np.linalg.norm(x[:3]) < 1e-5 and np.linalg.norm(x[3:]) < 1e-6:  # 0.0006 deg, 1 um
            break
    return T


def _without_opening(last: trimesh.Trimesh) -> trimesh.Trimesh:
    """The last without its flat opening (faces at z = 0 facing up): what a scan of a shoe shows."""
    cap = (np.abs(last.triangles[:, :, 2]).max(axis=1) < 1e-6) & (last.face_normals[:, 2] > 0.99)
    return trimesh.Trimesh(last.vertices, last.faces[~cap], process=False)


def register(scan: trimesh.Trimesh, last: trimesh.Trimesh, seed: int = 0) -> Registration:
    """The rigid transform that puts `scan` (any frame, metres) on `last` (the shoe's frame), and the fit.

    Never refuses: `fit_to_last` judges the residual.
    """
    rng = np.random.default_rng(seed)
    scan_pts = trimesh.sample.sample_surface(scan, _FINE_SAMPLES + _CHECK_SAMPLES, seed=rng)[0]
    fine, check = scan_pts[:_FINE_SAMPLES], scan_pts[_FINE_SAMPLES:]
    dense, tri = trimesh.sample.sample_surface_even(last, _DENSE_TARGET, seed=rng)
    tree = cKDTree(dense)
    coarse_target = dense[:: max(1, len(dense) // _COARSE_TARGET)]

    best, best_cost = np.eye(4), np.inf
    coarse = fine[:_COARSE_SAMPLES]
    for T0 in _candidates(scan_pts, dense):
        T, _, _ = trimesh.registration.icp(coarse, coarse_target, initial=T0, threshold=1e-7, max_iterations=30,
                                           reflection=False, scale=False)
        cost = _rms(tree.query(trimesh.transform_points(coarse, T))[0])
        if cost < best_cost:
            best, best_cost = T, cost
    T = _point_to_plane(fine, dense, last.face_normals[tri], best)

    mesh = trimesh.Trimesh(np.array(scan.vertices), np.array(scan.faces), process=False)
    mesh.apply_transform(T)
    rms = _rms(trimesh.proximity.closest_point(last, trimesh.transform_points(check, T))[1])
    back = trimesh.sample.sample_surface(_without_opening(last), _CHECK_SAMPLES, seed=rng)[0]
    reverse = _rms(trimesh.proximity.closest_point(mesh, back)[1])
    return Registration(mesh, T, rms, reverse)


# ----------------------------------------------------------------- judged against the model
def _model_name(model: Mapping[str, Any]) -> str:
    return str(model.get("model", {}).get("name", "?"))


def _hint(model: Mapping[str, Any], size_eu: float, reg: Registration, last: trimesh.Trimesh) -> str:
    name = _model_name(model)
    length = float(np.ptp(reg.mesh.vertices[:, 0]))
    want = float(np.ptp(last.vertices[:, 0]))
    if abs(length - want) > _SIZE_HINT_FRACTION * want:
        try:
            p = LastParams.from_table(model.get("last", {}))
            like = f"about size {(length * 1000.0 - p.toe_allowance_mm) / p.paris_point_mm:.1f}"
        except ConfigError:
            like = "another size"
        return (f"it is {length * 1000:.0f} mm long, the last {want * 1000:.0f} mm ({like}): check the order's "
                f"size, or that the file is the whole shoe in metres")
    return (f"its shape is not a {name}'s: check the order's shoe type (the cell knows the types in "
            "config/shoes), that the file is the whole right shoe (a left shoe is mirrored: mirror it in y), "
            "and that stray parts of the scan (the stand, the floor) are cut away")


def fit_to_last(model: Mapping[str, Any], size_eu: float, scan: trimesh.Trimesh,
                where: str = "mesh") -> Registration:
    """`scan` (a right shoe, any frame) registered to the model's right last at `size_eu`, or refused.

    Raises `MeshScaleError` (not metres), the other mesh checks' errors, or `MeshFitError`
    (the residual after registration above the model's `[registration] max_rms_mm`).
    """
    size = validate_size(size_eu)
    name = _model_name(model)
    settings = RegistrationSettings.from_table(model.get("registration"),
                                               f"shoe model {name!r} [registration]")
    check_mesh(scan, where)
    last = cached_last(model, size, "right")
    reg = register(scan, last)
    if reg.residual_m * 1000.0 > settings.max_rms_mm:
        raise MeshFitError(where, name, size, reg.residual_m * 1000.0, settings.max_rms_mm,
                           _hint(model, size, reg, last))
    return reg


def _model_key(model: Mapping[str, Any]) -> str:
    keep = {k: model.get(k, {}) for k in ("model", "last", "grading", "registration")}
    return json.dumps(keep, sort_keys=True, default=str)


@functools.lru_cache(maxsize=32)
def _registered(model_key: str, size_eu: float, path: str, mtime_ns: int, side: str) -> Registration:
    if side == "left":
        r = _registered(model_key, size_eu, path, mtime_ns, "right")
        mesh = mirror_y(r.mesh)
        M = np.diag([1.0, -1.0, 1.0, 1.0])
        reg = Registration(mesh, M @ r.matrix, r.rms_m, r.reverse_rms_m)
    else:
        reg = fit_to_last(json.loads(model_key), size_eu, load_mesh(path, in_frame=False), path)
    reg.mesh.vertices.flags.writeable = False
    reg.mesh.faces.flags.writeable = False
    reg.matrix.flags.writeable = False
    return reg


def registered_mesh(model: Mapping[str, Any], size_eu: float, path: str | Path,
                    side: str = "right") -> Registration:
    """A user's mesh file (the right shoe, any frame) registered to the model's last; shared, read-only.

    The left shoe's is the mirror image of the right's. Cached by the file's path and
    modification time; raises a `ShoeError` subclass (`MeshFitError` when it does not fit).
    """
    p = Path(path)
    size, side = validate_size(size_eu), validate_side(side)
    try:
        rp = p.resolve()
        mtime = rp.stat().st_mtime_ns
    except (OSError, ValueError):  # ValueError: a path with a NUL byte
        load_mesh(p, in_frame=False)  # raises the right MeshReadError
        raise  # pragma: no cover - load_mesh raised
    return _registered(_model_key(model), size, str(rp), mtime, side)
