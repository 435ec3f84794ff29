"""The seam band of a detail-mesh transfer: the base faces across a refined patch boundary,
rebuilt with well-shaped triangles instead of fans of slivers."""

from __future__ import annotations

import numpy as np
import pytest

import gttjax
from gttjax.examples import planar_grid_disk
from gttjax.geometry.topology import boundary_loops
from gttjax.pipeline.boundary import flip_boundary_ears, split_loop_edges
from gttjax.pipeline.seam_band import refine_seam_band
from gttjax.quality import triangle_angles


def _area(V, F):
    return 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1).sum()


@pytest.mark.parametrize("per_edge", [2, 5])
def test_band_is_rebuilt_well_shaped_on_the_base_surface(per_edge):
    V, F, patch = planar_grid_disk(24, 0.6)
    loop = patch.vertex_ids[patch.boundary]
    in_patch = np.zeros(len(F), dtype=bool)
    in_patch[patch.face_ids] = True
    counts = np.full(loop.size, per_edge)
    V2, F2, refined, origin, smallest, rebuilt = refine_seam_band(V, F, loop, counts, in_patch)
    V_fan, F_fan, refined_fan, origin_fan = split_loop_edges(V, F, loop, counts, splittable=~in_patch)
    assert rebuilt
    # The refined boundary is the fans' (same points, same order), base vertices bit for bit.
    assert np.array_equal(refined, refined_fan)
    assert np.array_equal(V2[: len(V) + counts.sum()], V_fan[: len(V) + counts.sum()])
    assert np.array_equal(V2[: len(V)], V)
    # Every base face away from the band is kept as it was.
    on_loop = np.isin(F, loop).any(axis=1)
    kept = {tuple(f) for f in F2.tolist()}
    assert all(tuple(f) in kept for f in F[~on_loop].tolist())
    # Without the patch: a valid, consistently oriented mesh whose inner boundary is the refined loop.
    outside = F2[~in_patch[origin]]
    used = np.unique(outside)
    remap = -np.ones(len(V2), dtype=np.int64)
    remap[used] = np.arange(used.size)
    gttjax.validate_mesh(V2[used], remap[outside])
    loops = boundary_loops(remap[outside], used.size)
    assert sorted(map(len, loops)) == sorted([refined.size, 4 * 23])
    # On the base surface (a plane: z = 0, the band's area unchanged), and far better shaped
    # than the fans.
    band = ~in_patch & on_loop
    new = F2[(~band).sum():]  # the rebuilt band comes after the faces kept
    assert np.all(V2[:, 2] == 0.0)
    band_old = F[band]
    assert _area(V2, new) == pytest.approx(_area(V, band_old), rel=1e-12)
    fan_band = F_fan[np.isin(origin_fan, np.flatnonzero(band))]
    fan_min = triangle_angles(V_fan, fan_band).min()
    assert smallest == pytest.approx(triangle_angles(V2, new).min())
    assert smallest > max(12.0, 1.5 * fan_min), (smallest, fan_min)  # measured: 19.6° vs 11.3°, 15.8° vs 5.2°


def _ear_on_a_hexagon(t):
    """A fan of six faces around an interior vertex 6 with a seventh, all-boundary face
    (an ear) on its edge 0-1 whose third corner is ``t``: (V, F, loop)."""
    angles = np.pi / 3 * np.arange(6)
    V = np.vstack([np.column_stack([np.cos(angles), np.sin(angles), np.zeros(6)]), [0.0, 0, 0], [*t, 0.0]])
    F = np.array([(6, i, (i + 1) % 6) for i in range(6)] + [(1, 0, 7)])
    loop = np.array([0, 7, 1, 2, 3, 4, 5])
    return V, F, loop


def _orientations(V, F):
    return np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])[:, 2]


@pytest.mark.parametrize("where", ["beside", "beyond"])
def test_an_ear_is_flipped_only_where_both_new_faces_keep_their_orientation(where):
    # Beside its edge the ear and the fan face make a convex quadrilateral: the flip gives two
    # well-oriented faces with an interior corner each. Pushed out along the edge past corner
    # 1, the quadrilateral is reflex there and the flip would invert a face: the ear stays.
    p0, p1 = np.array([1.0, 0.0]), np.array([0.5, np.sqrt(3) / 2])
    out = np.array([np.sqrt(3) / 2, 0.5])  # the edge's outward normal
    t = 0.5 * (p0 + p1) + 0.3 * out if where == "beside" else p1 + 0.5 * (p1 - p0) + 0.05 * out
    V, F, loop = _ear_on_a_hexagon(t)
    assert np.all(_orientations(V, F) > 0)
    blind = flip_boundary_ears(F, loop)
    assert not np.isin(blind, loop).all(axis=1).any()
    flipped = flip_boundary_ears(F, loop, V)
    if where == "beside":
        np.testing.assert_array_equal(flipped, blind)
        assert np.all(_orientations(V, flipped) > 0)
    else:
        assert np.any(_orientations(V, blind) <= 0)  # what the flip without positions does
        np.testing.assert_array_equal(flipped, F)
