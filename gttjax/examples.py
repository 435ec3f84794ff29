"""Synthetic GTT problems with a known answer (Example 3: parametric displacement mapping).

A height map on the unit square is laid on a parametric surface piece by exact displacement
mapping (1), ``x(u, v) = S(u, v) + h(u, v) n(u, v)`` (GTT-DM). The texture's boundary is pinned
to ``x`` on the boundary and handles pull a random subset of vertices towards ``x``, so the
GTT solution can be compared with the exact displaced surface.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry.grid import heightmap_mesh
from .geometry.topology import boundary_loops


@dataclass(frozen=True)
class SyntheticProblem:
    """Inputs of :func:`gttjax.models.build_problem` plus the exact displaced surface."""

    V_source: np.ndarray
    F_source: np.ndarray
    fixed_ids: np.ndarray
    fixed_positions: np.ndarray
    handle_ids: np.ndarray
    handle_targets: np.ndarray
    exact: np.ndarray


def bumpy_heights(n: int, amplitude: float = 0.02, seed: int = 0) -> np.ndarray:
    """A smooth random height map ``(n, n)`` on the unit square (a few random bumps)."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, n)
    u, v = np.meshgrid(t, t, indexing="xy")
    h = np.zeros((n, n))
    for _ in range(12):
        cu, cv = rng.uniform(0.1, 0.9, 2)
        s = rng.uniform(0.04, 0.1)
        h += rng.uniform(-1, 1) * np.exp(-((u - cu) ** 2 + (v - cv) ** 2) / (2 * s * s))
    h += 0.3 * np.sin(14 * np.pi * u) * np.sin(14 * np.pi * v)
    return amplitude * h / np.abs(h).max()


def cylinder_problem(n: int, *, rate: float = 20.0, angle: float = np.pi / 2, radius: float = 1.0,
                     amplitude: float = 0.02, seed: int = 0, heights=None) -> SyntheticProblem:
    """An ``n x n`` height-map texture displaced onto a cylinder piece of ``angle`` radians.

    ``heights`` (an ``(n, n)`` array, in units of the texture's side) replaces the default
    smooth random bumps of ``amplitude``.

    The source texture is the flat grid with heights (size 1 x 1); the target surface is
    ``S(u, v) = (R sin θ, v·L, R cos θ)``, ``θ = (u - ½)·angle``, ``L = R·angle`` (isometric to the
    square), normal ``n = (sin θ, 0, cos θ)``. ``rate`` percent of the interior vertices are handles.
    """
    if heights is None:
        h = bumpy_heights(n, amplitude, seed)
    else:
        h = np.asarray(heights, dtype=np.float64)
        if h.shape != (n, n) or not np.isfinite(h).all():
            raise ValueError(f"heights must be a finite ({n}, {n}) array, got shape {h.shape}")
    V, F = heightmap_mesh(h, 1.0 / (n - 1))
    u, v = V[:, 0], V[:, 1]
    theta = (u - 0.5) * angle
    length = radius * angle
    normal = np.stack([np.sin(theta), np.zeros_like(theta), np.cos(theta)], axis=1)
    base = np.stack([radius * np.sin(theta), v * length, radius * np.cos(theta)], axis=1)
    exact = base + (V[:, 2] * length)[:, None] * normal
    V = V * length
    bnd = boundary_loops(F, len(V))[0]
    interior = np.setdiff1d(np.arange(len(V)), bnd)
    rng = np.random.default_rng(seed + 1)
    handles = np.sort(rng.choice(interior, int(interior.size * rate / 100), replace=False))
    return SyntheticProblem(V, F, bnd, exact[bnd], handles, exact[handles], exact)


def planar_grid_disk(n: int = 40, radius: float = 0.6):
    """A geodesic disk of ``radius`` around the origin on an ``n × n`` grid of ``[-1, 1]²`` in the
    plane ``z = 0``: a base where a height map's own shape is the exact transfer, with the
    zigzag boundary of mesh edges that real patches have. Returns ``(V, F, patch)``."""
    from .geometry.patch import geodesic_disk_patch

    x, y = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n))
    V = np.column_stack([x.ravel(), y.ravel(), np.zeros(n * n)])
    a = (np.arange(n - 1)[:, None] * n + np.arange(n - 1)[None, :]).ravel()
    F = np.concatenate([np.stack([a, a + 1, a + n + 1], 1), np.stack([a, a + n + 1, a + n], 1)])
    return V, F, geodesic_disk_patch(V, F, np.zeros(3), radius)
