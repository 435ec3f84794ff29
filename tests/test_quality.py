"""Quality of outputs (issue 8): metrics on closed forms, footprint meshes, the gate, invariance."""

from __future__ import annotations

import json
import sys
import warnings

import numpy as np
import pytest

import gttjax
from gttjax.cli import DEMO_CENTER, DEMO_RADIUS, data_path, main
from gttjax.examples import planar_grid_disk
from gttjax.geometry import geodesic_disk_patch
from gttjax.geometry.footprint import NOTCH_DEPTH, cornered_circle, developed_outline, footprint_mesh, star_shaped
from gttjax.pipeline import transfer
from gttjax.pipeline.texture import read_heightmap
from gttjax.pipeline.transfer import QualityWarning
from gttjax.quality import (
    assess_transfer,
    dihedral_angles,
    flipped_faces,
    relief_gain,
    self_intersecting_pairs,
    smallest_angles,
    triangle_angles,
)

from .conftest import DATA


def test_triangle_angles_of_a_right_isosceles_triangle():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    assert np.allclose(triangle_angles(V, [[0, 1, 2]]), [[90, 45, 45]], atol=1e-12)


def test_smallest_angle_is_the_least_of_the_three_corner_angles():
    # Random triangles, needles (a corner a hair from another), caps (a corner a hair off the
    # opposite edge's midpoint), a repeated corner and a triangle shrunk to a point: the one
    # atan2 at the corner of the largest dot product against all three corners' angles.
    rng = np.random.default_rng(0)
    P = rng.standard_normal((4000, 3, 3))
    P[:1000, 2] = P[:1000, 0] + 1e-9 * rng.standard_normal((1000, 3))
    P[1000:2000, 2] = 0.5 * (P[1000:2000, 0] + P[1000:2000, 1]) + 1e-12 * rng.standard_normal((1000, 3))
    P[2000:2010, 1] = P[2000:2010, 0]
    P[2010:2020] = P[2010:2020, :1]
    V, F = P.reshape(-1, 3), np.arange(P.shape[0] * 3).reshape(-1, 3)
    three = np.radians(triangle_angles(V, F))
    got = smallest_angles(P)
    np.testing.assert_allclose(got, three.min(axis=1), rtol=0, atol=1e-12)
    assert np.all(got[2000:2020] == 0.0)  # degenerate: no π from a negative zero
    assert got.shape == (4000,) and smallest_angles(P.reshape(2, 2000, 3, 3)).shape == (2, 2000)


def test_dihedral_angle_of_a_hinge():
    # Two triangles on the edge 0-1, the second turned by 60° about it.
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -np.cos(np.pi / 3), np.sin(np.pi / 3)]])
    F = np.array([[0, 1, 2], [1, 0, 3]])
    assert np.isclose(dihedral_angles(V, F, [[0, 1]])[0], 60.0)


def test_flipped_faces_against_a_reference_normal():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    F = np.array([[0, 1, 2], [0, 2, 1]])
    assert flipped_faces(V, F, np.tile([0.0, 0, 1], (2, 1))).tolist() == [1]


def test_self_intersections_crossing_touching_and_apart():
    base = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    # A vertical triangle piercing the first one, one touching it at a shared vertex only,
    # and one hovering above it.
    pierce = np.array([[0.2, 0.2, -0.5], [0.3, 0.2, 0.5], [0.2, 0.3, 0.5]])
    hover = base + [0, 0, 0.1]
    V = np.vstack([base, pierce, hover, [[0.0, 0, 0]], [[-1.0, 0, 1], [-1.0, 1, 1]]])
    F = np.array([[0, 1, 2], [3, 4, 5], [6, 7, 8], [0, 10, 11]])
    # The piercing triangle (z from -0.5 to 0.5) crosses both the base and the one hovering
    # at z = 0.1; the base and the vertex-sharing triangle only touch.
    assert self_intersecting_pairs(V, F).tolist() == [[0, 1], [1, 2]]
    assert self_intersecting_pairs(V, F, faces=[3]).size == 0


@pytest.mark.parametrize("subset", [False, True])
def test_candidate_pairs_are_every_box_overlap_with_a_query_face(subset):
    # The broad phase bins faces by size and searches each pair of bins once (query faces
    # against query faces within a bin, across bins, and against the others): it must find
    # exactly the face pairs whose bounding boxes overlap, one of them a query face, each once.
    from gttjax.quality import _candidate_pairs

    rng = np.random.default_rng(5)
    m = 300
    centres = rng.uniform(0, 1, (m, 3))
    sizes = np.exp(rng.uniform(np.log(0.005), np.log(0.2), m))  # several octaves of face size
    V = (centres[:, None, :] + sizes[:, None, None] * rng.normal(size=(m, 3, 3))).reshape(-1, 3)
    F = np.arange(3 * m).reshape(m, 3)
    query = np.sort(rng.choice(m, 80, replace=False)) if subset else np.arange(m)
    lo, hi = V[F].min(axis=1), V[F].max(axis=1)
    overlap = np.all((lo[:, None] <= hi[None]) & (lo[None] <= hi[:, None]), axis=2)
    in_query = np.isin(np.arange(m), query)
    a, b = np.nonzero(np.triu(overlap, 1) & (in_query[:, None] | in_query[None]))
    expected = np.stack([a, b], axis=1)
    local, reach, _ = _candidate_pairs(V, F, query)
    got = reach[local]
    assert expected.shape[0] > 100
    assert np.array_equal(got, expected)


