"""Preconditioned conjugate gradients in ``lax.while_loop`` (JAX tier, pytree-generic).

One loop serves the lineax solver of the optimistix path (:class:`NormalPCG`) and the
differentiable transfer's forward and adjoint solves.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def tree_dot(a, b):
    """``Σ aᵢ·bᵢ`` over all leaves of two pytrees of the same structure."""
    return sum(jnp.vdot(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def pcg(matvec, b, precondition, rtol, max_steps, min_steps=0, min_rtol=0.0):
    """Solve ``A x = b`` (``A`` SPD, given by ``matvec``) from ``x = 0``.

    Stops when ``||b - A x||₂ ≤ rtol ||b||₂`` or after ``max_steps`` iterations; ``precondition``
    applies an SPD approximation of ``A⁻¹``. With ``min_steps``, the first ``min_steps``
    iterations go on past ``rtol`` down to ``min_rtol`` (an inexact-Newton solve whose
    preconditioner is excellent gets an accurate step for the price of a truncated one).
    Returns ``(x, residual_norm, steps)``.
    """
    bnorm = jnp.sqrt(tree_dot(b, b))
    z = precondition(b)
    init = (jax.tree.map(jnp.zeros_like, b), b, z, tree_dot(b, z), jnp.asarray(0))

    def cond(c):
        _, r, _, _, k = c
        rnorm = jnp.sqrt(tree_dot(r, r))
        return ((rnorm > rtol * bnorm) | ((k < min_steps) & (rnorm > min_rtol * bnorm))) & (k < max_steps)

    def body(c):
        x, r, p, rz, k = c
        Ap = matvec(p)
        alpha = rz / tree_dot(p, Ap)
        x = jax.tree.map(lambda a, d: a + alpha * d, x, p)
        r = jax.tree.map(lambda a, d: a - alpha * d, r, Ap)
        z = precondition(r)
        rz_new = tree_dot(r, z)
        return x, r, jax.tree.map(lambda a, d: a + (rz_new / rz) * d, z, p), rz_new, k + 1

    x, r, _, _, k = jax.lax.while_loop(cond, body, init)
    return x, jnp.sqrt(tree_dot(r, r)), k
