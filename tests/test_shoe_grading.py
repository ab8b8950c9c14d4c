"""Grading through the sizes as shoemakers grade: measured on the lasts' own meshes (trimesh bounds and sections).

Length by the Paris point (6.667 mm an EU size), the ball width and the ball girth by
the model's `[grading]` steps, the heel height the same in every size: so size 48 is no
magnified size 35.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from twin.cell import load_cell
from twin.errors import ConfigError
from twin.shoes import cached_last, make_last

TYPES = ("oxford", "ankle-boot", "sneaker")
WHOLE = [float(s) for s in range(35, 49)]
FRACTIONS = np.linspace(0.35, 0.9, 111)  # where the ball is sought, fractions of the length


@pytest.fixture(scope="module")
def cell():
    return load_cell()


def sections(mesh: trimesh.Trimesh, fractions: np.ndarray) -> list[np.ndarray]:
    """The cross-sections (as (n, 2, 3) segments) at fractions of the mesh's own length."""
    lo, hi = mesh.bounds[0][0], mesh.bounds[1][0]
    return [trimesh.intersections.mesh_plane(mesh, [1, 0, 0], [lo + f * (hi - lo), 0, 0]) for f in fractions]


def ball(mesh: trimesh.Trimesh) -> tuple[float, float]:
    """The width of the widest cross-section and its girth (perimeter), measured on the mesh [m]."""
    secs = sections(mesh, FRACTIONS)
    widths = [np.ptp(s[:, :, 1]) for s in secs]
    i = int(np.argmax(widths))
    girth = float(np.sum(np.linalg.norm(secs[i][:, 1] - secs[i][:, 0], axis=1)))
    return float(widths[i]), girth


def heel_pitch(mesh: trimesh.Trimesh, fraction: float = 0.12) -> float:
    """How high the heel seat (lowest point of the section at `fraction` of the length) stands above the tread."""
    seat = sections(mesh, np.array([fraction]))[0]
    return float(seat[:, :, 2].min() - mesh.bounds[0][2])


@pytest.mark.parametrize("model", TYPES)
def test_length_grows_by_the_paris_point(cell, model):
    t = cell.shoe_model(model)
    lengths = np.array([cached_last(t, s).extents[0] for s in WHOLE])
    steps = np.diff(lengths) * 1000.0
    assert np.allclose(steps, 6.667, atol=0.2), steps
    half = cached_last(t, 41.5).extents[0] * 1000.0
    assert half == pytest.approx((lengths[6] + lengths[7]) / 2 * 1000.0, abs=0.01)  # half sizes in between


@pytest.mark.parametrize("model", TYPES)
def test_ball_width_and_girth_grow_by_their_configured_steps(cell, model):
    t = cell.shoe_model(model)
    step_w, step_g = float(t["grading"]["ball_width_mm"]), float(t["grading"]["ball_girth_mm"])
    measured = np.array([ball(cached_last(t, s)) for s in (35.0, 38.0, 42.0, 45.0, 48.0)]) * 1000.0
    sizes = np.array([35.0, 38.0, 42.0, 45.0, 48.0])
    width_steps = np.diff(measured[:, 0]) / np.diff(sizes)
    girth_steps = np.diff(measured[:, 1]) / np.diff(sizes)
    assert np.allclose(width_steps, step_w, atol=0.05), width_steps
    assert np.allclose(girth_steps, step_g, atol=0.1), girth_steps
    # a uniform scaling would have grown the width by width/length x 6.667 mm a size
    uniform = measured[2, 0] / (cached_last(t, 42).extents[0] * 1000.0) * 6.667
    assert uniform > step_w + 0.5


@pytest.mark.parametrize("model", TYPES)
def test_heel_height_is_the_same_in_every_size(cell, model):
    t = cell.shoe_model(model)
    pitch = np.array([heel_pitch(cached_last(t, s)) for s in WHOLE]) * 1000.0
    assert pitch.min() > 8.0  # there is a heel
    assert np.ptp(pitch) < 0.1, pitch  # the same millimetres in every size
    # a magnified last would have raised a 35's heel by the length ratio
    assert pitch[-1] < pitch[0] * 1.01


@pytest.mark.parametrize("model", TYPES)
def test_size_48_is_not_a_magnified_size_35(cell, model):
    t = cell.shoe_model(model)
    small, large = cached_last(t, 35), cached_last(t, 48)
    lengths = large.extents[0] / small.extents[0]
    widths = ball(large)[0] / ball(small)[0]
    assert widths < lengths - 0.05, (widths, lengths)
    assert large.volume / small.volume < lengths**3 - 0.2  # not the cube of the length ratio


def test_the_canonical_oxford_is_the_one_the_templates_were_drawn_on(cell):
    """Size 42 is where grading starts: its last is the one of before grading existed (pinned numbers).

    Pinned again when the mesh went from 60 x 48 to 160 x 64 vertices (finer facets at the heel
    cap): the length is unchanged, the width and height moved by a few micrometres, and the
    opening's centre (the origin) 0.9 mm towards the toe, since its rim is sampled more finely."""
    model = cell.shoe_model("oxford")
    m = cached_last(model, 42)
    assert np.allclose(m.extents, [0.290014, 0.10353637, 0.10440393], atol=1e-6)
    assert np.allclose(m.bounds[0], [-0.07018877, -0.04996448, -0.10440393], atol=1e-6)
    rings, around = model["last"]["rings"], model["last"]["around"]
    assert len(m.faces) == 2 * around * rings  # the ring grid's quads, two triangles each, and the two caps' fans


def test_grading_defaults_apply_without_a_table(cell):
    t = cell.shoe_model("oxford")
    bare = {"model": {"name": "bare"}, "last": t["last"]}
    spelt = {**bare, "grading": {"ball_width_mm": 5.0 / 3.0, "ball_girth_mm": 5.0}}
    for s in (35.0, 48.0):
        assert np.allclose(make_last(bare, s).vertices, make_last(spelt, s).vertices, atol=1e-12)
        assert not np.allclose(make_last(bare, s).vertices, make_last({**bare, "grading": {"ball_width_mm": 1.0}}, s)
                               .vertices, atol=1e-4)


def test_a_wider_step_makes_wider_lasts(cell):
    t = cell.shoe_model("oxford")
    wide = {"model": {"name": "wide"}, "last": t["last"], "grading": {"ball_width_mm": 2.5, "ball_girth_mm": 6.0}}
    w35, g35 = ball(make_last(wide, 35))
    w48, g48 = ball(make_last(wide, 48))
    assert (w48 - w35) * 1000.0 / 13 == pytest.approx(2.5, abs=0.05)
    assert (g48 - g35) * 1000.0 / 13 == pytest.approx(6.0, abs=0.1)
    assert np.allclose(make_last(wide, 42).vertices, cached_last(t, 42).vertices)  # the canonical stays


@pytest.mark.parametrize(
    "grading,words",
    [
        ({"ball_width_mm": -1.0}, "ball_width_mm must lie"),
        ({"ball_girth_mm": 20.0}, "ball_girth_mm must lie"),
        ({"ball_width_mm": 4.0, "ball_girth_mm": 5.0}, "at least twice"),
        ({"width": 1.6}, "unknown key"),
        ({"ball_width_mm": "wide"}, "must be numbers"),
    ],
)
def test_bad_grading_is_a_config_error(cell, grading, words):
    model = {"model": {"name": "broken"}, "last": cell.shoe_model("oxford")["last"], "grading": grading}
    with pytest.raises(ConfigError) as e:
        make_last(model, 40)
    assert words in str(e.value) and "[grading]" in str(e.value)
