"""Normal-controlled coordinates, NCC (eq. 6-8).

The vertex normal is the **area-weighted** one: the normalised sum of the cross products
``(v_j - v_i) × (v_{j+1} - v_i)`` over the ring, i.e. of the incident faces' doubled-area
normals. The ring is projected on the plane through ``v_i`` orthogonal to it and weighted
by mean-value coordinates. Because mean-value coordinates reproduce linear functions,
``Σ_j w_ij v'_j = v_i`` and so ``δ_N = v_i - Σ_j w_ij v_j`` is parallel to ``n_i``.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from .._config import jitted_entry
from ._safe import normalize
from .mean_value import mean_value_weights, ring_difference
from .rings import Rings, gather_ring


@jitted_entry()
def vertex_normals(V: Float[Array, "nv 3"], rings: Rings) -> Float[Array, "rows 3"]:
    """Area-weighted unit normals at the ring centres."""
    vc, vn, vnext, _ = gather_ring(V, rings)
    e, e_next = vn - vc[:, None, :], vnext - vc[:, None, :]
    area_normals = jnp.where(rings.mask[..., None], jnp.cross(e, e_next), 0.0)
    return normalize(jnp.sum(area_normals, axis=1))


@jitted_entry()
def ncc_weights(V: Float[Array, "nv 3"], rings: Rings) -> Float[Array, "rows D"]:
    """Mean-value weights of ``v_i`` in its ring projected along the vertex normal (eq. 6)."""
    return mean_value_weights(V, rings, vertex_normals(V, rings))


@jitted_entry()
def ncc_coordinates(
    V: Float[Array, "nv 3"], rings: Rings, weights: Float[Array, "rows D"]
) -> Float[Array, "rows 3"]:
    """``δ_N = N_w V`` (eq. 7) on every ring centre."""
    return ring_difference(V, rings, weights)
