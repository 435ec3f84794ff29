"""The GTT-MVE energy (26) of a Dirichlet problem as jittable functions of the unknowns.

``J(x) = ½ Σ_i ||r_i(V)||² + λ Σ_h ||x_h - t_h||²``, ``V = [x; X_fixed]``, where
``r_i = v_i - F_i(V; w, b)`` for every unknown vertex ``i`` (fixed vertices carry no residual),
``w, b`` are frozen from the source texture, and ``h`` runs over the handles. Stacked, it is
``½||[r; sqrt(2λ)(S x - t)]||²`` (the SPEC's convention; it equals the paper's (36)).

Rows of ``x`` past the real unknowns are padding: their residual is ``x`` itself, so they
stay 0 and the Jacobian is the identity there.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from ..descriptors.mve import mve_residual
from ..descriptors.rings import Rings
from ..jacobians.blocks import jacobian_blocks
from ..jacobians.operator import BlockSparseJacobian


class MVESystem(eqx.Module):
    """Everything the MVE energy needs besides the unknowns (a pytree of arrays)."""

    rings: Rings
    reverse_slot: Int[Array, "rows D"]
    w: Float[Array, "rows D"]
    b: Float[Array, "rows D"]
    fixed: Float[Array, "nf 3"]
    handle_rows: Int[Array, " m"]
    handle_targets: Float[Array, "m 3"]
    handle_mask: Bool[Array, " m"]
    lam: Float[Array, ""]


def full_vertices(x, system: MVESystem):
    return jnp.concatenate([x, system.fixed])


def residuals(x: Float[Array, "rows 3"], system: MVESystem):
    """The stacked residual ``(r, sqrt(2λ)(S x - t))`` as a pair of arrays."""
    r = mve_residual(full_vertices(x, system), system.rings, system.w, system.b)
    r = jnp.where(system.rings.row_mask[:, None], r, x)
    c = jnp.where(system.handle_mask[:, None], x[system.handle_rows] - system.handle_targets, 0.0)
    return r, jnp.sqrt(2.0 * system.lam) * c


def energy_terms(x, system: MVESystem):
    """``(R(V), λ g(V))``: ``½||r||²`` and ``λ Σ_h ||x_h - t_h||²``."""
    r, c = residuals(x, system)
    return 0.5 * jnp.sum(r * r), 0.5 * jnp.sum(c * c)


def constraint_diagonal(x, system: MVESystem):
    """``2λ diag(SᵀS)`` per unknown row."""
    ones = jnp.where(system.handle_mask, 2.0 * system.lam, 0.0)
    return jnp.zeros(x.shape[0], x.dtype).at[system.handle_rows].add(ones)


def linearize(x, system: MVESystem, jacobian: str, assembly: str = "analytic"):
    """Jacobian model, its transposed blocks, the exact gradient of ``J``, and ``(R, λg)``.

    The gradient is always the true ``∇J``: with the ``"full"`` Jacobian it is ``Jᵀr`` (plus
    the handle term); the frozen and block-diagonal models are not the derivative of ``r``,
    so there it comes from a reverse-mode pass instead, which keeps Armijo's test and the
    descent check honest.
    """
    V = full_vertices(x, system)
    blocks = jacobian_blocks(V, system.rings, system.w, system.b, jacobian, assembly)
    J = BlockSparseJacobian.from_blocks(blocks, system.rings, system.reverse_slot, system.rings.row_mask)
    Jt = J.transpose_blocks()
    if jacobian == "full":
        r, c = residuals(x, system)
        grad_c = jnp.zeros_like(x).at[system.handle_rows].add(jnp.sqrt(2.0 * system.lam) * c)
        grad = J.rmv(r, Jt) + grad_c
    else:
        (r, c), pullback = jax.vjp(lambda y: residuals(y, system), x)
        (grad,) = pullback((r, c))
    return J, Jt, grad, 0.5 * jnp.sum(r * r), 0.5 * jnp.sum(c * c)


def normal_matvec(J: BlockSparseJacobian, Jt, constraint_diag, p):
    """``(JᵀJ + 2λ SᵀS) p``: the Gauss-Newton matrix (GN) applied to ``p``."""
    return J.rmv(J.mv(p), Jt) + constraint_diag[:, None] * p


def axpy_energy(x, p, alpha, system: MVESystem):
    """``(R, λg)`` at ``x + α p`` (one compiled call per line-search trial)."""
    return energy_terms(x + alpha * p, system)


residuals_jit = jax.jit(residuals)
energy_terms_jit = jax.jit(energy_terms)
constraint_diagonal_jit = jax.jit(constraint_diagonal)
linearize_jit = jax.jit(linearize, static_argnames=("jacobian", "assembly"))
normal_matvec_jit = jax.jit(normal_matvec)
axpy_energy_jit = jax.jit(axpy_energy)
