"""One-ring topology: cyclic counter-clockwise order, padding, buckets, boundaries, genus."""

from __future__ import annotations

import numpy as np
import pytest

import gttjax
from gttjax.geometry import build_one_rings, fixed_bucket, size_bucket
from gttjax.geometry.dirichlet import dirichlet_layout

from .conftest import load


@pytest.mark.parametrize("name", ["spot.obj", "bunny.off", "teddy.obj", "fertility.off", "camelhead.off"])
def test_rings_follow_face_orientation(name):
    V, F = load(name)
    topo = build_one_rings(F, len(V))
    nb = topo.numpy
    rows = topo.n_interior
    # Every consecutive pair (centre, nbr[k], next[k]) must be a face of the mesh, with the
    # same cyclic orientation: this is what "counter-clockwise consistent with faces" means.
    def canonical(T):  # each triangle rotated to start at its smallest id, as one integer key
        T = np.asarray(T, dtype=np.int64)
        T = np.take_along_axis(T, (np.arange(3) + np.argmin(T, axis=1)[:, None]) % 3, axis=1)
        return (T[:, 0] * len(V) + T[:, 1]) * len(V) + T[:, 2]

    centre = np.repeat(topo.interior[:, None], nb["neighbors"].shape[1], axis=1)
    tri = np.stack([centre, nb["neighbors"][:rows], nb["next"][:rows]], axis=-1)[nb["mask"][:rows]]
    assert np.isin(canonical(tri), canonical(F)).all()
    # Valence equals the number of incident faces for interior vertices.
    counts = np.bincount(F.ravel(), minlength=len(V))
    np.testing.assert_array_equal(topo.valence, counts[topo.interior])


def test_padding_and_buckets(meshes):
    V, F = meshes["bunny.off"]
    topo = build_one_rings(F, len(V))
    D = topo.max_valence
    assert D % 4 == 0 and D >= topo.valence.max()
    rows = topo.numpy["neighbors"].shape[0]
    assert rows == size_bucket(topo.n_interior) and rows >= topo.n_interior
    mask = topo.numpy["mask"]
    np.testing.assert_array_equal(mask[: topo.n_interior].sum(1), topo.valence)
    # Padding slots repeat the first neighbour; padding rows copy row 0.
    first = topo.numpy["neighbors"][:, :1]
    assert np.all(np.where(mask, True, topo.numpy["neighbors"] == first))
    assert not topo.numpy["row_mask"][topo.n_interior:].any()


def test_size_bucket_is_monotone_and_tight():
    sizes = np.arange(1, 200_000, 997)
    b = np.array([size_bucket(int(n)) for n in sizes])
    assert np.all(b >= sizes) and np.all(np.diff(b) >= 0)
    assert np.all(b[sizes > 64] <= 1.25 * sizes[sizes > 64] + 1)


def test_fixed_bucket_is_a_power_of_two_and_the_face_bucket_holds_a_disks_faces():
    sizes = np.arange(0, 5000)
    b = np.array([fixed_bucket(int(n)) for n in sizes])
    assert np.all(b >= np.maximum(sizes, 64)) and np.all(np.diff(b) >= 0)
    assert np.all((b & (b - 1)) == 0) and np.all(b[sizes > 64] < 2 * sizes[sizes > 64])
    assert len(set(b[(sizes >= 32) & (sizes <= 56)])) == 1  # one row bucket's boundaries: one shape
    # A square grid and a disk cut from it: their faces fit the layout's face bucket.
    for n, cut in ((12, False), (31, False), (40, True)):
        V, F = gttjax.heightmap_mesh(np.zeros((n, n)))
        if cut:
            centre = V[:, :2].mean(axis=0)
            inside = np.linalg.norm(V[F][:, :, :2].mean(axis=1) - centre, axis=1) < 0.45 * np.ptp(V[:, 0])
            F = F[inside]
            used = np.unique(F)
            remap = -np.ones(len(V), dtype=np.int64)
            remap[used] = np.arange(used.size)
            V, F = V[used], remap[F]
        (loop,) = build_one_rings(F, len(V)).boundary_loops
        layout = dirichlet_layout(F, len(V), loop)
        assert layout.n_fixed_bucket == fixed_bucket(loop.size) and F.shape[0] <= layout.face_bucket


def test_boundary_loop_of_grid_is_counter_clockwise():
    V, F = gttjax.heightmap_mesh(np.zeros((6, 7)))
    topo = build_one_rings(F, len(V))
    (loop,) = topo.boundary_loops
    assert loop.size == 2 * (6 + 7) - 4
    xy = V[loop, :2]
    signed_area = 0.5 * np.sum(xy[:, 0] * np.roll(xy[:, 1], -1) - np.roll(xy[:, 0], -1) * xy[:, 1])
    assert signed_area > 0  # counter-clockwise seen from +z, the faces' normal side
    assert topo.n_interior == 4 * 5


def test_camelhead_boundary_and_genus4():
    V, F = load("camelhead.off")
    topo = build_one_rings(F, len(V))
    assert len(topo.boundary_loops) == 1
    assert topo.n_interior + topo.boundary_loops[0].size == len(V)
    V, F = load("fertility.off")
    topo = build_one_rings(F, len(V))
    assert topo.boundary_loops == () and topo.n_interior == len(V)
    assert len(V) - len(F) // 2 * 3 + len(F) == 2 - 2 * 4  # Euler characteristic of genus 4
