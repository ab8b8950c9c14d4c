"""Shoe surfaces: the parametric last at every size and side, and user meshes with their errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.meshes import blob
from twin.cell import load_cell
from twin.errors import ConfigError, TwinError, UnknownName
from twin.shoes import (
    MeshDegenerateError,
    MeshEmptyError,
    MeshFrameError,
    MeshNonManifoldError,
    MeshReadError,
    MeshScaleError,
    ShoeError,
    ShoeSideError,
    ShoeSizeError,
    cached_last,
    load_mesh,
    make_last,
    shoe_mesh,
    validate_side,
    validate_size,
)

SIZES = [35.0 + 0.5 * k for k in range(27)]
EXAMPLE_MESH = Path(__file__).resolve().parent.parent / "examples" / "freeform.stl"


@pytest.fixture(scope="module")
def cell():
    return load_cell()


@pytest.fixture(scope="module")
def oxford(cell):
    return cell.shoe_model("oxford")




def outward_fraction(mesh: trimesh.Trimesh, seed: int, n: int = 200, eps: float = 1e-3) -> float:
    """Fraction of sampled faces whose centre + eps*normal is outside and centre - eps*normal inside."""
    rng = np.random.default_rng(seed)
    f = rng.choice(len(mesh.faces), size=min(n, len(mesh.faces)), replace=False)
    c, nrm = mesh.triangles_center[f], mesh.face_normals[f]
    out = ~mesh.contains(c + eps * nrm)
    inside = mesh.contains(c - eps * nrm)
    return float(np.mean(out & inside))


# ----------------------------------------------------------------- sizes and sides
@pytest.mark.parametrize("good", [35, 35.5, 42, "42", 47.5, 48.0])
def test_validate_size_accepts_whole_and_half_sizes(good):
    assert validate_size(good) == float(good)


@pytest.mark.parametrize("bad", [34.5, 48.5, 42.3, 0, -40, True, "big", None, float("nan")])
def test_validate_size_rejects_with_the_valid_range(bad):
    with pytest.raises(ShoeSizeError) as e:
        validate_size(bad)
    assert "35 to 48" in str(e.value)
    assert isinstance(e.value, ShoeError) and isinstance(e.value, TwinError)


@given(st.integers(min_value=70, max_value=96))
def test_validate_size_every_half_size(k):
    assert validate_size(k / 2) == k / 2


def test_validate_side():
    assert validate_side("left") == "left" and validate_side("right") == "right"
    with pytest.raises(ShoeSideError):
        validate_side("both")


# ----------------------------------------------------------------- the parametric last
@pytest.mark.parametrize("side", ["right", "left"])
def test_last_is_a_watertight_shoe_at_every_size(oxford, side):
    for size in SIZES:
        m = cached_last(oxford, size, side)
        assert m.is_watertight and m.is_winding_consistent, size
        assert m.volume > 0, size
        assert 2000 <= len(m.faces) <= 40000  # facets within 3 degrees; small enough for PyBullet
        lo, hi = m.bounds
        assert lo[0] < 0 < hi[0] and lo[1] < 0 < hi[1]  # the origin lies over the shoe
        assert hi[2] == pytest.approx(0.0, abs=1e-9)  # the opening is at z = 0
        assert -0.125 < lo[2] < -0.085, (size, lo[2])  # the sole
        assert hi[0] > 2 * -lo[0]  # the toe is farther from the opening than the heel


def test_last_length_follows_the_paris_point(oxford):
    for size in SIZES:
        length = float(np.ptp(cached_last(oxford, size).vertices[:, 0]))
        assert length == pytest.approx((size * 6.667 + 10.0) / 1000.0, rel=1e-6)


def test_sizes_are_graded_not_magnified(oxford):
    """Shoemakers' grading (tests/test_shoe_grading.py has the steps): widths grow slower than the length."""
    small, large = cached_last(oxford, 35), cached_last(oxford, 48)
    ratio = large.extents / small.extents
    assert ratio[1] < ratio[0] - 0.05 and ratio[2] < ratio[0]


def test_origin_is_the_centre_of_the_flat_opening(oxford):
    m = cached_last(oxford, 42)
    cap = np.abs(m.vertices[:, 2]) < 1e-9
    assert cap.sum() > 20
    lo, hi = m.vertices[cap, :2].min(axis=0), m.vertices[cap, :2].max(axis=0)
    assert np.allclose((lo + hi) / 2, 0.0, atol=1e-9)
    top = m.face_normals[np.all(np.abs(m.triangles[:, :, 2]) < 1e-9, axis=1)]
    assert len(top) > 0 and np.allclose(top, [0, 0, 1], atol=1e-9)


@pytest.mark.parametrize("size,side,seed", [(35, "right", 1), (42, "left", 2), (48, "right", 3), (40.5, "left", 4)])
def test_last_normals_point_outward(oxford, size, side, seed):
    assert outward_fraction(cached_last(oxford, size, side), seed) == 1.0


