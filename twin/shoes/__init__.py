"""Shoe surfaces: the parametric last of a shoe model at any size, and meshes users give.

Every surface is in the shoe's frame (the last's frame): origin at the centre of the
shoe's top opening, x from the heel towards the toe, z up out of the opening,
y = z x x (the shoe's left side; for the right shoe the medial side). Metres.

The right shoe is the canonical one; the left is its mirror in y (faces re-wound so
normals stay outward). A mesh a user gives is the right shoe, in any frame (a
scanner's): it is registered into the shoe's frame, and its left is its mirror too.

The parametric last is a sweep of superelliptic cross-sections along the length:
plan-view width, sole and top profiles (fractions of the canonical last's length,
editable in the model's `[last]` table) with rounded heel and toe caps, the top clipped
flat at z = 0 where the opening is. Sizes are graded by shoemakers' rules (`grading`):
the length follows the Paris point, `size_eu * paris_point_mm + toe_allowance_mm`; the
ball width and girth take their own smaller steps (`[grading]`); the heel height stays.

A user's mesh (a scan, in any frame) is registered to the model's last at the order's
size (`registration`) and refused when it does not fit.

Modules: `sizing` (sizes, sides, the mirror), `grading` (the size steps), `last` (the
parametric last), `meshes` (users' meshes and their checks), `registration` (a scan onto
the last), `winding` (outward faces), `surface` (`shoe_mesh`), `errors` (`ShoeError`,
the root of every error here). Every name is importable from `twin.shoes`.
"""

from __future__ import annotations

from twin.shoes.errors import ShoeError
from twin.shoes.grading import Grading
from twin.shoes.last import LastParams, cached_last, make_last
from twin.shoes.meshes import (
    MESH_SUFFIXES,
    MeshDegenerateError,
    MeshEmptyError,
    MeshFrameError,
    MeshNonManifoldError,
    MeshReadError,
    MeshScaleError,
    cached_user_mesh,
    check_mesh,
    load_mesh,
)
from twin.shoes.registration import (
    DEFAULT_MAX_RMS_MM,
    MeshFitError,
    Registration,
    RegistrationSettings,
    fit_to_last,
    register,
    registered_mesh,
)
from twin.shoes.sizing import (
    CANONICAL_SIZE_EU,
    SIZE_RANGE_EU,
    ShoeSideError,
    ShoeSizeError,
    mirror_y,
    validate_side,
    validate_size,
)
from twin.shoes.surface import shoe_mesh
from twin.shoes.winding import orient_outward

__all__ = [
    "CANONICAL_SIZE_EU",
    "SIZE_RANGE_EU",
    "MESH_SUFFIXES",
    "ShoeError",
    "ShoeSizeError",
    "ShoeSideError",
    "MeshReadError",
    "MeshEmptyError",
    "MeshScaleError",
    "MeshFrameError",
    "MeshNonManifoldError",
    "MeshDegenerateError",
    "MeshFitError",
    "DEFAULT_MAX_RMS_MM",
    "Grading",
    "LastParams",
    "Registration",
    "RegistrationSettings",
    "register",
    "fit_to_last",
    "registered_mesh",
    "check_mesh",
    "validate_size",
    "validate_side",
    "make_last",
    "cached_last",
    "load_mesh",
    "cached_user_mesh",
    "orient_outward",
    "mirror_y",
    "shoe_mesh",
]
