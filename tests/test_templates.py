"""Trajectory templates: loading, projection onto every size and side and onto foreign meshes,
the projected paths' properties, and the `templates` command."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from plant_bridge.cli import main
from tests.meshes import blob
from tests.scans import scan_of
from twin.cell import load_cell
from twin.errors import ConfigError, UnknownName
from twin.optimiser.tasks import path_task, tool_contact
from twin.paths import ProjectedPath, resample_polyline, rpy_matrix
from twin.shoes import MeshFitError, cached_last, registered_mesh, shoe_mesh
from twin.templates import (
    Template,
    TemplateMissError,
    load_templates,
    project,
    project_all,
)

SIZES = [35.0 + 0.5 * k for k in range(27)]
REQUIRED = ("toe", "vamp", "quarter", "heel")
EXAMPLE_MESH = Path(__file__).resolve().parent.parent / "examples" / "freeform.stl"
MIRROR = np.array([1.0, -1.0, 1.0])


@pytest.fixture(scope="module")
def cell():
    return load_cell()


@pytest.fixture(scope="module")
def oxford(cell):
    return cell.shoe_model("oxford")




def check_on_surface(path: ProjectedPath, mesh: trimesh.Trimesh, outward: bool = True,
                     facets: trimesh.Trimesh | None = None) -> None:
    """The path on `mesh`, its normals unit and facing as the facets of `facets` (default: `mesh`) there."""
    _, dist, tri = trimesh.proximity.closest_point(mesh, path.points)
    assert dist.max() < 1e-3, (path.name, dist.max())
    assert np.allclose(np.linalg.norm(path.normals, axis=1), 1.0)
    if facets is not None:
        _, _, tri = trimesh.proximity.closest_point(facets, path.points)
    ref = mesh if facets is None else facets
    assert np.all(np.einsum("ij,ij->i", path.normals, ref.face_normals[tri]) > 0.5), path.name
    if outward:
        assert not np.any(mesh.contains(path.points + 0.002 * path.normals)), path.name
        assert np.all(mesh.contains(path.points - 0.002 * path.normals)), path.name


def check_even(path: ProjectedPath, spacing: float, rtol: float = 0.02) -> None:
    seg = np.linalg.norm(np.diff(path.points, axis=0), axis=1)
    assert np.allclose(seg, path.spacing, rtol=rtol), (path.name, seg.min(), seg.max(), path.spacing)
    assert path.spacing == pytest.approx(spacing, rel=0.25)
    assert path.arc_length() == pytest.approx(seg.sum())


# ----------------------------------------------------------------- the templates as data
def test_the_oxford_templates(cell, oxford):
    templates = load_templates(oxford)
    assert set(REQUIRED) <= set(templates)
    for t in templates.values():
        assert isinstance(t, Template) and t.points.shape[1] == 3 and len(t.points) >= 2
        assert t.tools and all(tool in cell.tools for tool in t.tools), t.tools
        assert 0.001 <= t.spacing <= 0.02
        assert len(t.orientation_rpy_deg) == 3
    assert set(cell.shoe_models["oxford"]["templates"]) == set(templates)


def test_waypoints_lie_near_the_canonical_last(oxford):
    canon = cached_last(oxford, 42)
    for t in load_templates(oxford).values():
        assert trimesh.proximity.closest_point(canon, t.points)[1].max() < 0.002, t.name


@pytest.mark.parametrize(
    "change,words",
    [
        ({"points": [[0.1, 0.0, 0.0]]}, "at least two"),
        ({"points": "toe"}, "points"),
        ({"points": [[100.0, 0.0, 0.0], [101.0, 0.0, 0.0]]}, "metres"),
        ({"spacing": 0.5}, "spacing"),
        ({"yaw_deg": 270.0}, "yaw_deg"),
        ({"tools": "sponge"}, "tools"),
        ({"tool_angles_deg": {"grinder": [0.0, 10.0, 0.0]}}, "grinder"),
        ({"tool_angles_deg": {"spray-gun": [0.0, 10.0]}}, "three angles"),
        ({"tool_angles_deg": {"spray-gun": [0.0, 200.0, 0.0]}}, "three angles"),
        ({"tool_angles_deg": [0.0, 10.0, 0.0]}, "tool_angles_deg"),
    ],
)
def test_bad_templates_are_config_errors(oxford, change, words):
    table = {**oxford, "templates": {"toe": {**oxford["templates"]["toe"], **change}}}
    with pytest.raises(ConfigError) as e:
        load_templates(table)
    assert words in str(e.value) and "templates.toe" in str(e.value)
    with pytest.raises(ConfigError):
        load_templates({"model": {"name": "bare"}})


# ----------------------------------------------------------------- projection onto lasts
@pytest.mark.parametrize("side", ["right", "left"])
def test_every_template_lands_on_every_size(cell, oxford, side):
    templates = load_templates(oxford)
    for size in SIZES:
        mesh = cached_last(oxford, size, side)
        paths = project_all(cell, "oxford", size, side)
        assert list(paths) == list(templates)
        for name, p in paths.items():
            assert p.coverage >= 0.95, (size, side, name, p.coverage)
            outward = size in (35.0, 42.0, 48.0)  # contains() is the slow check: three sizes
            check_on_surface(p, mesh, outward=outward)
            check_even(p, templates[name].spacing)
            assert p.orientation_rpy_deg == (
                templates[name].orientation_rpy_deg
                if side == "right"
                else tuple(a * s for a, s in zip(templates[name].orientation_rpy_deg, (-1, 1, -1), strict=True))
            )


def test_projection_on_the_canonical_last_keeps_the_waypoints(oxford):
    canon = cached_last(oxford, 42)
    for t in load_templates(oxford).values():
        p = project(t, canon, canon)
        assert p.coverage == 1.0
        d = np.min(np.linalg.norm(t.points[:, None, :] - p.points[None, :, :], axis=2), axis=1)
        assert d.max() < 0.003 + p.spacing / 2, (t.name, d.max())  # every waypoint is passed
        assert np.linalg.norm(p.points[0] - t.points[0]) < 0.002
        assert np.linalg.norm(p.points[-1] - t.points[-1]) < 0.002


def test_paths_grow_with_the_shoe_between_its_width_and_length_steps(cell, oxford):
    """Length, width and height grade by different steps: a path's length grows by a factor
    between the smallest and the largest of the last's own extent ratios (its bounding box)."""
    small, large = project_all(cell, "oxford", 35), project_all(cell, "oxford", 48)
    ratios = cached_last(oxford, 48).extents / cached_last(oxford, 35).extents
    assert ratios[0] == pytest.approx((48 * 6.667 + 10) / (35 * 6.667 + 10), rel=1e-6)
    for name in REQUIRED:
        r = large[name].arc_length() / small[name].arc_length()
        assert ratios.min() - 0.02 < r < ratios.max() + 0.02, (name, r, ratios)