def test_left_is_the_mirror_of_the_right(oxford):
    for size in (35, 42.5, 48):
        r, l = cached_last(oxford, size, "right"), cached_last(oxford, size, "left")
        assert np.allclose(l.vertices, r.vertices * [1, -1, 1])
        assert np.allclose(l.face_normals, r.face_normals * [1, -1, 1])
        assert l.volume == pytest.approx(r.volume)


def test_the_toe_leans_medially(oxford):
    r = cached_last(oxford, 42, "right")
    toe = r.vertices[r.vertices[:, 0] > r.bounds[1][0] - 0.01]
    assert toe[:, 1].mean() > 0.002  # +y is medial on the right shoe


def test_make_last_gives_a_private_copy(oxford):
    a = make_last(oxford, 42)
    a.vertices[:, 0] += 1.0
    assert make_last(oxford, 42).bounds[1][0] < 0.5
    assert cached_last(oxford, 42) is cached_last(oxford, 42.0)


@pytest.mark.parametrize(
    "change,words",
    [
        ({"kind": "spline"}, "kind"),
        ({"width": [[0.0, 0.2], [0.5, 0.3], [0.4, 0.3], [1.0, 0.2]]}, "increase"),
        ({"sole": [[0.2, -0.3], [1.0, -0.3]]}, "span 0 to 1"),
        ({"heel_round": 0.7}, "heel_round"),
        ({"rings": 3}, "rings"),
    ],
)
def test_bad_last_parameters_are_config_errors(oxford, change, words):
    model = {"model": {"name": "broken"}, "last": {**oxford["last"], **change}}
    with pytest.raises(ConfigError) as e:
        make_last(model, 42)
    assert words in str(e.value)


# ----------------------------------------------------------------- user meshes
@pytest.mark.parametrize("suffix", [".stl", ".obj", ".ply"])
def test_load_mesh_reads_every_format(tmp_path, suffix):
    src = blob(1)
    path = tmp_path / f"shoe{suffix}"
    src.export(path)
    m = load_mesh(path)
    assert m.is_watertight and m.volume > 0
    assert np.allclose(m.bounds, src.bounds, atol=1e-6)
    assert outward_fraction(m, seed=5) == 1.0


def test_load_mesh_turns_inverted_and_inconsistent_faces_outward(tmp_path):
    src = blob(2)
    inverted = trimesh.Trimesh(src.vertices, src.faces[:, ::-1], process=False)
    inverted.export(tmp_path / "inverted.ply")
    rng = np.random.default_rng(7)
    faces = np.array(src.faces)
    flip = rng.random(len(faces)) < 0.3
    faces[flip] = faces[flip][:, ::-1]
    trimesh.Trimesh(src.vertices, faces, process=False).export(tmp_path / "mixed.ply")
    for name in ("inverted.ply", "mixed.ply"):
        m = load_mesh(tmp_path / name)
        assert m.is_winding_consistent and m.volume > 0, name
        assert outward_fraction(m, seed=6) == 1.0


@pytest.mark.parametrize("seed", [0, 3])
def test_open_mesh_is_accepted_with_normals_away_from_the_inside(tmp_path, seed):
    src = blob(seed)
    keep = src.triangles_center[:, 2] < -0.01  # cut the opening
    rng = np.random.default_rng(seed)
    faces = np.array(src.faces[keep])
    flip = rng.random(len(faces)) < 0.5
    faces[flip] = faces[flip][:, ::-1]
    trimesh.Trimesh(src.vertices, faces).export(tmp_path / "open.obj")
    m = load_mesh(tmp_path / "open.obj")
    assert not m.is_watertight and m.is_winding_consistent
    ref = trimesh.Trimesh(src.vertices, src.faces[keep])  # the closed blob's outward faces
    _, _, tri = trimesh.proximity.closest_point(ref, m.triangles_center)
    assert np.all(np.einsum("ij,ij->i", m.face_normals, ref.face_normals[tri]) > 0.9)


def test_unsupported_missing_and_unreadable_files(tmp_path):
    with pytest.raises(MeshReadError, match="unsupported format"):
        load_mesh(tmp_path / "shoe.step")
    with pytest.raises(MeshReadError, match="no such file"):
        load_mesh(tmp_path / "absent.stl")
    bad = tmp_path / "garbage.ply"
    bad.write_bytes(b"\x00\x01 this is not a mesh \xff" * 10)
    with pytest.raises(MeshReadError) as e:
        load_mesh(bad)
    assert e.value.path == str(bad)


def test_empty_mesh(tmp_path):
    p = tmp_path / "empty.stl"
    p.write_text("solid empty\nendsolid empty\n")
    with pytest.raises(MeshEmptyError) as e:
        load_mesh(p)
    assert "empty.stl" in str(e.value) and "no faces" in str(e.value)
    p2 = tmp_path / "empty.obj"
    p2.write_text("# nothing but a comment\nv 0 0 0\n")
    with pytest.raises(MeshEmptyError):
        load_mesh(p2)


