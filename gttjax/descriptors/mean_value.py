"""Mean-value weights of a vertex with respect to its projected one-ring (eq. 6 and 11).

NCC and MVE both weight a ring by the mean-value coordinates of a point inside the ring
after projecting everything on a plane with unit normal ``n``; they differ only in the
plane (through ``v_i`` for NCC, through the ring centroid for MVE). Since the weights only
depend on the in-plane vectors ``u_k = N (v_k - v_i)``, ``N = I - n nᵀ``, which are the
same for every plane of normal ``n``, one function serves both.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from .._config import jitted_entry
from ._safe import safe_divide, safe_norm
from .rings import Rings, gather_ring


def project_on_plane(x: Float[Array, "... 3"], normal: Float[Array, "... 3"]):
    """``N x = x - (x·n) n`` for unit ``n`` (broadcasting over leading axes)."""
    return x - jnp.sum(x * normal, axis=-1, keepdims=True) * normal


def _tan_half_angle(a, b, normal):
    """``tan(θ/2)`` of the signed angle from ``a`` to ``b`` about ``normal`` (in-plane vectors).

    Uses ``tan(θ/2) = sin θ / (1 + cos θ) = ((a×b)·n) / (|a||b| + a·b)``, which is finite for
    every angle but ±π (a ring that folds back through the centre, i.e. is not star-shaped).
    """
    sin_part = jnp.sum(jnp.cross(a, b) * normal, axis=-1)
    cos_part = safe_norm(a) * safe_norm(b) + jnp.sum(a * b, axis=-1)
    return safe_divide(sin_part, cos_part)


@jitted_entry()
def mean_value_weights(
    V: Float[Array, "nv 3"], rings: Rings, normals: Float[Array, "rows 3"]
) -> Float[Array, "rows D"]:
    """Normalised mean-value weights ``w_ij`` of each ring centre (rows sum to 1).

    ``w̄_ij = (tan(γ_ij/2) + tan(δ_ij/2)) / ||v'_i - v'_j||`` with ``γ, δ`` the signed angles
    at the projected centre to the projected predecessor and successor of ``j`` (counter-
    clockwise about ``n``). Signed angles make the weights the true mean-value coordinates
    of any star-shaped projected ring (they reproduce linear functions), not only convex ones.
    """
    vc, vn, vnext, vprev = gather_ring(V, rings)
    n = normals[:, None, :]
    u = project_on_plane(vn - vc[:, None, :], n)
    u_next = project_on_plane(vnext - vc[:, None, :], n)
    u_prev = project_on_plane(vprev - vc[:, None, :], n)
    raw = (_tan_half_angle(u_prev, u, n) + _tan_half_angle(u, u_next, n)) / jnp.where(
        rings.mask, safe_norm(u), 1.0
    )
    raw = jnp.where(rings.mask, raw, 0.0)
    return safe_divide(raw, jnp.sum(raw, axis=-1, keepdims=True))


def weighted_ring_sum(V: Float[Array, "nv 3"], rings: Rings, weights: Float[Array, "rows D"]):
    """``Σ_j w_ij v_j`` for every row."""
    return jnp.einsum("rd,rdc->rc", weights, V[rings.neighbors])


def ring_difference(V: Float[Array, "nv 3"], rings: Rings, weights: Float[Array, "rows D"]):
    """``v_i - Σ_j w_ij v_j``: the row of ``(I - W) V`` at each ring centre (eq. 2, 7)."""
    return V[rings.centers] - weighted_ring_sum(V, rings, weights)
