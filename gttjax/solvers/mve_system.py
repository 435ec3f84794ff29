"""The GTT-MVE energy (26) of a Dirichlet problem as jittable functions of the unknowns.

``J(x) = ½ Σ_i ||r_i(V)||² + λ Σ_h ||x_h - t_h||² + ½ Σ_f q_f(V)²``, ``V = [x; X_fixed]``, where
``r_i = v_i - F_i(V; w, b)`` for every unknown vertex ``i`` (fixed vertices carry no residual),
``w, b`` are frozen from the source texture, and ``h`` runs over the handles. Stacked, it is
``½||[r; sqrt(2λ)(S x - t); q]||²`` (the SPEC's convention; without ``q`` it equals the
paper's (36)).

``q`` is an optional fold barrier (:class:`FoldBarrier`, not in the paper): one residual per
texture face, zero while the face's signed area along a reference normal (the base's, at
the face's place) keeps at least ``threshold`` of its area in the source, and growing to
infinity as the face turns edge-on: a Gauss-Newton run with Armijo backtracking that starts
from an unfolded surface can then never fold a face. With ``weight = 0`` (the default of
problems that do not ask for it) ``q = 0`` and the energy is the paper's.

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
from ..jacobians.operator import BlockSparseJacobian, FaceJacobian


class FoldBarrier(eqx.Module):
    """Per-face data of the fold barrier (padded; ``mask`` marks the real, guarded faces).

    ``d_f = ((v_1 - v_0) × (v_2 - v_0)) · n_f / a_f``: the face's area projected on its
    reference normal ``n_f`` over a reference ``a_f`` (``1 / inv_area``): by default the same
    in the source, projected on the source's own up direction, so ``d_f = 1`` for a height map
    laid flat; the pipeline passes the face's area laid flat on the patch. The residual is
    ``q_f = weight (threshold / d_f - 1)`` for ``0 < d_f < threshold``, ``0`` above, and a
    face with ``d_f <= 0`` makes the energy infinite. Faces marked ``soft`` (those already
    folded where the solve starts) get the finite penalty ``q_f = weight (1 - d_f / threshold)``
    below the threshold instead, which has the barrier's slope there and pulls them back
    without making the start infeasible.
    """

    faces: Int[Array, "nf 3"]
    normals: Float[Array, "nf 3"]
    inv_area: Float[Array, " nf"]
    mask: Bool[Array, " nf"]
    soft: Bool[Array, " nf"]
    weight: Float[Array, ""]
    threshold: Float[Array, ""]


def no_barrier(dtype=jnp.float64) -> FoldBarrier:
    """A barrier that guards no face (the paper's energy)."""
    z = jnp.zeros((16, 3), dtype)
    return FoldBarrier(jnp.zeros((16, 3), int), z, jnp.ones(16, dtype), jnp.zeros(16, bool), jnp.zeros(16, bool),
                       jnp.asarray(0.0, dtype), jnp.asarray(0.1, dtype))


def fold_measure(V, barrier: FoldBarrier):
    """``d_f`` of every (padded) face at full local vertices ``V``."""
    P = V[barrier.faces]
    n = jnp.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0])
    return jnp.sum(n * barrier.normals, axis=-1) * barrier.inv_area


# fold_measure as one compiled program for callers outside a trace (op by op, each of its dozen
# operations is a program of its own, compiled for every new shape).
fold_measure_jit = jax.jit(fold_measure)


def _barrier_parts(V, barrier: FoldBarrier):
    def on():
        d = fold_measure(V, barrier)
        hard = barrier.mask & ~barrier.soft
        active = hard & (d < barrier.threshold) & (d > 0)
        safe = jnp.where(active, d, barrier.threshold)
        q = barrier.weight * (barrier.threshold / safe - 1.0)
        penalty = barrier.weight * (1.0 - d / barrier.threshold)
        q = jnp.where(barrier.mask & barrier.soft & (d < barrier.threshold), penalty, q)
        return q, jnp.any(hard & (d <= 0))

    def off():
        return jnp.zeros(barrier.faces.shape[0], V.dtype), jnp.array(False)

    # A weight-0 barrier (a problem without a guard, which keeps a guarded one's shapes so the
    # two share compiled programs) costs nothing per evaluation: q = 0, nothing folds. The
    # branch is taken at run time; its JVP and transpose are conds too (so inside CG as well).
    return jax.lax.cond(barrier.weight > 0, on, off)


def barrier_residual(V, barrier: FoldBarrier):
    """``q`` (zero on unguarded, padding and folded faces: :func:`energy_terms` is infinite there)."""
    return _barrier_parts(V, barrier)[0]