def test_self_intersection_check_is_fast_on_50k_faces():
    # Smoke check of the complexity (not a benchmark): a 160x160 grid, 50k faces, bent.
    x, y = np.meshgrid(np.linspace(0, 1, 160), np.linspace(0, 1, 160))
    V = np.column_stack([x.ravel(), y.ravel(), 0.1 * np.sin(6 * x.ravel())])
    F = gttjax.heightmap_mesh(np.zeros((160, 160)))[1]
    assert F.shape[0] > 50_000
    assert self_intersecting_pairs(V, F).size == 0


@pytest.mark.parametrize("footprint", ["disk", "square"])
def test_footprint_mesh_boundary_follows_the_given_spacing(footprint):
    rng = np.random.default_rng(0)
    lengths = rng.uniform(0.7, 1.3, 60)
    frac = np.concatenate([[0.0], np.cumsum(lengths)[:-1]]) / lengths.sum()
    V, F, b = footprint_mesh(rng.random((64, 64)), footprint, frac)
    gttjax.validate_mesh(V, F)
    assert b.size == 60 and np.array_equal(np.sort(gttjax.geometry.boundary_loops(F, len(V))[0]), np.sort(b))
    # Boundary arc-length fractions as asked (to the outline's polygonal approximation).
    P = V[b, :2]
    seg = np.linalg.norm(np.roll(P, -1, axis=0) - P, axis=1)
    got = np.concatenate([[0.0], np.cumsum(seg)[:-1]]) / seg.sum()
    assert np.abs(got - frac).max() < 0.01
    # Well-shaped transition, in the plane: measured smallest angle 7.7° (disk) for this
    # ±30% irregular spacing; a sliver fan would be under 1°.
    flat = np.column_stack([V[:, :2], np.zeros(len(V))])
    assert triangle_angles(flat, F).min() > 5.0


def test_footprint_mesh_grades_a_fine_boundary_onto_a_coarse_map():
    # A 1.15M-vertex base's patch boundary (655 vertices, edges 0.5-3x their median) on a 128²
    # map: the boundary is finer than the pixel grid, and the grid's staircase came within a
    # pixel of the outline. The rebuild widened every ring but that last one, which stayed as
    # it was: the same 195 inverted triangles three times, then an error. It widens too now.
    from pathlib import Path

    frac = np.load(Path(__file__).parent / "data" / "fertility_x4_boundary_fractions.npy")
    V, F, b = footprint_mesh(np.zeros((128, 128)), "disk", frac)
    gttjax.validate_mesh(V, F)
    assert b.size == frac.size
    flat = np.column_stack([V[:, :2], np.zeros(len(V))])
    assert triangle_angles(flat, F).min() > 5.0


def test_footprint_mesh_grades_a_real_uneven_boundary():
    # A camelhead disk whose boundary edges differ 14x in length (random_patches.py, seed 7).
    # The strip zip ran once round the grid's loop from one outline vertex: 129 inverted
    # triangles at every widening, then an error. It now keeps the loops in step, and the
    # rebuild counts rings by the outline's longest edges.
    from gttjax.pipeline.boundary import loop_edge_lengths

    V0, F0 = gttjax.load_mesh(DATA / "camelhead.off")
    patch = gttjax.geometry.geodesic_disk_patch(V0, F0, 10438, 0.193 * np.ptp(V0, axis=0).max())
    lengths = loop_edge_lengths(V0, patch.vertex_ids[patch.boundary])
    assert lengths.max() / lengths.min() > 13
    frac = np.concatenate([[0.0], np.cumsum(lengths)[:-1]]) / lengths.sum()
    V, F, b = footprint_mesh(np.zeros((64, 64)), "disk", frac)
    gttjax.validate_mesh(V, F)
    assert b.size == frac.size
    flat = np.column_stack([V[:, :2], np.zeros(len(V))])
    # Measured smallest angle 14.0° (5.1° had the rebuild widened the rings first); before, no mesh.
    assert triangle_angles(flat, F).min() > 5.0


def test_footprint_flips_and_smoothing_match_their_one_edge_at_a_time_forms(monkeypatch):
    # _improve_transition skips the exact flip test where a vectorised angle sum is clearly
    # below pi, and neighbour_mean sums by np.bincount: both claim the results of the plain
    # forms bit for bit (the exact test on every edge; np.add.at), here on an uneven boundary
    # whose transition both flip and smooth.
    from gttjax.geometry import footprint as fp

    rng = np.random.default_rng(3)
    lengths = rng.uniform(0.3, 3.0, 140)
    frac = np.concatenate([[0.0], np.cumsum(lengths)[:-1]]) / lengths.sum()
    heights = rng.random((48, 48))
    fast = footprint_mesh(heights, "disk", frac)

    X = rng.standard_normal((fast[0].shape[0] + 3, 2))  # three vertices in no face
    nbr_sum, deg = np.zeros_like(X), np.zeros(X.shape[0])
    for a, b in ((0, 1), (1, 2), (2, 0)):
        np.add.at(nbr_sum, fast[1][:, a], X[fast[1][:, b]])
        np.add.at(nbr_sum, fast[1][:, b], X[fast[1][:, a]])
        np.add.at(deg, fast[1][:, a], 1)
        np.add.at(deg, fast[1][:, b], 1)
    plain_mean = X.copy()
    plain_mean[deg > 0] = nbr_sum[deg > 0] / deg[deg > 0, None]
    assert np.array_equal(fp.neighbour_mean(X, fast[1]), plain_mean)

    flips = []
    exact = fp._corner
    monkeypatch.setattr(fp, "_corner", lambda *a: flips.append(1) or exact(*a))
    footprint_mesh(heights, "disk", frac)
    exact_tests_with_shortcut = len(flips)
    flips.clear()
    monkeypatch.setattr(fp, "_clearly_delaunay", lambda XY, F, entries, edge_face: np.zeros(len(entries), bool))
    plain = footprint_mesh(heights, "disk", frac)
    assert 0 < exact_tests_with_shortcut < len(flips)  # the exact test ran on fewer edges, not on none
    for x, y in zip(fast, plain):
        assert np.array_equal(x, y)


