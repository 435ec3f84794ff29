"""Per-vertex 3x3 blocks of the MVE residual Jacobian, ``∂r_i/∂v_j`` for ``j ∈ N(i)``.

``r_i = v_i - F_i(V)`` and ``F_i`` does not depend on ``v_i``, so ``∂r_i/∂v_i = I`` and the
only other non-zero blocks are those of the one-ring. Blocks are returned as an array
``(rows, D, 3, 3)`` aligned with ``rings.neighbors``: ``blocks[r, k] = ∂r_r/∂v_{nbr[r, k]}``
(padding slots hold zero blocks).

Three Jacobians, all legitimate Gauss-Newton models:

* ``"full"``: exact autodiff, including the derivative of the normal ``n_i`` of eq. (10);
* ``"frozen"``: autodiff with ``stop_gradient`` on ``n_i``; equals Prop. 6.1 (eq. 38);
* ``"block-diagonal"``: the frozen blocks with their off-diagonal (cross-coordinate) entries
  dropped (§6.3), which decouples the Gauss-Newton system into three ``n x n`` systems.

:func:`prop61_blocks` is the closed form of Prop. 6.1, written out independently of
autodiff so that the two can be checked against each other.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._config import jitted_entry, needs_x64
from ..descriptors._safe import safe_divide, safe_norm
from ..descriptors.mean_value import project_on_plane
from ..descriptors.mve import mve_normals, ring_reconstruction
from ..descriptors.rings import Rings

JACOBIANS = ("full", "frozen", "block-diagonal")
ASSEMBLIES = ("analytic", "autodiff")


def _local_jacobian(ring, next_slot, mask, w, b, freeze_normals):
    def F_local(positions):
        return ring_reconstruction(positions, positions[next_slot], mask, w, b, freeze_normals)

    # (3, D, 3) -> (D, 3, 3): block k is dF_i / dv_{nbr k}. Reverse mode: 3 outputs against 3D
    # inputs, so 3 cotangent passes instead of 3D tangent passes (3x faster than jacfwd here).
    return jnp.moveaxis(jax.jacrev(F_local)(ring), 1, 0)


@jitted_entry(static_argnames=('freeze_normals',))
def autodiff_blocks(
    V: Float[Array, "nv 3"], rings: Rings, w, b, freeze_normals: bool = False
) -> Float[Array, "rows D 3 3"]:
    """``∂r_i/∂v_j`` blocks by reverse-mode autodiff of the one-ring kernel, vmapped over rows."""
    local = jax.vmap(partial(_local_jacobian, freeze_normals=freeze_normals))
    dF = local(V[rings.neighbors], rings.next_slot, rings.mask, w, b)
    return -jnp.where(rings.mask[..., None, None], dF, 0.0)


def _frozen_parts(V, rings: Rings, w, b):
    normals = mve_normals(V, rings)
    vn = V[rings.neighbors]
    mean = jnp.einsum("rd,rdc->rc", w, vn)
    e = mean[:, None, :] - vn
    u = project_on_plane(e, normals[:, None, :])
    u_norm = safe_norm(u, keepdims=True)
    u_hat = safe_divide(u, u_norm)
    return normals, e, u_norm[..., 0], u_hat


def _prop61(w, b, normals, u_hat):
    s = jnp.einsum("rd,rdc->rc", w * b, u_hat)
    outer = normals[:, None, :, None] * (s[:, None, :] - b[..., None] * u_hat)[:, :, None, :]
    return w[..., None, None] * (jnp.eye(3, dtype=w.dtype) + outer)


@jitted_entry()
def prop61_blocks(V: Float[Array, "nv 3"], rings: Rings, w, b) -> Float[Array, "rows D 3 3"]:
    """Closed-form blocks of Prop. 6.1 (eq. 38), normals held constant.

    With ``a = Σ_k w_ik v_k``, ``u_j = N_i (a - v_j)`` (eq. 38's ``z - Q_1 v_j``), ``û_j`` its
    unit vector and ``s = Σ_k w_ik b_ik û_k``, eq. (38) collapses to

    ``∂r_i/∂v_j = -w_ij (I + n_i (s - b_ij û_j)ᵀ)``:

    the ``k = j`` term of (38) contributes ``w_ij b_ij (1 - w_ij) n_i û_jᵀ`` and the ``k ≠ j``
    terms ``-w_ij Σ_{k≠j} w_ik b_ik n_i û_kᵀ``.
    """
    normals, _, _, u_hat = _frozen_parts(V, rings, w, b)
    return -jnp.where(rings.mask[..., None, None], _prop61(w, b, normals, u_hat), 0.0)


def _cross_matrix(a):
    """``[a]_×`` with ``[a]_× x = a × x``, batched over leading axes."""
    z = jnp.zeros_like(a[..., 0])
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    return jnp.stack([
        jnp.stack([z, -az, ay], -1), jnp.stack([az, z, -ax], -1), jnp.stack([-ay, ax, z], -1)
    ], -2)


@jitted_entry()
def full_analytic_blocks(V: Float[Array, "nv 3"], rings: Rings, w, b) -> Float[Array, "rows D 3 3"]:
    """Closed form of the full Jacobian: Prop. 6.1 plus the derivative of the normal (10).

    ``F_i = a + S n`` with ``S = Σ_j w_ij b_ij ||u_j||``. The origin cancels from the cyclic
    sum in (10), so ``ñ = Σ_k (v_k - o) × (v_{k+1} - o)`` for any fixed ``o``, ``n = ñ/||ñ||`` and
    ``∂ñ/∂v_m = [v_{m-1} - v_{m+1}]_×``. With ``∂F/∂n = S I - n Σ_j w_ij b_ij (n·e_j) û_jᵀ``
    (``e_j = a - v_j``) the extra term of block ``m`` is
    ``(∂F/∂n) (I - n nᵀ)/||ñ|| [v_{m-1} - v_{m+1}]_×``.
    """
    normals, e, u_norm, u_hat = _frozen_parts(V, rings, w, b)
    frozen = _prop61(w, b, normals, u_hat)
    wb = jnp.where(rings.mask, w * b, 0.0)
    S = jnp.sum(wb * u_norm, axis=-1)
    height = jnp.sum(e * normals[:, None, :], axis=-1)
    dS_dn = -jnp.einsum("rd,rdc->rc", wb * height, u_hat)
    eye = jnp.eye(3, dtype=V.dtype)
    dF_dn = S[:, None, None] * eye + normals[:, :, None] * dS_dn[:, None, :]
    vn, vnext, vprev = V[rings.neighbors], V[rings.next], V[rings.prev]
    origin = vn[:, :1]
    n_raw = jnp.sum(jnp.where(rings.mask[..., None], jnp.cross(vn - origin, vnext - origin), 0.0), axis=1)
    projector = (eye - normals[:, :, None] * normals[:, None, :]) * safe_divide(1.0, safe_norm(n_raw))[:, None, None]
    dn = jnp.einsum("rij,rjk,rdkl->rdil", dF_dn, projector, _cross_matrix(vprev - vnext))
    return -jnp.where(rings.mask[..., None, None], frozen + dn, 0.0)


def block_diagonal(blocks: Float[Array, "rows D 3 3"]) -> Float[Array, "rows D 3 3"]:
    """Drop the cross-coordinate entries of every block (§6.3)."""
    return blocks * jnp.eye(3, dtype=blocks.dtype)


@needs_x64
def jacobian_blocks(V, rings: Rings, w, b, jacobian: str = "full", assembly: str = "analytic"):
    """Blocks of a Jacobian model (``"full"``, ``"frozen"``, ``"block-diagonal"``), assembled
    from closed forms (``assembly="analytic"``) or by autodiff (``"autodiff"``); both give the
    same blocks to round-off (tested)."""
    if jacobian not in JACOBIANS:
        raise ValueError(f"unknown Jacobian {jacobian!r}; use one of {JACOBIANS}")
    if assembly not in ASSEMBLIES:
        raise ValueError(f"unknown assembly {assembly!r}; use one of {ASSEMBLIES}")
    if jacobian == "full":
        if assembly == "analytic":
            return full_analytic_blocks(V, rings, w, b)
        return autodiff_blocks(V, rings, w, b, freeze_normals=False)
    frozen = prop61_blocks(V, rings, w, b) if assembly == "analytic" else autodiff_blocks(V, rings, w, b, True)
    return frozen if jacobian == "frozen" else block_diagonal(frozen)
