"""Sizes and sides: EU sizes 35 to 48 (whole or half), left and right, the left as the right's mirror.

The right shoe is the canonical one; the left is its mirror in y, faces re-wound so that
normals stay outward (`mirror_y`), for the parametric last and a user's mesh alike.
"""

from __future__ import annotations

import numpy as np
import trimesh

from twin.shoes.errors import ShoeError

__all__ = [
    "CANONICAL_SIZE_EU",
    "SIZE_RANGE_EU",
    "ShoeSizeError",
    "ShoeSideError",
    "validate_size",
    "validate_side",
    "mirror_y",
]

CANONICAL_SIZE_EU = 42.0  # templates are drawn on the right last of this size
SIZE_RANGE_EU = (35.0, 48.0)


class ShoeSizeError(ShoeError):
    def __init__(self, size_eu: object) -> None:
        lo, hi = SIZE_RANGE_EU
        super().__init__(f"shoe size {size_eu!r} is not valid: EU sizes {lo:g} to {hi:g}, whole or half")
        self.size_eu = size_eu
        self.valid = SIZE_RANGE_EU


class ShoeSideError(ShoeError):
    def __init__(self, side: object) -> None:
        super().__init__(f"shoe side {side!r} is not valid: 'left' or 'right'")
        self.side = side


def validate_size(size_eu: object) -> float:
    """The EU size as a float if it is 35 to 48, whole or half; `ShoeSizeError` otherwise."""
    if isinstance(size_eu, bool):
        raise ShoeSizeError(size_eu)
    try:
        s = float(size_eu)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ShoeSizeError(size_eu) from None
    lo, hi = SIZE_RANGE_EU
    if not (lo <= s <= hi) or abs(s * 2 - round(s * 2)) > 1e-9:
        raise ShoeSizeError(size_eu)
    return round(s * 2) / 2


def validate_side(side: object) -> str:
    if side not in ("left", "right"):
        raise ShoeSideError(side)
    return str(side)


def mirror_y(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The mirror image in y (right shoe to left), faces re-wound so normals stay outward."""
    v = np.array(mesh.vertices, dtype=float)
    v[:, 1] *= -1.0
    return trimesh.Trimesh(v, np.array(mesh.faces)[:, ::-1], process=False)