@pytest.mark.parametrize("seed", [1, 3, 5])
def test_footprint_mesh_grades_a_boundary_dense_on_one_side(seed):
    # Edges varying smoothly 14x round the loop (one side of the patch finely meshed, the other
    # coarsely), ±25% noise: 43 of 120 such boundaries failed to grade at 64², these three
    # among them; none fails now. Measured smallest angles of these three: 11.1-12.2°.
    rng = np.random.default_rng(seed)
    t = np.arange(150) / 150
    lengths = np.exp(np.log(14) * 0.5 * (1 + np.sin(2 * np.pi * t + rng.uniform(0, 2 * np.pi))))
    lengths *= rng.uniform(0.8, 1.25, 150)
    frac = np.concatenate([[0.0], np.cumsum(lengths)[:-1]]) / lengths.sum()
    V, F, b = footprint_mesh(np.zeros((64, 64)), "disk", frac)
    gttjax.validate_mesh(V, F)
    flat = np.column_stack([V[:, :2], np.zeros(len(V))])
    assert triangle_angles(flat, F).min() > 7.0


def _interior_angles(P):
    """Interior angle (degrees) at each vertex of a counter-clockwise polygon."""
    a, c = np.roll(P, 1, axis=0) - P, np.roll(P, -1, axis=0) - P
    return np.degrees(np.mod(np.arctan2(a[:, 0] * c[:, 1] - a[:, 1] * c[:, 0], (a * c).sum(1)), 2 * np.pi))


def _fractions(P):
    seg = np.linalg.norm(np.roll(P, -1, axis=0) - P, axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)[:-1]]) / seg.sum()


def test_developed_outline_of_a_planar_patch_is_its_boundary():
    # A conformal map of a flat patch is a similarity: the staircase boundary comes back as it is.
    V, F, patch = planar_grid_disk(31)
    P = developed_outline(V[patch.vertex_ids], patch.faces, patch.boundary)
    B = V[patch.vertex_ids[patch.boundary], :2]
    B = B - B.mean(axis=0)
    P0 = P - P.mean(axis=0)
    # Best similarity P0 -> B (complex least squares: B = z P0).
    zP, zB = P0[:, 0] + 1j * P0[:, 1], B[:, 0] + 1j * B[:, 1]
    z = np.vdot(zP, zB) / np.vdot(zP, zP)
    assert np.abs(z * zP - zB).max() < 1e-8 * np.abs(zB).max()
    assert P[0, 1] == pytest.approx(0.0, abs=1e-12) and P[0, 0] > 0 and star_shaped(P)


def test_cornered_circle_keeps_the_corners_of_a_staircase():
    V, F, patch = planar_grid_disk(31)
    P = developed_outline(V[patch.vertex_ids], patch.faces, patch.boundary)
    frac = _fractions(P)
    corners = _interior_angles(P)
    assert corners.min() < 100 and corners.max() > 260  # the grid's staircase: 90° and 270° steps
    # With notches as deep as this coarse staircase's own (30% of the radius), the salient
    # corners about keep their angles (measured: 11° off on average, 14° at most); on the
    # plain circle they are straightened out to 180° (96° off).
    C = cornered_circle(P, frac, notch_depth=0.3)
    salient = corners < 175
    off = np.abs(_interior_angles(C)[salient] - corners[salient])
    assert off.mean() < 13 and off.max() < 18
    # The default lifts the notches to 94% of the radius (the pixel grid inside keeps its
    # detail), which widens the corners beside them: still nearer their angles than the circle.
    C = cornered_circle(P, frac)
    r = np.hypot(C[:, 0], C[:, 1])
    assert r.max() == pytest.approx(1.0) and r.min() >= 1.0 - NOTCH_DEPTH - 1e-12
    circle = np.column_stack([np.cos(2 * np.pi * frac), np.sin(2 * np.pi * frac)])
    plain = np.abs(_interior_angles(circle)[salient] - corners[salient])
    assert plain.max() > 60 and np.abs(_interior_angles(C)[salient] - corners[salient]).mean() < plain.mean() - 20
    # The footprint rings grade from it to the pixel grid, its points the boundary's own.
    R = 0.5
    Vt, Ft, b = footprint_mesh(np.zeros((64, 64)), "disk", frac, outline=R * C)
    gttjax.validate_mesh(Vt, Ft)
    assert np.allclose(Vt[b, :2], R * C)
    flat = np.column_stack([Vt[:, :2], np.zeros(len(Vt))])
    assert triangle_angles(flat, Ft).min() > 5.0


def test_relief_gain_is_the_slope_of_achieved_against_asked_offsets():
    asked = np.array([0.0, 1.0, -2.0, 0.5])
    assert relief_gain(asked, 2 * asked + 3) == pytest.approx(2.0)
    # Noise uncorrelated with the asked offsets (their deviations are [0, 1, -2, 0.5] - (-0.125))
    # leaves the slope alone.
    noise = np.array([1.0, 0.0, 0.0, 0.0])
    noise -= np.dot(noise - noise.mean(), asked - asked.mean()) / np.sum((asked - asked.mean()) ** 2) * asked
    assert relief_gain(asked, 0.5 * asked + noise) == pytest.approx(0.5)
    assert np.isnan(relief_gain(np.zeros(4), asked))  # a flat texture asks for no relief


