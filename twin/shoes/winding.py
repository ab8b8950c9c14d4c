"""Face winding of a user's shoe surface: consistent between neighbours, and outward."""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components

__all__ = ["orient_outward"]


def orient_outward(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Wind every face consistently and outward, in place; returns the mesh.

    Closed pieces are flipped to a positive volume. Open pieces (a shoe without its
    opening's cap) are turned so that their normals point, on average, away from the
    centre of the mesh's bounding box.
    """
    faces = np.array(mesh.faces)
    if not mesh.is_winding_consistent:
        faces = _consistent_winding(mesh)
        mesh.faces = faces
    adj = mesh.face_adjacency
    n = len(faces)
    graph = coo_matrix((np.ones(len(adj)), (adj[:, 0], adj[:, 1])), shape=(n, n))
    count, labels = connected_components(graph, directed=False)
    centre = mesh.bounds.mean(axis=0)
    tri = mesh.triangles
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # area-weighted
    for comp in range(count):
        sel = labels == comp
        signed_volume = np.einsum("ij,ij->", tri[sel, 0], normals[sel]) / 6.0
        outward = np.einsum("ij,ij->", tri[sel].mean(axis=1) - centre, normals[sel])
        closed = _is_closed(faces[sel])
        if (signed_volume if closed else outward) < 0:
            faces[sel] = faces[sel][:, ::-1]
    mesh.faces = faces
    return mesh


def _is_closed(faces: np.ndarray) -> bool:
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return bool(np.all(counts == 2))


def _consistent_winding(mesh: trimesh.Trimesh) -> np.ndarray:
    """Faces re-wound by a breadth-first walk so that neighbours traverse shared edges oppositely."""
    faces = np.array(mesh.faces)
    adj, shared = mesh.face_adjacency, mesh.face_adjacency_edges
    n = len(faces)
    graph = coo_matrix((np.ones(len(adj)), (adj[:, 0], adj[:, 1])), shape=(n, n)).tocsr()
    edge_of = {}
    for (f0, f1), e in zip(adj, shared, strict=True):
        edge_of[(int(f0), int(f1))] = edge_of[(int(f1), int(f0))] = (int(e[0]), int(e[1]))
    done = np.zeros(n, dtype=bool)
    for start in range(n):
        if done[start]:
            continue
        order, pred = breadth_first_order(graph, start, directed=False, return_predecessors=True)
        done[order] = True
        for f in order[1:]:
            p = int(pred[f])
            a, b = edge_of[(p, int(f))]
            if _runs(faces[p], a, b) == _runs(faces[f], a, b):
                faces[f] = faces[f][::-1]
    return faces


def _runs(face: np.ndarray, a: int, b: int) -> bool:
    """True when the face traverses its edge as a -> b."""
    i = int(np.flatnonzero(face == a)[0])
    return int(face[(i + 1) % 3]) == b
