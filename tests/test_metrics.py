"""Hausdorff distances (eq. 22): closed forms."""

from __future__ import annotations

import numpy as np

from gttjax.metrics import hausdorff_surfaces, hausdorff_vertices, point_to_surface

from .conftest import load

SQUARE_V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=float)
SQUARE_F = np.array([[0, 1, 2], [0, 2, 3]])


def test_square_lifted_along_its_normal_is_at_the_lift():
    lift = np.array([0.0, 0.0, 0.3])
    # Every point of either square is exactly 0.3 from the other one, in both forms.
    assert np.isclose(hausdorff_vertices(SQUARE_V, SQUARE_V + lift), 0.3, atol=1e-15)
    assert np.isclose(hausdorff_surfaces(SQUARE_V, SQUARE_F, SQUARE_V + lift, SQUARE_F, n_points=500), 0.3,
                      atol=1e-12)


def test_translated_real_mesh_is_within_the_shift():
    V, F = load("teddy.obj")
    shift = np.array([0.0, 0.0, 0.01 * np.ptp(V, axis=0).max()])
    # p + t is within |t| of p, which lies on the other mesh: both distances are at most |t|
    # (and positive: a closed surface cannot be translated onto itself).
    assert 0.0 < hausdorff_vertices(V, V + shift) <= np.linalg.norm(shift) * (1 + 1e-12)
    assert 0.0 < hausdorff_surfaces(V, F, V + shift, F, n_points=3000) <= np.linalg.norm(shift) * (1 + 1e-9)
    assert hausdorff_vertices(V, V) == 0.0


def test_point_to_surface_of_a_square():
    pts = np.array([[0.3, 0.4, 0.25], [0.9, 0.1, -0.5], [2.0, 0.5, 0.0]])
    np.testing.assert_allclose(point_to_surface(pts, SQUARE_V, SQUARE_F), [0.25, 0.5, 1.0], atol=1e-12)
