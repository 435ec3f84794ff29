"""Seam relaxation: the texture's first rings inside the glued boundary lose their slivers,
without moving what must not move."""

from __future__ import annotations

import numpy as np
import pytest

import gttjax
from gttjax.examples import planar_grid_disk
from gttjax.pipeline.relax import relax_seam
from gttjax.quality import triangle_angles


def _disk_with_slivers():
    """A planar disk mesh (the texture) whose vertices next to the boundary are pushed onto it,
    as a squeezed seam leaves them: slivers along the boundary."""
    V, F, patch = planar_grid_disk(30, 0.7)
    V, F = V[patch.vertex_ids], patch.faces
    boundary = patch.boundary
    rng = np.random.default_rng(0)
    ring = np.setdiff1d(np.unique(F[np.isin(F, boundary).any(axis=1)]), boundary)
    V = V.copy()
    for v in ring:  # 70% of the way towards the nearest boundary vertex
        b = boundary[np.argmin(np.linalg.norm(V[boundary] - V[v], axis=1))]
        V[v] += (0.7 + 0.1 * rng.random()) * (V[b] - V[v])
    return V, F, boundary


def test_relaxation_widens_the_seams_smallest_angle_and_moves_nothing_else():
    V, F, boundary = _disk_with_slivers()
    seam = np.isin(F, boundary).any(axis=1)
    normals = np.tile([0.0, 0.0, 1.0], (len(V), 1))
    interior = np.setdiff1d(np.arange(len(V)), boundary)
    handle = interior[len(interior) // 2 :: 7][:5]
    handle = handle[np.isin(handle, np.unique(F[seam]))]  # a few handles right at the seam
    before = triangle_angles(V, F[seam]).min()
    V2, F2, moved, flipped = relax_seam(V, F, boundary, normals, fixed=handle)
    seam2 = np.isin(F2, boundary).any(axis=1)
    after = triangle_angles(V2, F2[seam2]).min()
    assert moved > 0 and after > 2 * before, (before, after)
    # The boundary and the handles stay bit for bit, and so does everything beyond two rings.
    assert np.array_equal(V2[boundary], V[boundary]) and np.array_equal(V2[handle], V[handle])
    A = np.zeros(len(V), dtype=bool)
    A[boundary] = True
    for _ in range(2):
        A = A | np.isin(np.arange(len(V)), F[A[F].any(axis=1)])
    assert np.array_equal(V2[~A], V[~A])
    # Still a valid, consistently oriented disk on the same plane, facing the same way, with
    # the boundary's edges (flips only change interior edges).
    assert np.all(V2[:, 2] == 0.0)
    gttjax.validate_mesh(V2, F2)
    n = np.cross(V2[F2[:, 1]] - V2[F2[:, 0]], V2[F2[:, 2]] - V2[F2[:, 0]])
    assert np.all(n[:, 2] > 0)
    area = lambda X, T: 0.5 * np.linalg.norm(np.cross(X[T[:, 1]] - X[T[:, 0]], X[T[:, 2]] - X[T[:, 0]]), axis=1).sum()
    assert area(V2, F2) == pytest.approx(area(V, F), rel=1e-12)  # no face laid over another


def test_relaxation_keeps_a_curved_surface_in_place():
    """On a bumpy surface only nearly coplanar pairs are flipped and moves follow the surface:
    the result stays within a small fraction of an edge of the input surface."""
    V, F, boundary = _disk_with_slivers()
    V = V.copy()
    V[:, 2] = 0.05 * np.sin(6 * V[:, 0]) * np.cos(5 * V[:, 1])
    normals = np.tile([0.0, 0.0, 1.0], (len(V), 1))
    V2, F2, moved, flipped = relax_seam(V, F, boundary, normals)
    import igl

    d, _, _ = igl.point_mesh_squared_distance(V2, V, F)
    edge = np.linalg.norm(V[F[:, 1]] - V[F[:, 0]], axis=1).mean()
    assert moved > 0 and np.sqrt(d.max()) < 0.05 * edge
    gttjax.validate_mesh(V2, F2)


def _hemmed_cap():
    """A cap on a seam edge: the free vertex ``v`` lies just inside the boundary edge
    (-1, 0)-(1, 0), its two inner neighbours are handles close by, so that a third of an edge
    in any direction squeezes one of its other faces more than it widens the cap."""
    P = {"b1": (-1, 0), "b2": (1, 0), "c2": (1.6, 1.4), "top": (0, 2.4), "c1": (-1.6, 1.4),
         "v": (0, 0.04), "n1": (-0.5, 0.3), "n2": (0.5, 0.3)}
    idx = {k: i for i, k in enumerate(P)}
    V = np.array([[x, y, 0.0] for x, y in P.values()])
    faces = [("b1", "b2", "v"), ("b2", "n2", "v"), ("n2", "n1", "v"), ("n1", "b1", "v"), ("b2", "c2", "n2"),
             ("c2", "top", "n2"), ("top", "n1", "n2"), ("top", "c1", "n1"), ("c1", "b1", "n1")]
    F = np.array([[idx[a] for a in f] for f in faces])
    flip = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])[:, 2] < 0
    F[flip] = F[flip][:, [0, 2, 1]]
    boundary = np.array([idx[k] for k in ("b1", "b2", "c2", "top", "c1")])
    return V, F, boundary, np.array([idx["n1"], idx["n2"]])


def test_a_vertex_no_third_of_an_edge_helps_takes_a_ninth(monkeypatch):
    # Where every move of a third of an edge narrows another of its faces more than it widens
    # the cap (a texture vertex hemmed in next to a long seam edge: camelhead in
    # benchmarks/random_patches.py, 7.96° before), a vertex with a face under 10° tries a
    # ninth; measured here 9.73° with thirds only, 10.53° with the ninths.
    import gttjax.pipeline.relax as relax

    V, F, boundary, handles = _hemmed_cap()
    normals = np.tile([0.0, 0.0, 1.0], (len(V), 1))
    start = triangle_angles(V, F).min()
    monkeypatch.setattr(relax, "FINE_BELOW_DEG", 0.0)  # thirds only (the rule before)
    V1, F1, _, _ = relax_seam(V, F, boundary, normals, fixed=handles)
    monkeypatch.undo()
    V2, F2, moved, _ = relax_seam(V, F, boundary, normals, fixed=handles)
    thirds, ninths = triangle_angles(V1, F1).min(), triangle_angles(V2, F2).min()
    assert start < thirds < 10.0 < ninths, (start, thirds, ninths)
    assert moved == 1 and np.array_equal(V2[boundary], V[boundary]) and np.array_equal(V2[handles], V[handles])
    gttjax.validate_mesh(V2, F2)
