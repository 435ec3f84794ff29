"""Inverse problems (5), (9), (15): encode, then decode with the boundary fixed (round trips)."""

from __future__ import annotations

import numpy as np
import pytest

import gttjax
from gttjax.examples import bumpy_heights
from gttjax.geometry import geodesic_disk_patch
from gttjax.models import decode_lap, decode_mve, decode_ncc


@pytest.fixture(scope="module")
def bunny_patch(meshes):
    V, F = meshes["bunny.off"]
    patch = geodesic_disk_patch(V, F, center=1000, radius=0.25 * np.ptp(V, axis=0).max())
    return patch.vertices(V), patch.faces, patch.boundary


@pytest.fixture(scope="module")
def grid100():
    V, F = gttjax.heightmap_mesh(bumpy_heights(100, amplitude=0.03, seed=5), 1.0 / 99)
    return V, F, gttjax.geometry.boundary_loops(F, len(V))[0]


def _relative_interior_error(result, V, boundary):
    interior = np.setdiff1d(np.arange(len(V)), boundary)
    return np.linalg.norm(result.vertices - V[interior]) / np.linalg.norm(V[interior])


# The decoders solve square, well-conditioned systems (LAP/NCC) or converge Gauss-Newton to
# 1e-10 (MVE); 1e-8 relative is the bar and leaves ~100x margin for round-off.
TOL = 1e-8


@pytest.mark.parametrize("decoder", [decode_lap, decode_ncc, decode_mve], ids=["lap", "ncc", "mve"])
@pytest.mark.parametrize("case", ["bunny_patch", "grid100"])
def test_round_trip(decoder, case, request):
    V, F, boundary = request.getfixturevalue(case)
    result = decoder(V, F, boundary)
    assert result.converged, result.reason
    assert _relative_interior_error(result, V, boundary) < TOL


def test_bunny_patch_is_a_real_disk(bunny_patch):
    V, F, boundary = bunny_patch
    assert len(V) > 150 and boundary.size > 20  # a patch of substance, not a toy


def test_mve_round_trip_is_nontrivial(bunny_patch):
    """Gauss-Newton starts from the minimal surface, far from the answer, and still recovers it."""
    V, F, boundary = bunny_patch
    result = decode_mve(V, F, boundary)
    assert result.history["energy"][0] > 1e6 * result.history["energy"][-1]
    assert result.iterations >= 2