def test_assess_flags_a_blow_up_and_non_finite_output():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0.3, 0.3, 0.0]])
    F = np.array([[0, 1, 3], [1, 2, 3], [2, 0, 3]])
    n = np.tile([0.0, 0, 1], (4, 1))
    good = assess_transfer(V, F, [0, 1, 2], [0, 1, 2], V, n, np.arange(4), np.zeros(4), 1.0)
    assert good["ok"] and good["flipped_faces"] == 0
    far = V.copy()
    far[3, 2] = 50.0
    bad = assess_transfer(far, F, [0, 1, 2], [0, 1, 2], V, n, np.arange(4), np.zeros(4), 1.0)
    assert not bad["ok"] and any("blow-up" in p for p in bad["problems"])
    # A relief beyond the base's own size is named even where it is the one asked for.
    tall = V.copy()
    tall[3, 2] = 5.0
    big = assess_transfer(tall, F, [0, 1, 2], [0, 1, 2], V, n, np.arange(4), tall[:, 2], 10.0, base_size=2.0)
    assert not big["ok"] and any("more than the base's own size" in p for p in big["problems"])
    assert assess_transfer(tall, F, [0, 1, 2], [0, 1, 2], V, n, np.arange(4), tall[:, 2], 10.0,
                           base_size=6.0)["ok"]
    far[3, 2] = np.nan
    assert not assess_transfer(far, F, [0, 1, 2], [0, 1, 2], V, n, np.arange(4), np.zeros(4), 1.0)["ok"]


def test_assess_flags_a_texture_off_the_base_and_a_relief_lost():
    # A fan of four faces over a unit patch (diameter 1), asked for no relief: the centre
    # vertex 0.04 off the base is within 5% of the patch size, 0.2 off it is not (and far
    # from the 3x blow-up bound).
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0]])
    F = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 1]])
    n = np.tile([0.0, 0, 1], (5, 1))
    args = ([0, 1, 2, 3], [1, 2, 3, 4], V, n, np.arange(5))
    near, off = V.copy(), V.copy()
    near[0, 2], off[0, 2] = 0.04, 0.2
    assert assess_transfer(near, F, *args, np.zeros(5), 1.0)["ok"]
    q = assess_transfer(off, F, *args, np.zeros(5), 1.0, area_stretch=[0.2, 0.3, 1.0, 4.0])
    assert not q["ok"] and any("does not keep the base's shape" in p for p in q["problems"])
    assert any("far from developable" in p for p in q["problems"])
    assert q["area_stretch"] == pytest.approx(np.percentile([0.2, 0.3, 1.0, 4.0], [5, 95]).tolist())
    # Asked 0.1 at the centre, it reaches 0.05 there, or 0.1: half the relief is named.
    asked = np.array([0.1, 0, 0, 0, 0])
    half = V.copy()
    half[0, 2] = 0.05
    q = assess_transfer(half, F, *args, asked, 1.0)
    assert q["relief_gain"] == pytest.approx(0.5)
    assert not q["ok"] and any("relief achieved is 0.50" in p for p in q["problems"])
    full = V.copy()
    full[0, 2] = 0.1
    assert assess_transfer(full, F, *args, asked, 1.0)["ok"]
    # The texture's side of the seam: the centre next to the edge 1-2 makes a sliver there,
    # named unless the base's own seam faces are worse.
    thin = V.copy()
    thin[0, :2] = 0.47
    q = assess_transfer(thin, F, *args, np.zeros(5), 1.0, base_seam_min_angle=30.0)
    assert q["texture_seam_min_angle"] < 5
    assert not q["ok"] and any("texture faces along the seam" in p for p in q["problems"])
    assert assess_transfer(thin, F, *args, np.zeros(5), 1.0, base_seam_min_angle=2.0)["ok"]


def test_balanced_disk_map_is_injective_closer_to_an_isometry_and_keeps_its_boundary():
    import igl

    from gttjax.pipeline.parameterization import (
        balanced_disk_map,
        boundary_angles,
        harmonic_disk_map,
        signed_areas,
        symmetric_dirichlet,
    )

    # An isometry scores 4: a planar grid disk against itself.
    Vg, Fg, _ = planar_grid_disk(12)
    assert symmetric_dirichlet(Vg, Fg, Vg[:, :2]) == pytest.approx(4.0)
    # Twice the size: ||J||² = 8, ||J⁻¹||² = 0.5.
    assert symmetric_dirichlet(Vg, Fg, 2 * Vg[:, :2]) == pytest.approx(8.5)
    V, F = gttjax.load_mesh(DATA / "bunny.off")
    patch = geodesic_disk_patch(V, F, int(np.argmax(V[:, 1])), 0.25 * np.ptp(V, axis=0).max())
    Vp, Fp, b = V[patch.vertex_ids], patch.faces, patch.boundary
    uv = harmonic_disk_map(Vp, Fp, b, boundary_angles(Vp, b))
    out = balanced_disk_map(Vp, Fp, b, uv)
    assert out is not None and np.array_equal(out[b], uv[b])
    orientation = np.sign(signed_areas(uv, Fp).sum())
    assert np.all(orientation * signed_areas(out, Fp) > 0)
    scaled = Vp * np.sqrt(2 * np.pi / igl.doublearea(Vp, Fp).sum())
    # The ear tip, a thin lobe: the harmonic map's distortion energy 31 falls to about 6.
    before, after = symmetric_dirichlet(scaled, Fp, uv), symmetric_dirichlet(scaled, Fp, out)
    assert before > 20 and after < 8
    # A start that folds a face is refused (SLIM needs an injective start).
    folded = uv.copy()
    inner = np.setdiff1d(np.arange(len(uv)), b)[0]
    folded[inner] = uv[b[0]] * 1.5
    assert not np.all(orientation * signed_areas(folded, Fp) > 0)
    assert balanced_disk_map(Vp, Fp, b, folded) is None
    # A planar disk's harmonic map is near an isometry already (4.15 here, the staircase
    # boundary keeps it above 4): kept as it is.
    Vg, Fg, plane = planar_grid_disk(60)
    Vq, Fq, bq = Vg[plane.vertex_ids], plane.faces, plane.boundary
    uq = harmonic_disk_map(Vq, Fq, bq, boundary_angles(Vq, bq))
    scale = np.sqrt(2 * np.pi / igl.doublearea(Vq, Fq).sum())
    assert symmetric_dirichlet(scale * Vq, Fq, uq) < 4.2
    assert balanced_disk_map(Vq, Fq, bq, uq) is None


