"""Eager checks of descriptors computed in the JAX tier (run once, in preprocessing).

Inside ``jit`` the descriptors use safe arithmetic and never produce NaN; these checks turn
the degenerate cases that safe arithmetic hides into errors that name the vertex.
"""

from __future__ import annotations

import numpy as np

from ..errors import DegenerateGeometryError
from .rings import OneRings

# 1 - c² below this means the edge is within ~1e-6 rad of the normal: b = cot(angle) > 1e6.
_PARALLEL_TOL = 1e-12
# A weight sum this small relative to a single weight means the projected ring wraps around
# the centre with no room inside: it is not star-shaped about the projected vertex.
_WEIGHT_SUM_TOL = 1e-12


def _first_bad_row(bad: np.ndarray, topo: OneRings) -> int:
    return int(topo.interior[np.flatnonzero(bad)[0]])


def check_ring_normals(normals, topo: OneRings, what: str) -> None:
    """Raise if a ring's normal is zero (a flat, self-cancelling or collapsed ring)."""
    norms = np.linalg.norm(topo.unpad_rows(np.asarray(normals)), axis=1)
    bad = ~(norms > 0.5)
    if bad.any():
        raise DegenerateGeometryError(
            f"degenerate one-ring at vertex {_first_bad_row(bad, topo)} "
            f"({int(bad.sum())} vertices in all): its {what} normal is undefined"
        )


def check_weights(weights, topo: OneRings, what: str) -> None:
    """Raise if a row of weights is not finite or its raw weights nearly cancel."""
    w = topo.unpad_rows(np.asarray(weights))
    mask = topo.unpad_rows(topo.numpy["mask"])
    bad = ~np.all(np.isfinite(w), axis=1) | (np.abs(np.sum(np.where(mask, w, 0), axis=1) - 1) > 1e-6)
    bad |= np.max(np.abs(w), axis=1) * _WEIGHT_SUM_TOL > 1
    if bad.any():
        raise DegenerateGeometryError(
            f"{what} weights undefined at vertex {_first_bad_row(bad, topo)} "
            f"({int(bad.sum())} vertices in all): its projected one-ring is not star-shaped "
            "or has coincident points"
        )


def check_mve_encoding(V, topo: OneRings, w, b, normals, cosines=None) -> None:
    """Raise :class:`DegenerateGeometryError` where ``(w, b)`` of eq. (11)-(12) is undefined.

    ``cosines`` (the ``c_ij`` of eq. 12) are recomputed from ``V`` when not given.
    """
    from .mve import edge_normal_cosines  # local: keeps this module import-light

    check_ring_normals(normals, topo, "MVE")
    if cosines is None:
        cosines = edge_normal_cosines(V, topo.rings, normals)
    c = topo.unpad_rows(np.asarray(cosines))
    mask = topo.unpad_rows(topo.numpy["mask"])
    parallel = mask & (1.0 - c * c < _PARALLEL_TOL)
    if parallel.any():
        r, k = np.argwhere(parallel)[0]
        raise DegenerateGeometryError(
            f"edge ({int(topo.interior[r])}, {int(topo.numpy['neighbors'][r, k])}) is parallel "
            "to the MVE normal of its first vertex, so b = c/sqrt(1-c²) is infinite (eq. 12)"
        )
    check_weights(w, topo, "MVE mean-value")