def test_left_paths_mirror_the_right(cell):
    r, l = project_all(cell, "oxford", 44.5, "right"), project_all(cell, "oxford", 44.5, "left")
    for name in r:
        assert np.allclose(l[name].points, r[name].points * MIRROR)
        assert np.allclose(l[name].normals, r[name].normals * MIRROR)
        D = np.diag(MIRROR)
        assert np.allclose(l[name].frames(), MIRROR[None, :, None] * r[name].frames() @ D)


def test_project_all_selects_caches_and_refuses_unknown_names(cell):
    a = project_all(cell, "oxford", 41, names=["heel", "toe"])
    assert list(a) == ["heel", "toe"]
    assert project_all(cell, "oxford", 41, names=["toe"])["toe"] is a["toe"]
    with pytest.raises(UnknownName) as e:
        project_all(cell, "oxford", 41, names=["sole"])
    assert "vamp" in str(e.value)
    with pytest.raises(UnknownName):
        project_all(cell, "derby", 41)


# ----------------------------------------------------------------- foreign meshes
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_templates_land_on_a_foreign_free_form_mesh(oxford, seed):
    mesh = blob(seed)
    canon = cached_last(oxford, 42)
    coverage = {}
    for t in load_templates(oxford).values():
        p = project(t, mesh, canon)
        coverage[t.name] = p.coverage
        assert 0.0 < p.coverage <= 1.0
        check_on_surface(p, mesh)
        check_even(p, t.spacing, rtol=0.1)  # a coarse faceted blob: chords across facets
        assert len(p) >= 5
        jumps = np.linalg.norm(np.diff(p.points, axis=0), axis=1)
        assert jumps.max() < 1.1 * p.spacing  # no chord across the shoe
    assert np.mean(list(coverage.values())) >= 0.7, coverage


