"""Soft constraints (§5.2): handles ``v̄`` from random patch vertices, eq. (27) and (30)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def choose_patch_vertices(candidates, n_patch: int, rate: float, seed: int) -> np.ndarray:
    """``m = floor(n_P r / 100)`` vertices drawn without replacement (seeded) from ``candidates``."""
    m = min(int(np.floor(n_patch * rate / 100.0)), len(candidates))
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(np.asarray(candidates), size=m, replace=False)) if m > 0 else np.zeros(0, np.int64)


def match_in_disk(patch_uv, texture_uv, texture_candidates):
    """For each patch point, the nearest texture candidate vertex in the disk (KD-tree)."""
    tree = cKDTree(texture_uv[texture_candidates])
    _, idx = tree.query(patch_uv)
    return np.asarray(texture_candidates)[idx]


def tangent_frames(V, F, uv, normals) -> tuple[np.ndarray, np.ndarray]:
    """Per-vertex tangent ``t`` (direction of increasing ``u`` of the disk map) and ``b = n × t``."""
    import igl

    G = igl.grad(np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64))
    m = F.shape[0]
    grad_u = (G @ uv[:, 0]).reshape(3, m).T
    area = igl.doublearea(V, F)
    t = np.zeros_like(V)
    np.add.at(t, F.ravel(), np.repeat(grad_u * area[:, None], 3, axis=0))
    t -= np.sum(t * normals, axis=1, keepdims=True) * normals
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-300)
    return t, np.cross(normals, t)
