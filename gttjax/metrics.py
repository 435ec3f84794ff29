"""Hausdorff distances between meshes (eq. 22), vertex-to-vertex and point-to-surface."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .errors import ArgumentError
from .geometry.validation import check_mesh_arrays


def hausdorff_vertices(VA, VB) -> float:
    """The paper's form of (22): symmetric Hausdorff distance between two vertex sets."""
    VA, VB = np.asarray(VA, dtype=np.float64), np.asarray(VB, dtype=np.float64)
    d_ab = cKDTree(VB).query(VA)[0].max()
    d_ba = cKDTree(VA).query(VB)[0].max()
    return float(max(d_ab, d_ba))


def sample_surface(V, F, n_points: int, seed: int = 0) -> np.ndarray:
    """``n_points`` points uniformly distributed by area on a triangle mesh (plus its vertices)."""
    V, F = check_mesh_arrays(V, F)
    area = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    rng = np.random.default_rng(seed)
    face = rng.choice(F.shape[0], size=n_points, p=area / area.sum())
    r1, r2 = rng.random(n_points), rng.random(n_points)
    s = np.sqrt(r1)
    bary = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)
    pts = np.einsum("pk,pkc->pc", bary, V[F[face]])
    return np.vstack([V[np.unique(F)], pts])


def point_to_surface(points, V, F) -> np.ndarray:
    """Distance from each point to the nearest point of the triangle mesh ``(V, F)``."""
    import igl

    V, F = check_mesh_arrays(V, F)  # libigl crashes on out-of-range indices
    points = np.ascontiguousarray(np.asarray(points, dtype=np.float64))
    if points.ndim != 2 or points.shape[1] != 3 or not np.isfinite(points).all():
        raise ArgumentError(f"points must be a finite (n, 3) array, got shape {points.shape}")
    d2, _, _ = igl.point_mesh_squared_distance(points, V, F)
    return np.sqrt(np.asarray(d2))


def hausdorff_surfaces(VA, FA, VB, FB, n_points: int = 20000, seed: int = 0) -> float:
    """Symmetric point-to-surface Hausdorff distance, from area-uniform samples of both meshes."""
    a = point_to_surface(sample_surface(VA, FA, n_points, seed), VB, FB).max()
    b = point_to_surface(sample_surface(VB, FB, n_points, seed + 1), VA, FA).max()
    return float(max(a, b))