def test_a_flat_texture_stays_on_the_ear_tip_through_the_balanced_map_and_is_flagged_without_it():
    V, F = gttjax.load_mesh(DATA / "bunny.off")
    patch = geodesic_disk_patch(V, F, int(np.argmax(V[:, 1])), 0.25 * np.ptp(V, axis=0).max())
    flat = np.zeros((64, 64))
    # The maps' own effect, with the patch's handles alone (texture_rate=0): the default texture
    # handles hold a flat texture on the base through either map.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", QualityWarning)
        harmonic = transfer((V, F), patch, flat, correspondence="harmonic", texture_rate=0)
    with warnings.catch_warnings():
        # At 64² one texture face along the seam is at 9.1° (a sliver the gate names; 96²: none).
        warnings.simplefilter("ignore", QualityWarning)
        balanced = transfer((V, F), patch, flat, texture_rate=0)
    assert harmonic.report["correspondence"] == "harmonic" and balanced.report["correspondence"] == "balanced"
    diameter = np.linalg.norm(np.diff(V[patch.vertex_ids[np.r_[patch.boundary, patch.boundary[:1]]]], axis=0),
                              axis=1).sum() / np.pi
    # Measured (64²): the harmonic map spreads the texture's faces over 0.28-4.4 x their own
    # area and the texture balloons 20% of the patch size off the base; balanced, 0.65-2.4 x
    # and 3.4% (the bound is 5%).
    qh, qb = harmonic.quality, balanced.quality
    assert not qh["ok"] and any("far from developable" in p for p in qh["problems"])
    assert qh["max_distance_from_base"] > 0.1 * diameter
    assert not any("base's shape" in p or "relief" in p for p in qb["problems"]), qb["problems"]
    assert qb["flipped_faces"] == 0 and qb["self_intersections"] == 0
    assert qb["max_distance_from_base"] < 0.05 * diameter
    assert qb["area_stretch"][1] / qb["area_stretch"][0] < qh["area_stretch"][1] / qh["area_stretch"][0] / 2


def test_relief_can_be_held_to_the_one_asked_where_the_texture_is_stretched():
    # The bunny's ear tip, far from developable: the balanced correspondence still spreads the
    # texture's faces over up to 2.5 x their own area, and GTT-MVE, which keeps detail up to a
    # local similarity, raises the relief with them (measured at 48²: 1.14 x the relief asked).
    # Encoded divided by the local stretch (hold_relief=True) it comes out nearer the one asked
    # (1.02).
    V, F = gttjax.load_mesh(DATA / "bunny.off")
    patch = geodesic_disk_patch(V, F, int(np.argmax(V[:, 1])), 0.25 * np.ptp(V, axis=0).max())
    gravel = read_heightmap(data_path("gravel_160.png"))
    raised = transfer((V, F), patch, gravel, resolution=48, match_relief=False)
    held = transfer((V, F), patch, gravel, resolution=48, hold_relief=True, match_relief=False)
    assert raised.quality["relief_gain"] > 1.08 and not raised.report["hold_relief"]["enabled"]
    assert abs(held.quality["relief_gain"] - 1) < 0.6 * abs(raised.quality["relief_gain"] - 1)
    h = held.report["hold_relief"]
    # Cut only where stretched (never raised), and not below half (measured 0.53).
    assert h["enabled"] and 0 < h["vertices"] < held.report["texture_vertices"] and 0.4 < h["smallest_factor"] < 1
    for r in (raised, held):
        assert r.quality["ok"] and r.quality["flipped_faces"] == 0 and r.quality["self_intersections"] == 0
    # The encoding carries the relief as cut; the quality figures compare with the one asked.
    assert np.array_equal(held.correspondence.offsets, raised.correspondence.offsets)
    # By default (match_relief) the relief as solved is measured against the one asked and,
    # being more than 10% above it, encoded divided by its local gain and solved again: within
    # 10% of the one asked, nearer than the prediction from the stretch.
    matched = transfer((V, F), patch, gravel, resolution=48)
    m = matched.report["match_relief"]
    assert m["enabled"] and m["applied"] and m["gain_before"] == pytest.approx(raised.quality["relief_gain"], rel=0.02)
    assert abs(matched.quality["relief_gain"] - 1) < 0.1
    assert abs(matched.quality["relief_gain"] - 1) < abs(held.quality["relief_gain"] - 1)
    assert matched.quality["max_distance_from_base"] < raised.quality["max_distance_from_base"]
    assert 0 < m["vertices"] < matched.report["texture_vertices"] and 0.5 <= m["smallest_factor"] < 1
    assert matched.report["solves"][-1]["stage"] == "relief matched"
    # hold_relief's report counts its own cut only (it is off here).
    assert matched.report["hold_relief"]["vertices"] == 0 and matched.report["hold_relief"]["smallest_factor"] == 1
    assert matched.quality["ok"] and matched.quality["flipped_faces"] == 0 and matched.quality["self_intersections"] == 0
    assert np.array_equal(matched.correspondence.offsets, raised.correspondence.offsets)


