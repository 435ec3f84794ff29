"""Mean value encoding, MVE (eq. 10-15).

For each ring centre ``v_i`` with neighbours ``v_j`` (counter-clockwise):

* ``l = (1/d_i) Σ_j v_j`` and ``n_i = normalise(Σ_j (v_j - l) × (v_{j+1} - l))`` (eq. 10,
  evaluated with the first neighbour as origin, see :func:`ring_normal`);
* the projection plane passes through ``l`` with normal ``n_i``: ``v' = v - ((v - l)·n_i) n_i``;
* ``w_ij`` are the mean-value weights of ``v'_i`` in the projected ring (eq. 11);
* ``b_ij = c_ij / sqrt(1 - c_ij²)``, ``c_ij = (v_i - v_j)·n_i / ||v_i - v_j||`` (eq. 12), the
  cotangent of the angle between the edge and the normal;
* ``F_i(V; w, b) = Σ_j w_ij (v_j + ||N_i Σ_k w_ik (v_k - v_j)|| b_ij n_i)`` (eq. 14), with
  ``N_i = I - n_i n_iᵀ`` and ``n_i`` recomputed from the current ``V``; ``F_i`` does not
  depend on ``v_i``;
* the residual of the inverse problem (15) is ``r_i(V) = v_i - F_i(V; w, b)``.

``w, b`` are invariant under translation, rotation and isotropic scaling, hence so is the
map ``V ↦ F(V; w(V), b(V))``: it returns ``V`` itself on every mesh whose projected rings
are star-shaped.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from .._config import jitted_entry
from ._safe import normalize, safe_divide, safe_norm
from .mean_value import mean_value_weights, project_on_plane
from .rings import Rings, gather_ring


@jitted_entry()
def ring_centroids(V: Float[Array, "nv 3"], rings: Rings) -> Float[Array, "rows 3"]:
    """``l``: the mean of each ring's neighbours."""
    m = rings.mask[..., None].astype(V.dtype)
    return jnp.sum(V[rings.neighbors] * m, axis=1) / jnp.sum(m, axis=1)


def ring_normal(ring: Float[Array, "D 3"], ring_next: Float[Array, "D 3"], mask: Bool[Array, " D"]):
    """The MVE normal of eq. (10) of one ring (kernel; vmapped by :func:`mve_normals`).

    The cyclic sum ``Σ_j (v_j - o) × (v_{j+1} - o)`` is the same for every origin ``o`` (the
    terms in ``o`` telescope away), so eq. (10)'s centroid ``l`` may be replaced by the first
    neighbour: same value, a cheaper kernel, and still translation-invariant in floating point.
    """
    o = ring[0]
    cross = jnp.where(mask[:, None], jnp.cross(ring - o, ring_next - o), 0.0)
    return normalize(jnp.sum(cross, axis=0))


def ring_reconstruction(ring, ring_next, mask, w, b, freeze_normals: bool = False):
    """``F_i`` of eq. (14) for one ring given as local ``(D, 3)`` arrays (kernel).

    ``F_i = a + (Σ_j w_ij b_ij ||N_i (a - v_j)||) n_i`` with ``a = Σ_k w_ik v_k``, which is
    eq. (14) after using ``Σ_j w_ij = 1``.
    """
    normal = ring_normal(ring, ring_next, mask)
    if freeze_normals:
        normal = jax.lax.stop_gradient(normal)
    mean = w @ ring
    u = project_on_plane(mean - ring, normal)
    return mean + jnp.sum(w * b * safe_norm(u)) * normal


@jitted_entry()
def mve_normals(V: Float[Array, "nv 3"], rings: Rings) -> Float[Array, "rows 3"]:
    """The MVE normal of eq. (10) at every ring centre."""
    return jax.vmap(ring_normal)(V[rings.neighbors], V[rings.next], rings.mask)


def edge_normal_cosines(V, rings: Rings, normals) -> Float[Array, "rows D"]:
    """``c_ij = (v_i - v_j)·n_i / ||v_i - v_j||`` of eq. (12)."""
    vc, vn, _, _ = gather_ring(V, rings)
    e = vc[:, None, :] - vn
    return safe_divide(jnp.sum(e * normals[:, None, :], axis=-1), safe_norm(e))


@jitted_entry()
def mve_encoding(V: Float[Array, "nv 3"], rings: Rings):
    """The MVE coefficients ``(w, b)`` of eq. (11)-(12), each of shape ``(rows, D)``.

    No checks happen here (this runs under ``jit``); use
    :func:`gttjax.descriptors.check_mve_encoding` on the result in preprocessing.
    """
    normals = mve_normals(V, rings)
    w = mean_value_weights(V, rings, normals)
    c = edge_normal_cosines(V, rings, normals)
    b = safe_divide(c, jnp.sqrt(jnp.clip(1.0 - c * c, 0.0)))
    return w, jnp.where(rings.mask, b, 0.0)