class BarrierModel(eqx.Module):
    """What a Gauss-Newton step's model of the fold barrier leaves out, per face.

    ``B = Σ_f φ_f(d_f)`` with ``φ_f = ½ q_f²``. Gauss-Newton linearises ``q_f``: its model of
    ``φ_f`` has the curvature ``(q_f')²`` along ``∇d_f``, which on the barrier
    ``q = w (t/d - 1)`` is a third of ``φ''`` as ``d → 0``, and zero on a face above the
    threshold however close a step would take it to folding. ``missing = q q''`` is the rest of
    ``φ''`` (``φ'' = q'² + q q''``; the curvature of ``d`` itself stays out, so the model stays
    convex): :class:`~gttjax.solvers.gauss_newton.InexactNewtonDescent` adds it, and extra
    curvature on faces its step would fold, as ``∇dᵀ diag(·) ∇d`` to the Gauss-Newton matrix of
    a step that has to be more careful (the gradient, Armijo's slope and the tests do not
    change).
    """

    d: Float[Array, " nf"]  # fold measure per face
    grad_d: FaceJacobian  # ∂d_f / ∂ corners
    missing: Float[Array, " nf"]  # q q'' (0 on unguarded, soft and inactive faces)
    hard: Bool[Array, " nf"]  # guarded by the barrier itself (not a soft face)


def barrier_model(V, barrier: FoldBarrier) -> BarrierModel:
    """:class:`BarrierModel` of ``barrier`` at ``V`` (every term zero when its weight is 0)."""
    def one(P, n, inv_area):
        return jnp.dot(jnp.cross(P[1] - P[0], P[2] - P[0]), n) * inv_area

    d = fold_measure(V, barrier)  # the barrier's own d (its gradient, per face, from ``one``)
    grads = jax.vmap(jax.grad(one))(V[barrier.faces], barrier.normals, barrier.inv_area)
    w, t = barrier.weight, barrier.threshold
    hard = barrier.mask & ~barrier.soft & (w > 0)
    on = hard & (d < t) & (d > 0)
    safe = jnp.where(on, d, t)
    # q = w (t/d - 1), q'' = 2 w t / d³ (soft faces' penalty is linear in d: nothing missing).
    missing = jnp.where(on, w * (t / safe - 1.0) * 2.0 * w * t / safe**3, 0.0)
    return BarrierModel(d, FaceJacobian(grads, barrier.faces), missing, hard)


def barrier_curvature(d, barrier: FoldBarrier):
    """``φ''(d)`` of a hard face's barrier term at fold measure ``d`` (``0 < d < threshold``)."""
    w, t = barrier.weight, barrier.threshold
    return (w * t / d**2) ** 2 + w * (t / d - 1.0) * 2.0 * w * t / d**3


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
    barrier: FoldBarrier
    # Handles by row: slot ``k`` is unknown row ``k`` (``m`` = rows; ``handle_rows`` is
    # ``arange``, ``handle_mask`` marks the handles): the handle term is then elementwise, no
    # gather or scatter, and its shapes do not depend on how many handles there are.
    handles_by_row: bool = eqx.field(default=False, static=True)


def full_vertices(x, system: MVESystem):
    return jnp.concatenate([x, system.fixed])


def _at_handles(a, system: MVESystem):
    """The rows of ``a`` (unknown rows) at the handle slots."""
    return a if system.handles_by_row else a[system.handle_rows]


def _from_handles(v, system: MVESystem, rows: int):
    """The handle slots' values ``v`` summed into unknown rows (the transpose of :func:`_at_handles`)."""
    if system.handles_by_row:
        return v
    return jnp.zeros((rows,) + v.shape[1:], v.dtype).at[system.handle_rows].add(v)


def handle_tangent(dx, system: MVESystem):
    """``sqrt(2λ) S dx``: the handle rows' part of the stacked residual's JVP (padding handles 0)."""
    return jnp.sqrt(2.0 * system.lam) * jnp.where(system.handle_mask[:, None], _at_handles(dx, system), 0.0)


def _residuals_and_folded(x, system: MVESystem):
    V = full_vertices(x, system)
    r = mve_residual(V, system.rings, system.w, system.b)
    r = jnp.where(system.rings.row_mask[:, None], r, x)
    c = jnp.where(system.handle_mask[:, None], _at_handles(x, system) - system.handle_targets, 0.0)
    q, folded = _barrier_parts(V, system.barrier)
    return (r, jnp.sqrt(2.0 * system.lam) * c, q), folded