def test_project_all_on_a_user_mesh_file(cell, oxford, tmp_path):
    """A scan of a size-42 oxford in the scanner's frame: registered, then every template lands on it."""
    path = tmp_path / "shoe.ply"
    scan_of(cached_last(oxford, 42), seed=5).export(path)
    right = project_all(cell, "oxford", 42, "right", path)
    left = project_all(cell, "oxford", 42, "left", path)
    on_last = project_all(cell, "oxford", 42, "right")
    mesh = registered_mesh(oxford, 42, path).mesh
    for name, p in right.items():
        assert p.coverage >= 0.95, (name, p.coverage)
        # the noisy scan's own facets are no normal oracle near the toe's tip (0.2 mm noise on facets 0.2 mm
        # wide there tilts them by up to 66 degrees): the noise-free last the scan was made from is
        check_on_surface(p, mesh, facets=cached_last(oxford, 42))
        assert np.allclose(left[name].points, p.points * MIRROR)
        # the registered scan is the last within its bumps: so are the paths on it
        d = np.linalg.norm(on_last[name].points[:, None, :] - p.points[None, :, :], axis=2).min(axis=1)
        assert d.max() < 0.004, (name, d.max())


def test_a_mesh_that_is_not_the_shoe_is_refused(cell, tmp_path):
    path = tmp_path / "blob.ply"
    blob(5).export(path)
    with pytest.raises(MeshFitError) as e:
        project_all(cell, "oxford", 42, "right", path)
    assert e.value.rms_mm > 4.0 and f"{e.value.rms_mm:.1f} mm RMS" in str(e.value)
    with pytest.raises(MeshFitError):
        project_all(cell, "oxford", 42, "right", EXAMPLE_MESH)  # the free-form example is no oxford


def test_a_template_that_cannot_land_raises(oxford):
    toe = load_templates(oxford)["toe"]
    tight = Template(toe.name, toe.points, toe.tools, toe.spacing, max_offset=0.001)
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    sphere.apply_translation([0.07, 0.0, -0.1])
    with pytest.raises(TemplateMissError) as e:
        project(tight, sphere, cached_last(oxford, 42))
    assert e.value.name == "toe" and e.value.hits < 2


# ----------------------------------------------------------------- paths
@settings(max_examples=40, deadline=None)
@given(
    st.integers(min_value=0, max_value=2**31 - 1),
    st.integers(min_value=2, max_value=30),
    st.floats(min_value=0.001, max_value=0.02),
)
def test_resample_polyline_is_even_and_keeps_the_ends(seed, n, spacing):
    pts = np.cumsum(np.random.default_rng(seed).normal(0.0, 0.01, (n, 3)), axis=0)
    out, used = resample_polyline(pts, spacing)
    assert np.allclose(out[0], pts[0]) and np.allclose(out[-1], pts[-1])
    length = np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1))
    if length > 0:
        steps = len(out) - 1
        assert used == pytest.approx(length / steps)
        assert abs(steps - length / spacing) <= 0.5 + 1e-9 or steps == 1


@settings(max_examples=30, deadline=None)
@given(
    st.floats(min_value=-180, max_value=180),
    st.floats(min_value=-80, max_value=80),
    st.floats(min_value=-180, max_value=180),
)
def test_orientation_offsets_turn_the_tool(cell, roll, pitch, yaw):
    base = project_all(cell, "oxford", 42, names=["vamp"])["vamp"]
    p = ProjectedPath("vamp", base.points, base.normals, base.spacing, 1.0, (roll, pitch, yaw))
    F0 = ProjectedPath("vamp", base.points, base.normals, base.spacing, 1.0).frames()
    F = p.frames()
    assert np.allclose(F0[:, :, 2], base.normals)  # default: tool axis along the normal
    assert np.allclose(F @ F.transpose(0, 2, 1), np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(F), 1.0)
    cos_tilt = np.einsum("ij,ij->i", F[:, :, 2], base.normals)
    expected = np.cos(np.radians(roll)) * np.cos(np.radians(pitch))  # yaw turns about the axis only
    assert np.allclose(cos_tilt, expected, atol=1e-9)
    assert np.allclose(rpy_matrix(roll, pitch, yaw)[2, 2], expected)


