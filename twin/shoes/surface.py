"""The surface the cell works on for one shoe: the user's mesh if the order gives one, else the model's last."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from twin.shoes.last import make_last
from twin.shoes.registration import registered_mesh
from twin.shoes.sizing import validate_side, validate_size

__all__ = ["shoe_mesh"]


def shoe_mesh(
    cell: Any, model: str, size_eu: float, side: str = "right", mesh_path: str | Path | None = None
) -> trimesh.Trimesh:
    """The surface the cell works on: the user's mesh if given, else the model's last at that size.

    `cell` is a `twin.cell.Cell`; the model must be one of `cell.shoe_models`. A user's
    mesh (the right shoe, in any frame) is registered to the model's last at `size_eu`
    and returned in the shoe's frame; one that does not fit raises `MeshFitError`.
    Returns a private copy the caller may modify.
    """
    table = cell.shoe_model(model)
    size = validate_size(size_eu)
    side = validate_side(side)
    if mesh_path is None:
        return make_last(table, size, side)
    m = registered_mesh(table, size, mesh_path, side).mesh
    return trimesh.Trimesh(np.array(m.vertices), np.array(m.faces), process=False)
