"""Shoe types: every type's last and templates, at sizes 35 to 48 and both sides, measured on the meshes themselves."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from plant_bridge.cli import main
from twin.cell import load_cell
from twin.shoes import cached_last
from twin.templates import load_templates, project_all

TYPES = ("oxford", "ankle-boot", "sneaker")
REQUIRED = ("toe", "vamp", "quarter", "heel")  # what the plan library's `paths=` names
SIZES = (35.0, 38.5, 42.0, 45.5, 48.0)
MIRROR = np.array([1.0, -1.0, 1.0])


@pytest.fixture(scope="module")
def cell():
    return load_cell()


def test_the_cell_knows_three_types_and_lists_their_templates(cell, capsys):
    assert set(TYPES) <= set(cell.shoe_models)
    for model in TYPES:
        assert main(["templates", "list", "--model", model, "--json"]) == 0
        doc = json.loads(capsys.readouterr().out)
        assert set(REQUIRED) <= {t["name"] for t in doc["templates"]}, model


@pytest.mark.parametrize("model", TYPES)
def test_templates_are_drawn_on_the_types_own_canonical_last(cell, model):
    t = cell.shoe_model(model)
    canon = cached_last(t, 42)
    templates = load_templates(t)
    assert set(REQUIRED) <= set(templates)
    for tpl in templates.values():
        assert tpl.tools and all(tool in cell.tools for tool in tpl.tools)
        assert trimesh.proximity.closest_point(canon, tpl.points)[1].max() < 0.002, (model, tpl.name)


@pytest.mark.parametrize("model", TYPES)
def test_the_frame_is_the_opening(cell, model):
    """Origin at the centre of the flat top opening, z up out of it, x heel to toe; an opening a gripper enters."""
    m = cached_last(cell.shoe_model(model), 42)
    cap = np.abs(m.vertices[:, 2]) < 1e-9
    lo, hi = m.vertices[cap, :2].min(axis=0), m.vertices[cap, :2].max(axis=0)
    assert np.allclose((lo + hi) / 2, 0.0, atol=1e-9)
    assert m.bounds[1][2] == pytest.approx(0.0, abs=1e-9)
    length, width = hi - lo
    assert 0.09 < length < 0.14 and 0.04 < width < 0.08, (model, length, width)
    assert m.bounds[1][0] > 2 * -m.bounds[0][0]  # the toe lies forward


def test_the_ankle_boot_has_a_shaft(cell):
    """Above the same kind of foot, the boot's opening stands higher: its heel seat and its quarter lie deeper."""
    ox, boot = cached_last(cell.shoe_model("oxford"), 42), cached_last(cell.shoe_model("ankle-boot"), 42)

    def back_height(m: trimesh.Trimesh) -> float:  # from the opening down to the heel seat
        seat = trimesh.intersections.mesh_plane(m, [1, 0, 0], [m.bounds[0][0] + 0.12 * m.extents[0], 0, 0])
        return float(-seat[:, :, 2].min())

    assert back_height(boot) > back_height(ox) + 0.035
    assert boot.extents[2] > ox.extents[2] + 0.035
    # the shaft: at the middle of the opening's length the section is walled to the top
    sec = trimesh.intersections.mesh_plane(boot, [1, 0, 0], [0.0, 0, 0])
    near_top = sec[np.all(sec[:, :, 2] > -0.01, axis=1)]
    assert np.ptp(near_top[:, :, 1]) > 0.055
    q_boot = load_templates(cell.shoe_model("ankle-boot"))["quarter"].points[:, 2]
    q_ox = load_templates(cell.shoe_model("oxford"))["quarter"].points[:, 2]
    assert q_boot.mean() < q_ox.mean() - 0.01  # the quarter region runs taller, down the shaft


def test_the_sneaker_is_wider_with_less_heel(cell):
    ox, sn = cached_last(cell.shoe_model("oxford"), 42), cached_last(cell.shoe_model("sneaker"), 42)
    assert sn.extents[1] > ox.extents[1] + 0.002

    def pitch(m: trimesh.Trimesh) -> float:
        seat = trimesh.intersections.mesh_plane(m, [1, 0, 0], [m.bounds[0][0] + 0.12 * m.extents[0], 0, 0])
        return float(seat[:, :, 2].min() - m.bounds[0][2])

    assert pitch(sn) < pitch(ox) - 0.005


@pytest.mark.parametrize("side", ["right", "left"])
@pytest.mark.parametrize("model", TYPES)
def test_every_template_lands_outward_at_every_size(cell, model, side):
    t = cell.shoe_model(model)
    for size in SIZES:
        mesh = cached_last(t, size, side)
        assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0, (model, size)
        paths = project_all(cell, model, size, side)
        assert set(REQUIRED) <= set(paths)
        for name, p in paths.items():
            assert p.coverage >= 0.95, (model, size, side, name, p.coverage)
            _, dist, tri = trimesh.proximity.closest_point(mesh, p.points)
            assert dist.max() < 1e-3, (model, size, side, name, dist.max())
            cos = np.einsum("ij,ij->i", p.normals, mesh.face_normals[tri])
            assert cos.min() > 0.8, (model, size, side, name, cos.min())  # the mesh's own outward face normals
            if size in (35.0, 48.0):  # contains() is the slow check
                assert not np.any(mesh.contains(p.points + 0.002 * p.normals)), (model, size, name)
                assert np.all(mesh.contains(p.points - 0.002 * p.normals)), (model, size, name)


@pytest.mark.parametrize("model", ["ankle-boot", "sneaker"])
def test_left_is_the_mirror_of_the_right(cell, model):
    t = cell.shoe_model(model)
    r, l = cached_last(t, 39.5, "right"), cached_last(t, 39.5, "left")
    assert np.allclose(l.vertices, r.vertices * MIRROR)
    assert l.volume == pytest.approx(r.volume)
    pr, pl = project_all(cell, model, 39.5, "right"), project_all(cell, model, 39.5, "left")
    for name in pr:
        assert np.allclose(pl[name].points, pr[name].points * MIRROR)
        assert np.allclose(pl[name].normals, pr[name].normals * MIRROR)