def test_texture_handles_keep_the_relief_asked_on_a_coarse_base():
    # Fertility's top: 82 patch vertices under a 64² terrain, so 16 handles for thousands of
    # texture vertices, and between them the relief drifts above the one asked. Texture
    # vertices held at their displacement-mapped place as well (texture_rate) bring it back.
    V, F = gttjax.load_mesh(DATA / "fertility.off")
    patch = geodesic_disk_patch(V, F, int(np.argmax(V[:, 2])), 0.08 * np.ptp(V, axis=0).max())
    terrain = np.load(DATA / "jacksboro_dem_256.npy").astype(np.float64)
    loose = transfer((V, F), patch, terrain, resolution=64, texture_rate=0, match_relief=False)
    held = transfer((V, F), patch, terrain, resolution=64)  # texture_rate=5, the default
    # Measured 1.16 and 1.03.
    assert loose.quality["relief_gain"] > 1.12
    assert abs(held.quality["relief_gain"] - 1) < 0.06
    assert held.report["handles"] > loose.report["handles"] + 0.04 * held.report["texture_vertices"]
    assert held.report["texture_rate"] == 5.0 and loose.report["texture_rate"] == 0.0
    for r in (loose, held):
        assert r.quality["ok"] and r.quality["flipped_faces"] == 0 and r.quality["self_intersections"] == 0
    # The patch's own handles are the same draw either way; the texture's come on top.
    from scipy.spatial import cKDTree

    d, _ = cKDTree(held.problem.handle_targets).query(loose.problem.handle_targets)
    assert d.max() == 0.0


@pytest.mark.parametrize("bad", [-1.0, 101.0, float("nan"), "5"])
def test_texture_rate_must_be_a_percentage(bad, spot_demo):
    V, F, patch, heights = spot_demo
    with pytest.raises(gttjax.errors.ArgumentError, match="texture_rate"):
        transfer((V, F), patch, heights, resolution=32, texture_rate=bad)


@pytest.fixture(scope="module")
def spot_demo():
    V, F = gttjax.load_mesh(DATA / "spot.obj")
    patch = geodesic_disk_patch(V, F, np.array(DEMO_CENTER), DEMO_RADIUS)
    heights = read_heightmap(data_path("gravel_160.png"))
    return V, F, patch, heights


def test_demo_case_has_no_folds_and_the_relief_asked_for(spot_demo):
    V, F, patch, heights = spot_demo
    result = transfer((V, F), patch, heights, resolution=64, height=0.025)
    q = result.quality
    assert q["ok"] and q["flipped_faces"] == 0 and q["self_intersections"] == 0
    # The relief within 10% of the asked amplitude (slope of achieved against requested
    # offsets; measured 1.00 here with the texture sized by the patch's area, 0.90 by the
    # paper's boundary-length rule). So match_relief measured it and left the solve alone.
    assert abs(q["relief_gain"] - 1.0) < 0.1
    m = result.report["match_relief"]
    assert m["enabled"] and not m["applied"] and m["vertices"] == 0 and abs(m["gain_before"] - 1) < 0.1
    assert [s["stage"] for s in result.report["solves"]] == ["paper's energy"]
    # Base seam faces are the base's own (the base is not split).
    assert q["seam_min_angle"] == pytest.approx(q["base_seam_min_angle"])
    # The texture's side of the seam: cut to the patch boundary's corners, its first ring is
    # not squeezed at them (measured 21.4° here; 7.7° cut to the plain circle, outline="round").
    # The patch's harmonic map is near an isometry (distortion energy 4.35 against 4): kept.
    assert result.report["outline"] == "patch" and result.report["correspondence"] == "harmonic"
    assert q["texture_seam_min_angle"] > 15
    result.raise_if_bad()