# The largest elevation (radians) that bending adds to a flat edge: past it the base's
# curvature radius is below the texture's edge length and the estimate below means nothing.
MAX_BEND = 0.5


@jitted_entry()
def bent_mve_heights(b: Float[Array, "rows D"], rings: Rings, V: Float[Array, "nv 3"], points: Float[Array, "nv 3"],
                     normals: Float[Array, "nv 3"]) -> Float[Array, "rows D"]:
    """The heights ``b`` of the encoding of ``V`` bent onto a curved base surface.

    ``b_ij`` is the height of ``v_i`` over the neighbour ``v_j`` along the ring's normal, per
    unit of their distance in the ring's plane (the tangent of the edge's elevation, eq. 12).
    Laid on a surface with unit normals ``n`` at points ``p``, the surface itself falls away
    from the tangent plane by ``½ κ t²`` over a distance ``t`` along it (``κ`` its normal
    curvature along the edge, ``1/R`` on a sphere of radius ``R``), which adds ``½ κ t`` to
    ``b_ij``. The curvature is the base's between the points under the two ends, ``κ_ij =
    (n_j - n_i)·(p_j - p_i) / ||p_j - p_i||²`` (positive where the surface bends away from its
    normal), and ``t`` is the texture edge's own length in the ring's plane, ``||v_j - v_i|| /
    sqrt(1 + b_ij²)``, but never more than ``||p_j - p_i||`` (where the correspondence packs
    the texture tighter than its own spacing, the turn of the normal between the points is all
    there is). So a flat texture decodes to the curved patch itself instead of a membrane
    spanned between the handles, and a steep edge (small ``t``) is hardly changed. ``points,
    normals`` are per vertex in the rings' index space (the base point under each texture
    vertex, the base's smooth normal there); the added height is clipped to
    ``±tan(MAX_BEND)`` and is 0 for coincident points.
    """
    vc, vn, _, _ = gather_ring(V, rings)
    pc, pn, _, _ = gather_ring(points, rings)
    nc, nn, _, _ = gather_ring(normals, rings)
    e = pn - pc[:, None, :]
    length = safe_norm(e)
    turn = safe_divide(jnp.sum((nn - nc[:, None, :]) * e, axis=-1), length)  # κ ||p_j - p_i||
    in_plane = safe_norm(vn - vc[:, None, :]) / jnp.sqrt(1.0 + b * b)
    added = 0.5 * turn * jnp.minimum(1.0, safe_divide(in_plane, length))
    added = jnp.clip(added, -jnp.tan(MAX_BEND), jnp.tan(MAX_BEND))
    return jnp.where(rings.mask, b + added, 0.0)


@jitted_entry()
def mve_coordinates(V: Float[Array, "nv 3"], rings: Rings, w, b) -> Float[Array, "rows 3"]:
    """``δ_M`` of eq. (13): the displacement of ``v_i`` from its projection ``v'_i``.

    ``δ_M,i = Σ_j w_ij (||v'_i - v'_j|| b_ij + (v_j - v'_j)·n_i) n_i``.
    """
    normals = mve_normals(V, rings)
    vc, vn, _, _ = gather_ring(V, rings)
    n = normals[:, None, :]
    l = ring_centroids(V, rings)[:, None, :]
    in_plane = safe_norm(project_on_plane(vc[:, None, :] - vn, n))
    height = jnp.sum((vn - l) * n, axis=-1)
    return jnp.sum(w * (in_plane * b + height), axis=-1)[:, None] * normals


@jitted_entry(static_argnames=('freeze_normals',))
def mve_reconstruction(V: Float[Array, "nv 3"], rings: Rings, w, b, freeze_normals: bool = False):
    """``F(V; w, b)`` of eq. (14) at every ring centre.

    With ``freeze_normals=True`` the normals (and ``N_i``) are wrapped in
    ``jax.lax.stop_gradient``: the value is unchanged, and derivatives are those of
    Prop. 6.1, which treats ``n_i`` as a constant.
    """
    kernel = partial(ring_reconstruction, freeze_normals=freeze_normals)
    return jax.vmap(kernel)(V[rings.neighbors], V[rings.next], rings.mask, w, b)


@jitted_entry(static_argnames=('freeze_normals',))
def mve_residual(V: Float[Array, "nv 3"], rings: Rings, w, b, freeze_normals: bool = False):
    """``r_i(V) = v_i - F_i(V; w, b)`` (eq. 35) at every ring centre."""
    return V[rings.centers] - mve_reconstruction(V, rings, w, b, freeze_normals)