def _energies(r, c, q, folded):
    return 0.5 * jnp.sum(r * r), 0.5 * jnp.sum(c * c), jnp.where(folded, jnp.inf, 0.5 * jnp.sum(q * q))


def residuals(x: Float[Array, "rows 3"], system: MVESystem):
    """The stacked residual ``(r, sqrt(2λ)(S x - t), q)`` as three arrays."""
    return _residuals_and_folded(x, system)[0]


def search_residuals(x: Float[Array, "rows 3"], system: MVESystem):
    """:func:`residuals` with ``q`` infinite when a guarded face is folded, as the energy is:
    what a solver that sees only residuals (optimistix's Gauss-Newton and Levenberg-Marquardt)
    must get, or its search would step through the barrier (``q`` is zero on a folded face)."""
    (r, c, q), folded = _residuals_and_folded(x, system)
    return r, c, jnp.where(folded, jnp.inf, q)


def energy_terms(x, system: MVESystem):
    """``(R(V), λ g(V), B(V))``: ``½||r||²``, ``λ Σ_h ||x_h - t_h||²`` and the barrier's
    ``½||q||²`` (infinite when a guarded face is folded)."""
    (r, c, q), folded = _residuals_and_folded(x, system)
    return _energies(r, c, q, folded)


def constraint_diagonal(x, system: MVESystem):
    """``2λ diag(SᵀS)`` per unknown row."""
    ones = jnp.where(system.handle_mask, 2.0 * system.lam, 0.0).astype(x.dtype)
    return _from_handles(ones, system, x.shape[0])


class Linearization(eqx.Module):
    """A Gauss-Newton model at one iterate: the ring Jacobian ``J`` (with its transposed
    blocks), the barrier's face Jacobian ``J_q`` and the handle term's diagonal ``2λ SᵀS``."""

    J: BlockSparseJacobian
    Jt: Float[Array, "rows D 3 3"]
    Jq: FaceJacobian
    cdiag: Float[Array, " rows"]

    def matvec(self, p):
        """``(JᵀJ + J_qᵀJ_q + 2λ SᵀS) p``."""
        return self.J.rmv(self.J.mv(p), self.Jt) + self.Jq.rmv(self.Jq.mv(p), p.shape[0]) + self.cdiag[:, None] * p


def _barrier_jacobian(V, barrier: FoldBarrier) -> FaceJacobian:
    """``∂q_f/∂v`` of each face's corners, by autodiff of the one-face function (zero where
    the barrier is inactive)."""
    def one(P, n, inv_area, mask, soft):
        sub = FoldBarrier(jnp.arange(3)[None], n[None], inv_area[None], mask[None], soft[None], barrier.weight,
                          barrier.threshold)
        return barrier_residual(P, sub)[0]

    grads = jax.vmap(jax.grad(one))(V[barrier.faces], barrier.normals, barrier.inv_area, barrier.mask,
                                    barrier.soft)
    return FaceJacobian(grads, barrier.faces)


def linearize(x, system: MVESystem, jacobian: str, assembly: str = "analytic"):
    """The Gauss-Newton model (:class:`Linearization`), the exact gradient of ``J`` and
    ``(R, λg, B)``.

    The gradient is always the true ``∇J``: with the ``"full"`` Jacobian it is ``Jᵀr`` (plus
    the handle term); the frozen and block-diagonal models are not the derivative of ``r``,
    so there it comes from a reverse-mode pass instead, which keeps Armijo's test and the
    descent check honest.
    """
    V = full_vertices(x, system)
    blocks = jacobian_blocks(V, system.rings, system.w, system.b, jacobian, assembly)
    J = BlockSparseJacobian.from_blocks(blocks, system.rings, system.reverse_slot, system.rings.row_mask)
    Jt = J.transpose_blocks()
    Jq = _barrier_jacobian(V, system.barrier)
    (r, c, q), folded = _residuals_and_folded(x, system)
    if jacobian == "full":
        grad_c = _from_handles(jnp.sqrt(2.0 * system.lam) * c, system, x.shape[0])
        grad = J.rmv(r, Jt) + grad_c + Jq.rmv(q, x.shape[0])
    else:
        _, pullback = jax.vjp(lambda y: residuals(y, system), x)
        (grad,) = pullback((r, c, q))
    lin = Linearization(J, Jt, Jq, constraint_diagonal(x, system))
    return lin, grad, _energies(r, c, q, folded)


residuals_jit = jax.jit(residuals)
linearize_jit = jax.jit(linearize, static_argnames=("jacobian", "assembly"))