def test_relief_squeezed_below_the_one_asked_is_raised_and_a_raise_that_folds_is_undone(spot_demo, monkeypatch):
    # Sized by the paper's boundary-length rule the demo's texture comes out small, and its
    # relief 0.90 x the asked (measured 0.898): below 1 / RELIEF_MATCH, so match_relief encodes
    # it divided by its local gain (raised only, at most 2x) and solves again.
    V, F, patch, heights = spot_demo
    T = sys.modules["gttjax.pipeline.transfer"]
    kw = dict(resolution=64, height=0.025, scale_by="boundary")
    off = transfer((V, F), patch, heights, match_relief=False, **kw)
    on = transfer((V, F), patch, heights, **kw)
    assert off.quality["relief_gain"] < 1 / T.RELIEF_MATCH
    m = on.report["match_relief"]
    assert m["applied"] and m["raise_undone"] is None and m["skipped"] is None
    assert m["gain_rounds"][0] < 1 / T.RELIEF_MATCH
    assert abs(on.quality["relief_gain"] - 1) < 0.05  # measured 1.002 after one round
    assert m["smallest_factor"] == 1.0 and 1 < m["largest_factor"] <= T.RELIEF_MATCH_MAX
    assert [s["stage"] for s in on.report["solves"]] == ["paper's energy", "relief matched"]
    for r in (off, on):
        assert r.quality["ok"] and r.quality["flipped_faces"] == 0 and r.quality["self_intersections"] == 0
    # The raise is checked by the quality figures' own tests, so it does not need the fold
    # guard: without it (unused here: the paper's energy folds nothing) the result is the same.
    unguarded = transfer((V, F), patch, heights, fold_guard=False, **kw)
    assert unguarded.report["match_relief"]["applied"]
    np.testing.assert_array_equal(unguarded.vertices, on.vertices)
    # A raise that folds is undone: provoked by a local gain of 1/8 everywhere, allowed in full
    # (the relief raised 8x folds 347 faces with CHOLMOD and 387 with SuperLU; 20x, before,
    # took over 3x the time to fold more).
    monkeypatch.setattr(T, "RELIEF_MATCH_MAX", 8.0)
    monkeypatch.setattr(T, "_local_gain", lambda asked, *args: np.full(asked.shape, 0.125))
    undone = transfer((V, F), patch, heights, **kw)
    u = undone.report["match_relief"]
    assert not u["applied"] and u["vertices"] == 0 and u["largest_factor"] == 1.0
    assert u["raise_undone"].startswith("it folded")
    assert [s["stage"] for s in undone.report["solves"]] == ["paper's energy", "relief matched"]
    assert np.array_equal(undone.vertices, off.vertices) and undone.quality["ok"]


def test_sizing_the_texture_by_area_gives_the_relief_asked_for_on_a_plane(spot_demo):
    # On a plane the texture's own shape is the exact answer, so the relief can only come out
    # short if the texture is sized wrongly. A patch boundary of grid edges zigzags: it is
    # longer than the circle around the same area, and sized by the boundary's length (the
    # paper's rule) the texture shrinks to the patch in the solve, its relief with it.
    # Cut to the patch boundary's corners (the default outline), the texture's outline zigzags
    # partly as the boundary does, and the two rules come closer.
    V, F, patch = planar_grid_disk(31)
    heights = spot_demo[3]
    # (match_relief=False: this measures the sizing, not what matching the relief makes of it.)
    gain = {(rule, outline): transfer((V, F), patch, heights, resolution=40, scale_by=rule, outline=outline,
                                      match_relief=False).quality["relief_gain"]
            for rule in ("area", "boundary") for outline in ("round", "patch")}
    assert abs(gain["area", "round"] - 1.0) < 0.05 and abs(gain["area", "patch"] - 1.0) < 0.05
    assert gain["boundary", "round"] < 0.93  # measured 0.89
    assert gain["boundary", "round"] < gain["boundary", "patch"] < 1.0  # measured 0.935


@pytest.mark.parametrize("solver", ["gn", "optimistix-lm"])
def test_result_does_not_depend_on_where_the_mesh_sits(spot_demo, solver):
    V, F, patch, heights = spot_demo
    shift = np.array([100.0, -50.0, 30.0])
    a = transfer((V, F), patch, heights, resolution=32, height=0.025, solver=solver)
    b = transfer((V + shift, F), patch, heights, resolution=32, height=0.025, solver=solver)
    assert b.solve.iterations == a.solve.iterations
    # The stopping rule no longer depends on ||x||: both stop at the same minimiser, to the
    # solver's tolerance (1e-4 relative step) times the patch size (0.7), with equal energies.
    assert np.abs((b.vertices - shift) - a.vertices).max() < 1e-4 * 0.7
    assert b.solve.energy == pytest.approx(a.solve.energy, rel=1e-6)


def test_cli_refuses_to_write_a_folded_result_unless_asked(tmp_path, capsys):
    # A small geodesic disk on the bunny's ear tip with steep gravel folds without the fold
    # guard and the relief limit through the paper's harmonic correspondence: the CLI must say
    # so, exit 4, and write nothing without --keep-bad-output.
    V, F = gttjax.load_mesh(DATA / "bunny.off")
    tip = V[np.argmax(V[:, 1])]
    out = tmp_path / "out.ply"
    np.save(tmp_path / "g.npy", read_heightmap(data_path("gravel_160.png")))
    args = ["transfer", str(DATA / "bunny.off"), "--texture", str(tmp_path / "g.npy"), "--patch-center",
            *map(str, tip), "--patch-radius", str(0.25 * np.ptp(V, axis=0).max()), "--resolution", "64",
            "--height", "0.05", "--no-fold-guard", "--no-relief-limit", "-o", str(out), "-q"]
    harmonic = ["--correspondence", "harmonic"]
    assert main(args + harmonic) == 4
    assert "faces are folded" in capsys.readouterr().err and not out.exists()
    assert main(args + harmonic + ["--keep-bad-output", "--report", str(tmp_path / "bent.json")]) == 4
    assert out.exists()
    # --flat-encoding is the paper's encoding (bend=False); the default bends it onto the base.
    report = json.loads((tmp_path / "bent.json").read_text())
    assert report["bent_encoding"] is True and report["correspondence"] == "harmonic"
    main(args + ["--keep-bad-output", "--flat-encoding", "--report", str(tmp_path / "flat.json")])
    report = json.loads((tmp_path / "flat.json").read_text())
    assert report["bent_encoding"] is False and report["correspondence"] == "balanced"
    # --no-relief-match keeps the relief as solved (match_relief=False).
    assert report["match_relief"]["enabled"] is True
    main(args + ["--keep-bad-output", "--no-relief-match", "--report", str(tmp_path / "kept.json")])
    assert json.loads((tmp_path / "kept.json").read_text())["match_relief"]["enabled"] is False