def test_a_tools_own_angles_turn_that_tool_only(cell):
    """The sneaker's toe: the gun at its own pitch (-30 degrees in sneaker.toml), the sponge and the felts along
    the normal. The oracle: the angle between each task's pressing axis and the mesh's surface normal there,
    and the pitch read from the raw file; on the left shoe the same (pitch survives the mirror)."""
    import tomllib

    raw = tomllib.loads((Path(__file__).resolve().parent.parent / "config/shoes/sneaker.toml").read_text())
    pitch = raw["templates"]["toe"]["tool_angles_deg"]["spray-gun"][1]
    assert pitch != 0.0
    for side in ("right", "left"):
        toe = project_all(cell, "sneaker", 42, side, names=["toe"])["toe"]
        mesh = shoe_mesh(cell, "sneaker", 42, side)
        _, _, tri = trimesh.proximity.closest_point(mesh, toe.points)
        n = mesh.face_normals[tri]
        for tool, want in (("spray-gun", abs(pitch)), ("sponge", 0.0), ("hard-brush", 0.0)):
            task = path_task(cell, toe, tool_contact(cell, tool, 0.0), "paper")
            off = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", -task.axes, n), -1.0, 1.0)))
            assert np.all(np.abs(off - want) < 4.0), (side, tool, off.min(), off.max())  # facets within 4 of smooth


def test_yaw_turns_about_the_normal(cell):
    base = project_all(cell, "oxford", 42, names=["toe"])["toe"]
    F0 = base.frames()
    F = ProjectedPath("toe", base.points, base.normals, base.spacing, 1.0, (0.0, 0.0, 90.0)).frames()
    assert np.allclose(F[:, :, 2], F0[:, :, 2])
    assert np.allclose(F[:, :, 0], F0[:, :, 1])  # x turned onto y
    tangent = np.gradient(base.points, axis=0)
    assert np.all(np.einsum("ij,ij->i", F0[:, :, 0], tangent) > 0)  # x follows the travel


# ----------------------------------------------------------------- the command
def _png_ok(path: Path) -> None:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(data) > 30_000
    import matplotlib.image

    img = matplotlib.image.imread(path)
    assert img.shape[0] > 400 and img.shape[1] > 600
    assert np.std(img[..., :3]) > 0.05  # not a blank page


def test_templates_show_writes_a_png(tmp_path, capsys):
    out = tmp_path / "pics" / "oxford-42.png"
    assert main(["templates", "show", "--model", "oxford", "--size", "42", "--out", str(out)]) == 0
    _png_ok(out)
    text = capsys.readouterr().out
    assert all(name in text for name in REQUIRED) and "coverage" in text


def test_templates_show_json_on_a_mesh(oxford, tmp_path, capsys):
    out = tmp_path / "mesh.png"
    scan = tmp_path / "scan.stl"
    scan_of(cached_last(oxford, 40.5), seed=2).export(scan)
    args = ["templates", "show", "--model", "oxford", "--size", "40.5", "--side", "left"]
    args += [
        "--mesh",
        str(scan),
        "--paths",
        "toe,heel",
        "--tool",
        "sponge",
        "--out",
        str(out),
        "--json",
    ]
    assert main(args) == 0
    _png_ok(out)
    doc = json.loads(capsys.readouterr().out)
    assert doc["side"] == "left" and doc["size_eu"] == 40.5
    assert [p["name"] for p in doc["paths"]] == ["toe", "heel"]
    assert all(p["tool"] == "sponge" and 0 < p["coverage"] <= 1 for p in doc["paths"])


@pytest.mark.parametrize(
    "extra,words",
    [
        (["--size", "50"], "35 to 48"),
        (["--size", "42", "--side", "up"], "'left' or 'right'"),
        (["--size", "42", "--model", "brogue"], "unknown shoe model"),
        (["--size", "42", "--mesh", "nowhere.stl"], "no such file"),
        (["--size", "42", "--paths", "sole"], "unknown template"),
        (["--size", "42", "--tool", "hammer"], "unknown tool"),
    ],
)
def test_templates_show_bad_input_is_one_line(tmp_path, capsys, extra, words):
    args = ["templates", "show", "--model", "oxford", "--out", str(tmp_path / "x.png"), *extra]
    assert main(args) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("finishing-cell: error: ") and words in err[0], err
    assert not (tmp_path / "x.png").exists()


def test_templates_list_json(capsys):
    assert main(["templates", "list", "--model", "oxford", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert set(REQUIRED) <= {t["name"] for t in doc["templates"]}
