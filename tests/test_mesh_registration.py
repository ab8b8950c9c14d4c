"""Customers' meshes registered to the type's last: a known rigid transform recovered, misfits and units refused."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from tests.scans import rigid, scan_of
from twin.cell import load_cell
from twin.errors import ConfigError
from twin.shoes import (
    MeshFitError,
    MeshScaleError,
    ShoeError,
    cached_last,
    fit_to_last,
    make_last,
    register,
    registered_mesh,
    shoe_mesh,
)
from twin.templates import project_all

TYPES = ("oxford", "ankle-boot", "sneaker")
EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


@pytest.fixture(scope="module")
def cell():
    return load_cell()


def error_of(found: np.ndarray, known: np.ndarray) -> tuple[float, float]:
    """Rotation [deg] and translation [mm] of `found` @ `known` (the identity if `found` undoes `known`)."""
    E = np.asarray(found) @ known
    return float(np.degrees(Rotation.from_matrix(E[:3, :3]).magnitude())), float(np.linalg.norm(E[:3, 3]) * 1000)


@pytest.mark.parametrize("model,size,seed", [("oxford", 42.0, 1), ("ankle-boot", 37.5, 2), ("sneaker", 46.0, 3)])
def test_a_known_rigid_transform_is_recovered(cell, model, size, seed):
    t = cell.shoe_model(model)
    last = cached_last(t, size)
    known = rigid(seed)
    scan = make_last(t, size)
    scan.vertices += np.random.default_rng(seed).normal(0.0, 0.0002, scan.vertices.shape)  # a scanner's noise
    scan.apply_transform(known)
    reg = fit_to_last(t, size, scan)
    deg, mm = error_of(reg.matrix, known)
    assert deg < 1.0 and mm < 1.0, (deg, mm)
    assert reg.rms_m < 0.0005 and reg.reverse_rms_m < 0.0005
    # the registered mesh is in the shoe's frame: its vertices are the last's, within the noise
    assert np.abs(reg.mesh.vertices - last.vertices).max() < 0.0015
    assert np.allclose(reg.mesh.bounds, last.bounds, atol=0.001)


def test_a_scan_like_mesh_is_registered_and_the_fit_reported(cell):
    t = cell.shoe_model("oxford")
    known = rigid(11)
    scan = scan_of(cached_last(t, 44), seed=11, bumps_mm=2.0, open_top=True, frame=known)
    reg = fit_to_last(t, 44, scan)
    deg, mm = error_of(reg.matrix, known)
    assert deg < 1.0 and mm < 1.5, (deg, mm)  # the bumps (up to 2 mm outward) shift it a little
    assert 0.0003 < reg.rms_m < 0.002  # the bumps, seen by an independent distance query:
    d = trimesh.proximity.closest_point(cached_last(t, 44), reg.mesh.vertices)[1]
    assert float(np.sqrt(np.mean(d**2))) == pytest.approx(reg.rms_m, abs=0.0005)


def test_the_same_type_a_size_or_two_off_still_fits_three_off_does_not(cell):
    t = cell.shoe_model("oxford")
    assert fit_to_last(t, 42, make_last(t, 43)).residual_m < 0.002
    with pytest.raises(MeshFitError) as e:
        fit_to_last(t, 42, make_last(t, 45.5))
    assert "about size 45" in str(e.value) and "check the order's size" in str(e.value)


def test_a_millimetre_mesh_is_refused_naming_the_units(cell, tmp_path):
    t = cell.shoe_model("oxford")
    mm = make_last(t, 42)
    mm.apply_scale(1000.0)
    mm.apply_transform(rigid(4, reach_m=300.0))
    with pytest.raises(MeshScaleError) as e:
        fit_to_last(t, 42, mm)
    assert "millimetres" in str(e.value) and "scale by 0.001" in str(e.value)
    path = tmp_path / "mm.stl"
    mm.export(path)
    with pytest.raises(MeshScaleError, match="millimetres"):
        shoe_mesh(cell, "oxford", 42, "right", path)


def test_a_sphere_is_refused_with_its_residual(cell):
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.1)
    sphere.apply_translation([0.3, -0.2, 0.5])
    with pytest.raises(MeshFitError) as e:
        fit_to_last(cell.shoe_model("oxford"), 42, sphere)
    assert e.value.rms_mm > 10.0 and e.value.max_rms_mm == 4.0
    assert f"{e.value.rms_mm:.1f} mm RMS" in str(e.value) and "at most 4 mm" in str(e.value)
    assert isinstance(e.value, ShoeError)


@pytest.mark.parametrize("mesh_of,ordered", [("ankle-boot", "oxford"), ("oxford", "ankle-boot"),
                                             ("ankle-boot", "sneaker")])
def test_a_shoe_of_another_shape_is_refused_with_its_residual(cell, mesh_of, ordered):
    scan = make_last(cell.shoe_model(mesh_of), 42)
    scan.apply_transform(rigid(7))
    with pytest.raises(MeshFitError) as e:
        fit_to_last(cell.shoe_model(ordered), 42, scan)
    assert e.value.rms_mm > 6.0 and ordered in str(e.value) and "shoe type" in str(e.value)


def test_registered_files_are_cached_mirrored_and_reread(cell, tmp_path):
    t = cell.shoe_model("sneaker")
    path = tmp_path / "scan.ply"
    scan_of(cached_last(t, 40), seed=8).export(path)
    right = registered_mesh(t, 40, path)
    assert registered_mesh(t, 40, path) is right
    left = registered_mesh(t, 40, path, "left")
    assert np.allclose(left.mesh.vertices, right.mesh.vertices * [1.0, -1.0, 1.0])
    assert left.mesh.volume == pytest.approx(right.mesh.volume)
    assert shoe_mesh(cell, "sneaker", 40, "left", path).volume == pytest.approx(left.mesh.volume)
    # a new scan in the same file is read again
    scan_of(cached_last(t, 40), seed=9).export(path)
    st = path.stat()
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    assert registered_mesh(t, 40, path) is not right


def test_templates_land_on_a_registered_scan_of_every_type(cell, tmp_path):
    for i, model in enumerate(TYPES):
        t = cell.shoe_model(model)
        path = tmp_path / f"{model}.stl"
        scan_of(cached_last(t, 41), seed=20 + i).export(path)
        mesh = registered_mesh(t, 41, path).mesh
        for name, p in project_all(cell, model, 41, "right", path).items():
            assert p.coverage >= 0.95, (model, name, p.coverage)
            _, dist, tri = trimesh.proximity.closest_point(mesh, p.points)
            assert dist.max() < 1e-3
            assert np.einsum("ij,ij->i", p.normals, mesh.face_normals[tri]).min() > 0.5, (model, name)


def test_the_last_itself_registers_to_itself(cell):
    last = cached_last(cell.shoe_model("oxford"), 42)
    reg = register(last, last)
    deg, mm = error_of(reg.matrix, np.eye(4))
    assert deg < 0.05 and mm < 0.05


@pytest.mark.parametrize("table,words", [({"max_rms_mm": 0.0}, "max_rms_mm must lie"),
                                         ({"max_rms_mm": "loose"}, "must be a number"),
                                         ({"rms": 4.0}, "unknown key")])
def test_bad_registration_settings_are_config_errors(cell, table, words):
    model = {**cell.shoe_model("oxford"), "registration": table}
    with pytest.raises(ConfigError) as e:
        fit_to_last(model, 42, make_last(cell.shoe_model("oxford"), 42))
    assert words in str(e.value) and "[registration]" in str(e.value)


def test_the_example_scan_fits_and_the_free_form_example_does_not(cell):
    """examples/scan-oxford-42.stl: a size-42 oxford as a scanner gives it (bumps, noise, the scanner's frame)."""
    ox = cell.shoe_model("oxford")
    scan = EXAMPLES / "scan-oxford-42.stl"
    raw = trimesh.load(scan, force="mesh")
    assert np.linalg.norm(raw.bounds.mean(axis=0)) > 0.1  # not in the shoe's frame
    reg = registered_mesh(ox, 42, scan)
    assert reg.residual_m < 0.002
    last = cached_last(ox, 42)
    assert np.allclose(reg.mesh.bounds, last.bounds, atol=0.004)
    for name, p in project_all(cell, "oxford", 42, "right", scan).items():
        assert p.coverage >= 0.95, name
    with pytest.raises(MeshFitError) as e:
        registered_mesh(ox, 42, EXAMPLES / "freeform.stl")
    assert e.value.rms_mm > 8.0
