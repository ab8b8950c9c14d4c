"""The optimiser's collision model: bounds below exact distances, gradients, pairs, the hull."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from twin.cell import Cell
from twin.optimiser.collision import CollisionModel, CollisionOptions, DistanceMemory, reduced_hull
from twin.optimiser.kinematics import BatchKinematics
from twin.robot import Robot
from twin.shoes import shoe_mesh
from twin.taught import HOME_SEED


@pytest.fixture(scope="module")
def shoe(cell: Cell) -> trimesh.Trimesh:
    return shoe_mesh(cell, "oxford", 42, "right")


@pytest.fixture(scope="module")
def model(cell: Cell, robot: Robot, shoe: trimesh.Trimesh) -> CollisionModel:
    return CollisionModel(cell, robot, shoe)


def _near_home(n: int, seed: int, spread: float = 0.5) -> np.ndarray:
    return HOME_SEED + np.random.default_rng(seed).normal(0.0, spread, size=(n, 6))


def test_reduced_hull_contains_the_shoe_and_is_small(shoe: trimesh.Trimesh) -> None:
    h = reduced_hull(shoe)
    assert len(h.vertices) < len(shoe.convex_hull.vertices) / 2
    inside = h.contains(np.asarray(shoe.vertices) * 0.999 + 0.001 * h.centroid)
    assert inside.all()
    assert h.volume < 1.05 * shoe.convex_hull.volume


def test_lower_bounds_never_exceed_exact_distances(model: CollisionModel, robot: Robot) -> None:
    kin = BatchKinematics(robot)
    poses = model.body_poses(kin.frames(_near_home(25, 31)))
    pairs = model.pairs_for("hard-brush")
    lb = model.lower_bounds(poses, pairs)
    sw = model.pair_bounds(poses, pairs)
    for i in range(25):
        for j, k in enumerate(pairs):
            d = max(model.distance(poses, int(k), i).distance, 0.0)
            assert lb[i, j] <= d + 1e-9
            assert sw[j] <= d + 1e-9


def test_distance_gradients_batched_pinocchio_and_finite_differences_agree(model: CollisionModel,
                                                                           robot: Robot) -> None:
    kin = BatchKinematics(robot)
    Q = _near_home(30, 32, 0.35)
    frames = kin.frames(Q)
    poses = model.body_poses(frames)
    contacts = [c for c in model.contacts_within(poses, np.arange(len(model.pairs)), 0.08) if c.distance > 0.002]
    assert len(contacts) >= 5
    G = model.gradients(frames, contacts)
    h = 1e-4  # fcl's GJK is good to ~1e-6 m: a step of 1e-6 rad turns that into O(1) noise (cylinder against a box)
    judged = 0
    for c, g in zip(contacts[:8], G[:8], strict=False):
        np.testing.assert_allclose(g, model.distance_gradient(Q[c.point], c), atol=1e-12)
        d0 = model.distance(model.body_poses(kin.frames(Q[c.point][None])), c.pair, 0).distance
        fd, noise = [], []
        for e in np.eye(6):
            dp = model.distance(model.body_poses(kin.frames((Q[c.point] + h * e)[None])), c.pair, 0).distance
            dm = model.distance(model.body_poses(kin.frames((Q[c.point] - h * e)[None])), c.pair, 0).distance
            fd.append((dp - dm) / (2 * h))
            noise.append(abs(dp - 2.0 * d0 + dm) / h)  # h d'' where the distance is smooth: ~1e-4 here
        tol = 0.01 * np.linalg.norm(fd) + 1e-6  # fcl's nearest points come from GJK: the direction to a few per mille
        if max(noise) > tol:
            # the oracle cannot resolve the tolerance here, whatever the gradient: GJK between two cylinders
            # returns distances that jump (the forearm against the motor: 0.43 mm above both neighbours at
            # +-1e-4 rad; the flange against it: a second difference of 1.1e-6 m)
            continue
        judged += 1
        np.testing.assert_allclose(g, fd, atol=tol)
    assert judged >= 5


def test_memory_skips_fcl_without_losing_a_contact(model: CollisionModel, robot: Robot) -> None:
    kin = BatchKinematics(robot)
    Q = _near_home(40, 33, 0.35)
    pairs = np.arange(len(model.pairs))
    memory = DistanceMemory()
    first = model.contacts_within(model.body_poses(kin.frames(Q)), pairs, 0.03, memory)
    Q2 = Q + 1e-3
    again = model.contacts_within(model.body_poses(kin.frames(Q2)), pairs, 0.03, memory)
    fresh = model.contacts_within(model.body_poses(kin.frames(Q2)), pairs, 0.03)
    key = {(c.point, c.pair): round(c.distance, 9) for c in fresh}
    assert {(c.point, c.pair): round(c.distance, 9) for c in again} == key
    assert first  # the scenario has contacts at all


def test_the_intended_contact_is_no_obstacle_but_the_pressed_tool_is(model: CollisionModel) -> None:
    names = [tuple(model.pair_name(k)) for k in model.pairs_for("sponge")]
    assert ("shoe", "tool:sponge") not in names
    assert ("gripper", "tool:sponge") in names  # the whole face: no foam gives way for the gripper
    assert ("shoe", "tool:hard-brush") in names
    assert ("shoe", "cream-machine/housing") in names
    assert any(a == "shoe" and b.startswith("robot:link_4") for a, b in names)  # the shoe against the arm


def test_storages_are_bare_pegs_without_shoes(cell: Cell, robot: Robot) -> None:
    bare = CollisionModel(cell, robot, None, CollisionOptions(storage_shoes=False))
    names = [b.name for b in bare.bodies]
    assert sum(n.startswith("storage:") for n in names) == 18
    assert not any(n == "shoe" for n in names)
    full = CollisionModel(cell, robot, None)
    assert sum(n.startswith("storages ") for n in (b.name for b in full.bodies)) == 2