def test_millimetre_mesh_is_a_scale_error_with_the_fix(tmp_path):
    src = blob(0)
    src.apply_scale(1000.0)
    src.export(tmp_path / "mm.stl")
    with pytest.raises(MeshScaleError) as e:
        load_mesh(tmp_path / "mm.stl")
    assert "looks like millimetres, scale by 0.001" in str(e.value)
    assert e.value.extent_m > 100


def test_tiny_mesh_is_a_scale_error(tmp_path):
    src = blob(0)
    src.apply_scale(0.1)
    src.export(tmp_path / "tiny.stl")
    with pytest.raises(MeshScaleError, match="too small"):
        load_mesh(tmp_path / "tiny.stl")


def test_mesh_outside_the_shoe_frame(tmp_path):
    src = blob(0)
    src.apply_translation([0.6, 0.0, 0.0])
    src.export(tmp_path / "far.stl")
    with pytest.raises(MeshFrameError) as e:
        load_mesh(tmp_path / "far.stl")
    assert e.value.distance_m > 0.3


def test_non_manifold_mesh(tmp_path):
    src = blob(0)
    e0, e1 = src.edges_unique[0]
    v = np.vstack([src.vertices, src.vertices[e0] + [0.0, 0.0, 0.02], src.vertices[e1] + [0.0, 0.02, 0.0]])
    n = len(src.vertices)
    faces = np.vstack([src.faces, [[e0, e1, n]], [[e1, e0, n + 1]]])  # four faces on one edge
    trimesh.Trimesh(v, faces, process=False).export(tmp_path / "fin.ply")
    with pytest.raises(MeshNonManifoldError) as e:
        load_mesh(tmp_path / "fin.ply")
    assert e.value.edges >= 1


def test_degenerate_mesh(tmp_path):
    src = blob(0)
    k = len(src.faces) // 10  # 10% of the faces without area: collinear slivers
    t = np.linspace(0.0, 0.05, 3 * k).reshape(k, 3)
    line = np.column_stack([t.ravel(), np.zeros(3 * k), np.full(3 * k, -0.05)])
    line[:, 1] = np.repeat(np.arange(k), 3) * 1e-4
    v = np.vstack([src.vertices, line])
    faces = np.vstack([src.faces, len(src.vertices) + np.arange(3 * k).reshape(k, 3)])
    trimesh.Trimesh(v, faces, process=False).export(tmp_path / "slivers.ply")
    with pytest.raises(MeshDegenerateError) as e:
        load_mesh(tmp_path / "slivers.ply")
    assert e.value.degenerate >= k - 1


# ----------------------------------------------------------------- the service's entry point
def test_shoe_mesh_for_the_service(cell, tmp_path):
    last = shoe_mesh(cell, "oxford", 43, "left")
    assert np.allclose(last.vertices, cached_last(cell.shoe_model("oxford"), 43, "left").vertices)
    with pytest.raises(UnknownName):
        shoe_mesh(cell, "brogue", 42)
    with pytest.raises(ShoeSizeError):
        shoe_mesh(cell, "oxford", 49)
    # a scan of a size-43 oxford in the scanner's frame: registered into the shoe's frame
    scan = make_last(cell.shoe_model("oxford"), 43)
    turn = trimesh.transformations.rotation_matrix(2.0, [0.3, -0.5, 0.8], [0.1, 0.2, 0.3])
    turn[:3, 3] += [0.4, -0.2, 0.7]
    scan.apply_transform(turn)
    path = tmp_path / "user.stl"
    scan.export(path)
    right = shoe_mesh(cell, "oxford", 43, "right", path)
    left = shoe_mesh(cell, "oxford", 43, "left", path)
    ref = cached_last(cell.shoe_model("oxford"), 43, "right")
    assert trimesh.proximity.closest_point(ref, right.vertices)[1].max() < 1e-3  # back in the shoe's frame
    assert np.allclose(right.bounds, ref.bounds, atol=1e-3)
    assert right.is_watertight and left.volume == pytest.approx(right.volume)
    assert np.allclose(left.bounds[:, 1], -right.bounds[::-1, 1])
    assert outward_fraction(left, seed=9) == 1.0


def test_the_example_mesh_loads():
    m = load_mesh(EXAMPLE_MESH)
    assert m.is_watertight and m.volume > 0
    assert 0.2 < m.extents[0] < 0.35


@settings(max_examples=10, deadline=None)
@given(st.integers(min_value=0, max_value=10_000))
def test_any_blob_loads_outward(tmp_path_factory, seed):
    path = tmp_path_factory.mktemp("blob") / "b.stl"
    blob(seed, subdivisions=2).export(path)
    m = load_mesh(path)
    assert m.is_watertight and m.volume > 0
