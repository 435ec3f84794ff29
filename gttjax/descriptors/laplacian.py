"""Laplacian coordinates, LAP (eq. 2-4).

Sign convention: ``L_w`` has unit diagonal and ``-w_ij`` off the diagonal, with each row's
weights summing to 1, so ``δ_L = L_w V = v_i - Σ_j w_ij v_j`` points roughly along the outward
normal times twice the mean curvature on a convex surface. In libigl's terms, for an interior
vertex, ``w_ij = C_ij / Σ_k C_ik`` where ``C = igl.cotmatrix`` (negative semi-definite, with
``C_ij = ½(cot α_ij + cot β_ij)``); that is, ``L_w = diag(C)⁻¹ C`` on interior rows.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from .._config import jitted_entry
from ._safe import safe_divide, safe_norm
from .mean_value import ring_difference
from .rings import Rings, gather_ring


def _cot_at(apex, p, q):
    """Cotangent of the angle at ``apex`` of triangle ``(apex, p, q)``."""
    a, b = p - apex, q - apex
    return safe_divide(jnp.sum(a * b, axis=-1), safe_norm(jnp.cross(a, b)))


@jitted_entry()
def uniform_weights(V: Float[Array, "nv 3"], rings: Rings) -> Float[Array, "rows D"]:
    """``w_ij = 1 / d_i`` (``V`` only fixes dtype; the weights are purely combinatorial)."""
    m = rings.mask.astype(V.dtype)
    return m / jnp.sum(m, axis=-1, keepdims=True)


@jitted_entry()
def cotangent_weights(V: Float[Array, "nv 3"], rings: Rings) -> Float[Array, "rows D"]:
    """Normalised cotangent weights ``w_ij ∝ ½(cot α_ij + cot β_ij)``.

    ``α_ij`` is the angle opposite edge ``ij`` in face ``(i, prev(j), j)`` and ``β_ij`` the one
    in face ``(i, j, next(j))``. Rows sum to 1; obtuse triangles can make single weights
    negative, exactly as in ``igl.cotmatrix``.
    """
    raw = _raw_cotangents(V, rings)
    return safe_divide(raw, jnp.sum(raw, axis=-1, keepdims=True))


def _raw_cotangents(V, rings: Rings):
    """``½(cot α_ij + cot β_ij)`` per ring slot (zero on padding)."""
    vc, vn, vnext, vprev = gather_ring(V, rings)
    vc = vc[:, None, :]
    raw = 0.5 * (_cot_at(vprev, vc, vn) + _cot_at(vnext, vc, vn))
    return jnp.where(rings.mask, raw, 0.0)


@jitted_entry()
def cotangent_row_sums(V: Float[Array, "nv 3"], rings: Rings) -> Float[Array, " rows"]:
    """``Σ_j ½(cot α_ij + cot β_ij)`` per ring centre: the diagonal of the unnormalised
    cotangent Laplacian (``-diag(igl.cotmatrix)`` on interior rows), which
    :func:`cotangent_weights` divides out."""
    return jnp.sum(_raw_cotangents(V, rings), axis=-1)


@jitted_entry(static_argnames=('kind',))
def laplacian_weights(V: Float[Array, "nv 3"], rings: Rings, kind: str = "cotangent"):
    """Row-normalised Laplacian weights, ``kind`` = ``"cotangent"`` or ``"uniform"``."""
    if kind == "cotangent":
        return cotangent_weights(V, rings)
    if kind == "uniform":
        return uniform_weights(V, rings)
    raise ValueError(f"unknown Laplacian weights {kind!r}; use 'cotangent' or 'uniform'")


@jitted_entry()
def laplacian_coordinates(
    V: Float[Array, "nv 3"], rings: Rings, weights: Float[Array, "rows D"]
) -> Float[Array, "rows 3"]:
    """``δ_L = L_w V`` (eq. 3) on every ring centre."""
    return ring_difference(V, rings, weights)