def test_transfer_warns_on_a_bad_result(spot_demo):
    V, F = gttjax.load_mesh(DATA / "bunny.off")
    tip = V[np.argmax(V[:, 1])]
    patch = geodesic_disk_patch(V, F, tip, 0.25 * np.ptp(V, axis=0).max())
    # Provoked: the paper's energy alone (no fold guard, no relief limit) through the paper's
    # harmonic map folds faces here.
    with pytest.warns(QualityWarning, match="folded"):
        result = transfer((V, F), patch, read_heightmap(data_path("gravel_160.png")), resolution=64, height=0.05,
                          fold_guard=False, limit_relief=False, correspondence="harmonic")
    with pytest.raises(gttjax.errors.QualityError):
        result.raise_if_bad()


def _bricks():
    """scikit-image's brick photograph at 64x64 (a rough, real texture; see tests/data/README.md)."""
    return np.load(DATA / "brick_64.npy").astype(np.float64)


@pytest.mark.filterwarnings("ignore::gttjax.pipeline.transfer.QualityWarning")
def test_ncc_reaiming_settles_with_relaxation_and_explains_when_it_does_not(spot_demo):
    from gttjax.models import solve_ncc

    V, F, patch, _ = spot_demo
    # With the patch's handles alone (texture_rate=0): the default texture handles steady NCC's
    # re-aiming enough that even the plain iteration settles here.
    problem = transfer((V, F), patch, _bricks(), method="ncc", texture_rate=0).problem
    plain = solve_ncc(problem, relaxation=1.0, max_iterations=30)
    relaxed = solve_ncc(problem, max_iterations=30)
    assert relaxed.converged, relaxed.reason
    assert not plain.converged and "did not settle" in plain.reason and "method 'mve'" in plain.reason
    with pytest.raises(ValueError, match="max_iterations"):
        solve_ncc(problem, max_iterations=0)


@pytest.mark.filterwarnings("ignore::gttjax.pipeline.transfer.QualityWarning")
def test_displacement_start_reaches_the_same_minimum_sooner():
    V, F = gttjax.load_mesh(DATA / "teddy.obj")
    patch = geodesic_disk_patch(V, F, 1516, 0.2 * np.ptp(V, axis=0).max())
    # The paper's energy (its flat encoding, no fold guard, which only the displacement start
    # can feed, and the relief asked everywhere: its minimiser crosses here, and the relief
    # limit would solve again from it). (Bent onto the base, both starts take 5 iterations.)
    paper = dict(resolution=48, fold_guard=False, bend=False, limit_relief=False)
    a = transfer((V, F), patch, _bricks(), init="linearized", **paper)
    b = transfer((V, F), patch, _bricks(), **paper)  # auto: the displacement mapping
    assert b.solve.energy == pytest.approx(a.solve.energy, rel=1e-6)
    # Ahead from the start (measured: energy 1.11 against 3.40, then 0.099 against 0.159) and
    # never behind (5 iterations against 6 here).
    assert b.report["iterations"] <= a.report["iterations"]
    assert b.report["energy"][0] < 0.8 * a.report["energy"][0] and b.report["energy"][1] < a.report["energy"][1]


def test_correspondence_gives_the_displacement_mapping(spot_demo):
    # GTT-DM (eq. 1) from the pipeline's own correspondence: base point + asked offset x normal,
    # for every texture vertex; the glued boundary sits on the base (its points are the base's
    # boundary vertices, to round-off of the barycentric lookup).
    V, F, patch, heights = spot_demo
    result = transfer((V, F), patch, heights, resolution=32, height=0.025)
    c = result.correspondence
    dm = c.displaced()
    assert dm.shape == (c.output_ids.size, 3)
    assert np.allclose(dm - c.base_points, c.offsets[:, None] * c.base_normals)
    assert np.allclose(np.linalg.norm(c.base_normals, axis=1), 1.0)
    b = result.problem.layout.fixed_ids
    assert np.abs(c.base_points[b] - result.vertices[c.output_ids[b]]).max() < 1e-9


def test_rough_texture_refreshes_the_preconditioner_and_reaches_the_exact_steps_minimum():
    # Brick relief on Spot's flank: the flat-texture preconditioner is poor here (CG iterations
    # grow step by step); the solver refactors the Gauss-Newton matrix and still ends where
    # exact (sparse Cholesky) steps end.
    V, F = gttjax.load_mesh(DATA / "spot.obj")
    patch = geodesic_disk_patch(V, F, np.array(DEMO_CENTER), DEMO_RADIUS)
    bricks = np.load(DATA / "brick_64.npy")
    runs = {}
    for solver in ("gn", "gn-direct"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", QualityWarning)
            runs[solver] = transfer((V, F), patch, bricks, height=0.04, solver=solver, tol=1e-8).report
    gn, direct = runs["gn"], runs["gn-direct"]
    assert gn["converged"] and direct["converged"]
    assert gn["preconditioner_refreshes"] >= 1, gn["cg_iterations"]
    assert abs(gn["energy"][-1] - direct["energy"][-1]) <= 1e-6 * direct["energy"][-1]
