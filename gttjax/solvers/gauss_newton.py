"""The one Gauss-Newton of gttjax, built from optimistix parts, and ``LevenbergMarquardt``.

Every MVE solve goes through here: the pipeline and :func:`gttjax.models.solve_mve`
(:func:`solve`, solvers ``"gn"``, ``"gn-direct"`` and ``"optimistix-lm"``), the benchmarks,
and :func:`gttjax.differentiable.transfer_solve` (which runs :class:`ArmijoGaussNewton` in
``optimistix.least_squares``). The parts:

* :class:`ArmijoGaussNewton` — an ``optimistix.AbstractGaussNewton`` with
  ``optimistix.BacktrackingArmijo`` (``optimistix.GaussNewton`` takes unit steps: with the
  fold guard's barrier that steps straight through it);
* :class:`InexactNewtonDescent` — ``optimistix.NewtonDescent`` whose linear solves follow an
  inexact-Newton forcing term, whose preconditioner is refreshed when it is poor, and which
  holds the stopping tests (below);
* :class:`NormalPCG` — a lineax solver: preconditioned CG on ``AᵀA`` (never formed), the
  preconditioner a host sparse factor reached through a host call by a token
  (:mod:`gttjax.solvers.preconditioner`: no shared slot, so concurrent solves keep their own
  factors); :class:`SymmetricPCG` — the same for the implicit derivative's Hessian solves;
* the residual wrapped in ``jax.custom_jvp`` whose JVP is the block-sparse one-ring product
  (:func:`residual_with_block_jvp`), so optimistix's linearisation never traces the
  descriptor kernels twice and never builds a dense Jacobian.

Each step solves ``(JᵀJ + 2λ SᵀS) p = -∇J`` (the paper's (GN)) by CG, preconditioned at
first by the fixed factor of ``(I - W)ᵀ(I - W) + 2λ SᵀS`` (``W`` the MVE weights of the
source: the Gauss-Newton matrix of a flat texture) — excellent for smooth textures, poor for
rough ones. When a solve needs more than ``refresh_after`` CG iterations, the next one first
factors the Gauss-Newton matrix at the current iterate (3n x 3n, coordinates coupled, with
the fold barrier's rows) and keeps that factor until a solve again needs many (a factor that
would not fit in memory is refused, and CG goes on with the one it has). CG's relative
tolerance is the forcing term ``η_k = min(η_max, sqrt(||g_k|| / ||g_0||))``. ``"gn-direct"``
factors the Gauss-Newton matrix at every step: the exact reference.

Armijo (42) is used in its standard form ``J(x + αp) ≤ J(x) + β α ∇J·p`` (the paper's
printed inequality has its sign flipped: read literally it accepts any step), ``β = 1e-4``,
halving ``α``; 30 halvings without a decrease end the solve (``line_search``).

Stopping. Rule (43) as printed, ``||x_k - x_{k-1}|| / ||x_k|| < tol``, depends on where the
mesh sits in space (moving it by 100 units stops it early). Here the step is measured
against the size of the problem, ``ℓ`` = the RMS distance of the initial unknowns from
their centroid, so a rigid motion never changes the result. :func:`solve` stops when

* the RMS Gauss-Newton step ``||p|| / sqrt(n) < tol · ℓ`` ("step"; the full step, not the
  accepted ``α p``, which the line search may have cut short far from a minimiser) while the
  energy fell by less than ``sqrt(tol)`` relative in that step (a short step while the
  energy still falls fast — Gauss-Newton on the fold barrier — is not a minimiser), or
* the relative energy decrease ``(J_{k-1} - J_k) / J_k < tol`` ("energy"), or
* the gradient ``||∇J|| < tol² · ||∇J_0||`` ("gradient"), or ``J`` at round-off level
  ("exact": ``J ≤ ½ m (1000 ε X)²`` for ``m`` residual rows, ``ε`` the machine epsilon and
  ``X`` the largest coordinate, or ``ℓ`` if larger: a texture that is its own minimiser,
  a flat one on a plane say, starts there, and without it every test would read round-off),

but the first two only count after a step whose linear solve was accurate (CG reached
``confirm_rtol``): a short step from a truncated inner solve says nothing about the
minimiser. When one of them is met after an inexact step, the next steps are solved to
``accurate_rtol`` (CG, or a fresh factor if CG cannot get there) and the test is made again;
once CG could not get there with the factor it had, every later accurate solve factors first
(on the fold barrier the Gauss-Newton matrix moves too much from step to step for an older
factor, and each failed CG run cost more than the factorisation). An accurate solve factors
first at once where CG would fail it at the rate of the last solve with the factor in use
(``log(rel) / iterations``; more than ``PREDICTED_FAILURE`` x its budget of ``2
refresh_after`` iterations needed): on a rough texture the flat-texture factor's first
accurate solve otherwise spends its whole budget and then factors anyway (Spot with 200²
gravel, ``benchmarks/pipeline.py``). Where no accurate solve can confirm a test (CG's budget and
a fresh factor fall short of ``confirm_rtol``: a poor preconditioner, or round-off at the
minimiser), a test met at ``UNCONFIRMED_POINTS`` points in a row ends the solve
"unconfirmed", not converged, instead of factoring at every point until ``max_iterations``.
On the fold guard's barrier the line search often cuts a step far short (a few faces that the
Gauss-Newton model sees no barrier on, above its threshold, would fold at the full step), and
a step cut to 1/128 lowers the energy so little that the energy test would stop on it well
above the minimiser (``benchmarks/stopping.py``). So on a guarded problem a test met right
after a step cut below ``CUT`` does not count, and the next step is a careful one: its
Gauss-Newton matrix gets the barrier's whole curvature along each face's fold measure
(:class:`~gttjax.solvers.mve_system.BarrierModel`: ``φ''``, not only ``q'²``), and when its
full step would still take a guarded face below half its distance to folding, it is solved
again (up to ``BARRIER_ROUNDS`` times) with those faces stiffened by the barrier's curvature
where they should stop. A test met after a careful step counts unless the line search cut that
step below ``CUT`` too: then the next step is careful again, up to ``CAREFUL_RUN`` (3) careful
steps in a row, after which a test met counts, cut or not. The gradient, and
so the minimiser, stay those of the energy; only the step's model is stiffer. The history's
``careful`` and ``stiffened_faces`` say which moves were careful and how many faces they
stiffened.
A non-finite energy is a failure ("non_finite"), never a convergence. With a model Jacobian
(``jacobian="frozen"`` or ``"block-diagonal"``) the steps' fixed point is not the minimiser:
a step or energy stop there also needs the decrease an exact Gauss-Newton step would still
bring, ``½ ∇Jᵀ M⁻¹ ∇J`` (``M`` the preconditioner), to be under ``tol · J``, or the solve
ends "stalled", not converged (it stopped short of the minimum; ``benchmarks/jacobian.py``).

The solve runs optimistix's ``init`` / ``step`` / ``terminate`` in a Python loop around one
compiled step (one compilation per size bucket), which is what lets it report the energy
history and progress per iteration.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx
import scipy.sparse as sp

from .._arrays import device_array
from .._memory import available_memory
from ..errors import FactorizationError
from ..geometry.topology import column_colouring
from ..jacobians.blocks import jacobian_blocks
from ..jacobians.operator import BlockSparseJacobian, FaceJacobian
from . import mve_system as mv
from . import host_call, preconditioner
from ._compile import CompileTimer
from .cg import pcg, tree_dot
from .cholesky import SparseCholesky
from .result import SolveResult

SOLVERS = ("gn", "gn-direct", "optimistix-lm")


def rms_radius(X) -> float:
    """RMS distance of points from their centroid: a length scale of a problem that a rigid
    motion does not change (1 for an empty or degenerate set, so it can divide)."""
    X = np.asarray(X, dtype=np.float64)
    if X.shape[0] == 0:
        return 1.0
    r = float(np.sqrt(np.mean(np.sum((X - X.mean(axis=0)) ** 2, axis=1))))
    return r if r > 0 else 1.0


def gauss_newton_matrix(lin: mv.Linearization, n_unknown: int) -> sp.csc_matrix:
    """``JᵀJ + J_qᵀJ_q + 2λ SᵀS`` as a sparse ``3n x 3n`` matrix (coordinate-major unknowns)."""
    Js = lin.J.to_scipy(n_unknown)
    Jq = lin.Jq.to_scipy(n_unknown)
    d = np.tile(np.asarray(lin.cdiag)[:n_unknown], 3)
    return (Js.T @ Js + Jq.T @ Jq + sp.diags(d)).tocsc()


# ---------------------------------------------------------------- linear solvers
def _token_pcg(matvec, b, token, rtol, max_steps, truncated_ok=False, min_steps=0, min_rtol=0.0):
    """Preconditioned CG (the factor named by ``token``) as a lineax solver's ``compute`` result:
    ``successful`` when ``||b - A x||₂ <= rtol ||b||₂`` (or, with ``truncated_ok``, whenever the
    residual is finite), ``max_steps_reached`` otherwise. Stats: ``num_steps`` and the relative
    ``residual`` reached."""
    x, rnorm, k = pcg(matvec, b, lambda r: preconditioner.apply(token, r), rtol, max_steps, min_steps, min_rtol)
    bnorm = jnp.sqrt(tree_dot(b, b))
    rel = jnp.where(bnorm > 0, rnorm / jnp.where(bnorm > 0, bnorm, 1.0), 0.0)
    ok = (rnorm <= rtol * bnorm) | (rnorm == 0)
    if truncated_ok:
        ok = ok | jnp.isfinite(rnorm)
    return x, lx.RESULTS.where(ok, lx.RESULTS.successful, lx.RESULTS.max_steps_reached), {"num_steps": k,
                                                                                          "residual": rel}


class NormalPCG(lx.AbstractLinearSolver):
    """Preconditioned CG on the normal equations ``AᵀA x = Aᵀb`` of a tall operator.

    Stops when ``||AᵀA x - Aᵀb||₂ ≤ rtol ||Aᵀb||₂`` or after ``max_steps``. The
    preconditioner is the host factor named by ``token`` (:mod:`gttjax.solvers.preconditioner`):
    an array, so one compilation serves every problem of a size bucket and concurrent solves
    keep their own factors.

    As the linear solver of a Gauss-Newton descent this is an inexact-Newton inner solve: with
    ``truncated_ok=True`` a solve that runs out of ``max_steps`` still returns its iterate as
    successful (any CG iterate from 0 is a descent direction of ``½||A x - b||²``; the line
    search and the outer stopping test judge the step). With ``truncated_ok=False`` it reports
    ``max_steps_reached``. With ``min_steps``, the first ``min_steps`` iterations go on past
    ``rtol`` down to ``min_rtol`` (:func:`~gttjax.solvers.cg.pcg`).
    """

    rtol: float
    max_steps: int
    token: Any
    truncated_ok: bool = False
    min_steps: int = 0
    min_rtol: float = 0.0
    extra: Any = None  # (FaceJacobian G, weights e, on): AᵀA + Gᵀ diag(e) G where on (InexactNewtonDescent)

    def init(self, operator, options):
        lin = lx.linearise(operator)
        return lin, lin.transpose()

    def compute(self, state, vector, options):
        lin, lin_t = state
        b = lin_t.mv(vector)

        def matvec(v):
            out = lin_t.mv(lin.mv(v))
            if self.extra is None:
                return out
            G, e, on = self.extra
            return jax.lax.cond(on, lambda: out + G.rmv(e * G.mv(v), v.shape[0]), lambda: out)

        return _token_pcg(matvec, b, self.token, self.rtol, self.max_steps, self.truncated_ok,
                          self.min_steps, self.min_rtol)

    def transpose(self, state, options):
        raise NotImplementedError("NormalPCG does not support differentiating through the linear solve")

    def conj(self, state, options):
        raise NotImplementedError("NormalPCG does not support complex operators")

    def assume_full_rank(self):
        return True


class SymmetricPCG(lx.AbstractLinearSolver):
    """Preconditioned CG on a symmetric positive definite operator, e.g. the Hessian of a
    least-squares energy at its minimiser: the linear solver of ``optimistix.ImplicitAdjoint``
    for the implicit function theorem's solves (forward and reverse mode).

    The operator is taken to be symmetric whatever its tags (optimistix's least-squares tags
    also reach the residual's Jacobian, which is not square, so they cannot say it), so the
    transposed solve is the same solve. Not converged to ``rtol`` (2-norm, relative) within
    ``max_steps``: ``max_steps_reached``, which ``lineax.linear_solve`` raises as an error — a
    derivative from an unconverged solve is never returned silently.
    """

    rtol: float
    max_steps: int
    token: Any

    def init(self, operator, options):
        return lx.linearise(operator)

    def compute(self, state, vector, options):
        return _token_pcg(state.mv, vector, self.token, self.rtol, self.max_steps)

    def transpose(self, state, options):
        return state, options

    def conj(self, state, options):
        raise NotImplementedError("SymmetricPCG does not support complex operators")

    def assume_full_rank(self):
        return True


def _block_jvp(residuals, x, system, dx, jacobian, assembly):
    """``residuals(x, system)`` and its tangent in ``x``, ``(J dx, S dx, J_q dx)``, with the
    one-ring Jacobian ``J`` as the block-sparse product of ``jacobian``'s blocks."""
    V = mv.full_vertices(x, system)
    blocks = jacobian_blocks(V, system.rings, system.w, system.b, jacobian, assembly)
    J = BlockSparseJacobian.from_blocks(blocks, system.rings, system.reverse_slot, system.rings.row_mask)
    out = residuals(x, system)
    dc = mv.handle_tangent(dx, system)
    dq = jax.jvp(lambda y: mv.barrier_residual(mv.full_vertices(y, system), system.barrier), (x,), (dx,))[1]
    return out, (J.mv(dx), dc, dq)


@functools.lru_cache(maxsize=None)
def residual_with_block_jvp(jacobian: str, assembly: str):
    """The stacked MVE residual ``(r, c, q)`` whose JVP is the block-sparse Jacobian model.

    One function object per Jacobian model (cached), so compiled steps are reused. The
    tangent of ``system`` is ignored: this residual is for solving, not for differentiating
    the solution with respect to the problem data.
    """

    @jax.custom_jvp
    def residual(x, system):
        return mv.search_residuals(x, system)

    @residual.defjvp
    def _jvp(primals, tangents):
        x, system = primals
        return _block_jvp(mv.search_residuals, x, system, tangents[0], jacobian, assembly)

    def with_aux(x, system):
        return residual(x, system), None

    return with_aux


@functools.lru_cache(maxsize=None)
def differentiable_residual(jacobian: str = "full", assembly: str = "analytic"):
    """The stacked MVE residual ``(r, c, q)`` of :func:`mve_system.residuals` whose JVP in ``x``
    is the block-sparse one-ring product (as :func:`residual_with_block_jvp`'s), and whose JVP
    in ``system`` (the problem data: weights, heights, boundary, targets, λ) is autodiff's.

    For :func:`gttjax.differentiable.transfer_solve`: its CG's products ``J v`` and ``Jᵀu`` are
    the blocks' (assembled once per linearisation) instead of the linearised descriptor
    kernels, and a derivative through it in the data is exact too (``transfer_solve``'s
    implicit derivative differentiates the plain residual instead, which is cheaper at second
    order: ``differentiable._PlainAdjoint``). A tangent that is zero (the data's, while
    solving) costs nothing (symbolic zeros).
    """

    @jax.custom_jvp
    def residual(x, system):
        return mv.residuals(x, system)

    def _jvp(primals, tangents):
        x, system = primals
        dx, dsystem = tangents
        zero = jax.custom_derivatives.SymbolicZero
        parts = []
        if isinstance(dx, zero):
            out = mv.residuals(x, system)
        else:
            out, by_x = _block_jvp(mv.residuals, x, system, dx, jacobian, assembly)
            parts.append(by_x)
        leaves, tree = jax.tree.flatten(dsystem, is_leaf=lambda t: isinstance(t, zero))
        if not all(isinstance(t, zero) for t in leaves):
            real = [not isinstance(t, zero) for t in leaves]
            primal = jax.tree.leaves(system)

            def of_data(*changed):
                it = iter(changed)
                return mv.residuals(x, jax.tree.unflatten(tree, [next(it) if r else p
                                                                for p, r in zip(primal, real)]))

            parts.append(jax.jvp(of_data, tuple(p for p, r in zip(primal, real) if r),
                                 tuple(t for t, r in zip(leaves, real) if r))[1])
        if not parts:
            return out, jax.tree.map(jnp.zeros_like, out)
        return out, jax.tree.map(lambda *t: sum(t), *parts)

    residual.defjvp(_jvp, symbolic_zeros=True)

    def with_aux(x, system):
        return residual(x, system), None

    return with_aux


def _energy_terms(residual):
    """``(R, λ g, B)`` of the solver's stacked residual :func:`mve_system.search_residuals`
    (its ``q`` is already infinite on a folded guarded face, so ``B`` is too)."""
    return mv._energies(*residual, folded=jnp.array(False))


@eqx.filter_jit
def _init(fn, solver, y, system):
    """The solver's state at ``y`` and the energy terms there."""
    f_struct, aux_struct = jax.eval_shape(fn, y, system)
    state = solver.init(fn, y, system, {}, f_struct, aux_struct, frozenset())
    return state, _energy_terms(fn(y, system)[0])


@eqx.filter_jit
def _step(fn, solver, y, system, state):
    """One optimistix step; also the energy terms of the last accepted point (its residual is
    in the state already: the history costs no second evaluation)."""
    y, state, _ = solver.step(fn, y, system, {}, state, frozenset())
    done, result = solver.terminate(fn, y, system, {}, state, frozenset())
    return y, state, done, result, _energy_terms(state.f_info.residual)


def _quiet(**kwargs) -> None:
    return None


# ---------------------------------------------------------------- preconditioner refresh
# Peak memory of factoring the 3n x 3n Gauss-Newton matrix, per non-zero of the matrix: 134-153
# bytes with SuperLU and 108-115 with CHOLMOD at 66k-118k rows (gravel 150²-200², fresh
# processes), and far more beyond (SuperLU at 274k rows, the 400² disk: over 14 GB for a matrix
# of about 19M non-zeros, the run stopped there). The estimate is REFRESH_BYTES_PER_NONZERO per
# non-zero, times (rows / REFRESH_ROWS)² above REFRESH_ROWS rows (deliberately pessimistic); a
# refresh that would need more than REFRESH_MEMORY_SHARE of the available memory is not made:
# the solve goes on with the factor it has (more CG iterations, no out-of-memory kill).
REFRESH_BYTES_PER_NONZERO = 200
REFRESH_ROWS = 100_000
REFRESH_MEMORY_SHARE = 0.5
# The precision a refresh of "gn" factors in (GaussNewtonModel.precision; "gn-direct", the exact
# reference, factors in double). Single (SuperLU in float32; CHOLMOD stays double), measured end
# to end with SuperLU by benchmarks/factorization.py (2 cores, quarter-cylinder gravel, warm):
# 6.87 s against 7.45 s at 150², 15.7 s against 20.3 s at 200² (latest run: 6.74 s against
# 7.49 s, 9.83 s against 13.6 s), same iterations, CG counts and energy. Factored alone at that
# problem's linearized start, not where the refresh happens, float32 was slower in an earlier
# run (4.44 s against 3.23 s at 150², 19.1 s against 8.84 s at 200²; the latest: faster, 2.39 s
# against 3.26 s, 4.98 s against 8.21 s), and the flat-texture matrix of a smooth 300² texture
# factored 4x slower in float32 there (10.4 s against 2.53 s; the latest 1.46 s against 3.01
# s): a float32 elimination can meet subnormal numbers, which the CPU computes slowly (a guess,
# not proven). The probe keeps a float32 factor only where it is a good preconditioner;
# it does not time it. So the flat factor stays double, and this choice rests on whole solves.
REFRESH_PRECISION = "single"


def refresh_bytes(rows: int, nonzeros: int) -> float:
    """The memory a refresh's factor is estimated to need (see :data:`REFRESH_BYTES_PER_NONZERO`)."""
    return REFRESH_BYTES_PER_NONZERO * nonzeros * max(1.0, rows / REFRESH_ROWS) ** 2


def _factor_gauss_newton_matrix(blocks, nbr, rev, unknown, grads, faces, cdiag, row_mask, previous,
                                precision="double"):
    """Host side of :meth:`GaussNewtonModel.factor`: assemble and factor (in ``precision``,
    :class:`~gttjax.solvers.cholesky.SparseCholesky`), drop the factor it replaces first (so
    that two factors are never held at once). A refreshed factor it replaces lends its
    analysis (:meth:`~gttjax.solvers.cholesky.SparseCholesky.refactored`: the matrix's pattern
    is the same from point to point); the pinned starting factor is left as it is. When the
    factor would not fit in memory (:func:`refresh_bytes`), the preconditioner in use is kept:
    its own token is handed back, which tells :class:`InexactNewtonDescent` to stop asking."""
    n = int(np.asarray(row_mask).sum())
    lin = mv.Linearization(BlockSparseJacobian(blocks, nbr, rev, unknown), None, FaceJacobian(grads, faces), cdiag)
    M = gauss_newton_matrix(lin, n)
    avail = available_memory()
    if avail is not None and refresh_bytes(M.shape[0], M.nnz) > REFRESH_MEMORY_SHARE * avail:
        return int(previous)  # refused: the descent goes on with this factor
    replaced = getattr(preconditioner.take(previous), "factor", None)
    return _BlockSolve(refresh_factor(M, replaced, precision), n), n


# Diagonal shifts a refresh tries, in turn, when the Gauss-Newton matrix itself does not factor.
REFRESH_SHIFTS = (1e-10, 1e-8, 1e-6, 1e-4)


def refresh_factor(M, replaced=None, precision="double") -> SparseCholesky:
    """The factor of a preconditioner refresh: ``M`` (``replaced``'s analysis reused, if any).

    ``M = JᵀJ + 2λSᵀS`` is positive semi-definite in exact arithmetic, but at an iterate where
    it is nearly singular a factorisation can meet a non-positive pivot (measured: the fold-
    guarded solve of bricks on Fertility's patch at ``tol=1e-10``, CHOLMOD, before and after
    the refresh reused its analysis): that ended the whole transfer with an error from inside
    the compiled step. A refresh only preconditions CG, whose operator stays the exact one, so
    it then factors ``M + μ diag(M)`` for the first ``μ`` of :data:`REFRESH_SHIFTS` that
    factors, and raises :class:`~gttjax.errors.FactorizationError` only when none does.
    """
    try:
        if replaced is not None:
            return replaced.refactored(M, precision=precision, block=3)
        return SparseCholesky(M, precision=precision, block=3)
    except FactorizationError as exc:
        failure = exc
    d = M.diagonal()
    scale = sp.diags(np.maximum(d, np.finfo(np.float64).tiny * max(float(d.max(initial=0.0)), 1.0)))
    for mu in REFRESH_SHIFTS:
        try:
            return SparseCholesky((M + mu * scale).tocsc(), precision=precision, block=3)
        except FactorizationError:
            continue
    raise FactorizationError(f"preconditioner refresh: the Gauss-Newton matrix does not factor even shifted "
                             f"by {REFRESH_SHIFTS[-1]:g} x its diagonal ({failure})") from failure


class _BlockSolve:
    """A refresh's factor as the preconditioner registry applies it: ``R`` of shape ``(n, 3k)``
    (k right-hand sides, each ``(n, 3)``) to the factor's coordinate-major ``(3n, k)`` and back."""

    __slots__ = ("factor", "n")

    def __init__(self, factor: SparseCholesky, n: int):
        self.factor, self.n = factor, n

    def __call__(self, R):
        n, k = self.n, R.shape[1] // 3
        B = np.ascontiguousarray(R.reshape(n, k, 3).transpose(2, 0, 1).reshape(3 * n, k))
        return self.factor.solve(B).reshape(3, n, k).transpose(1, 2, 0).reshape(n, 3 * k)


# One registered host function per precision (preconditioner.factor_builder): the compiled
# step names it, so one compilation serves every problem of a size bucket.
_FACTOR_IN = {p: preconditioner.factor_builder(f"gauss_newton_matrix_{p}")(
    functools.partial(_factor_gauss_newton_matrix, precision=p)) for p in ("double", "single")}


class GaussNewtonModel(eqx.Module):
    """The Gauss-Newton model of an MVE system, for :class:`InexactNewtonDescent`.

    ``jacobian`` names the Jacobian model of the steps (``"full"``, ``"frozen"`` — Prop. 6.1 —
    or ``"block-diagonal"``); the residual the solver differentiates always has the exact
    Jacobian, so Armijo's test and the gradient test read the true gradient whatever the model.

    * :meth:`operator` — the model's Jacobian of the stacked residual ``(r, c, q)`` as a lineax
      operator (used instead of the exact one when the model is not ``"full"``);
    * :meth:`factor` — the token of a sparse factor of the Gauss-Newton matrix
      ``JᵀJ + J_qᵀJ_q + 2λ SᵀS`` of a step's operator (3n x 3n, coordinates coupled): the
      preconditioner refresh. The blocks of ``J`` and ``J_q`` come from three
      Jacobian-vector products per colour of :func:`column_colouring` (about 10-20 colours
      on a texture), not from a second assembly of the Jacobian — which would double the
      compiled step (measured: +1 s of compilation per size bucket). Factored on the host
      (CHOLMOD or SuperLU, as :class:`~gttjax.solvers.cholesky.SparseCholesky` picks) in one
      callback; the factor it replaces is released then unless it is pinned (the solve's own
      starting factor). ``precision="single"`` lets SuperLU factor in float32 (the factor only
      preconditions CG): half the memory, and on some matrices half the time, on others
      twice it (:data:`REFRESH_PRECISION`).

    A module, not a closure: one compiled step serves every problem of a size bucket.
    """

    system: mv.MVESystem
    colours: Any
    jacobian: str = eqx.field(static=True)
    assembly: str = eqx.field(static=True)
    precision: str = eqx.field(static=True, default="double")

    def operator(self, y):
        s = self.system
        V = mv.full_vertices(y, s)
        blocks = jacobian_blocks(V, s.rings, s.w, s.b, self.jacobian, self.assembly)
        J = BlockSparseJacobian.from_blocks(blocks, s.rings, s.reverse_slot, s.rings.row_mask)
        Jq = mv._barrier_jacobian(V, s.barrier)

        def mv_(dx):
            return J.mv(dx), mv.handle_tangent(dx, s), Jq.mv(dx)

        return lx.FunctionLinearOperator(mv_, jax.eval_shape(lambda: y))

    def blocks(self, operator):
        """``J``'s one-ring blocks and ``J_q``'s face gradients, read off ``operator`` (which maps
        ``dx`` to ``(J dx, ·, J_q dx)``) by one product per colour and coordinate."""
        s = self.system
        rows, D = s.rings.neighbors.shape
        unknown = s.rings.mask & (s.rings.neighbors < rows) & s.rings.row_mask[:, None]
        nbr = jnp.where(unknown, s.rings.neighbors, 0)
        faces = s.barrier.faces
        corner = faces < rows
        fcol = self.colours[jnp.minimum(faces, rows - 1)]
        ncol = self.colours[nbr]
        dtype = s.w.dtype

        def one_colour(c, acc):
            blocks, grads = acc
            seed = (self.colours == c).astype(dtype)[:, None] * jnp.eye(3, dtype=dtype)[:, None, :]  # (3, rows, 3)
            r, _, q = jax.vmap(operator.mv)(seed)  # (3, rows, 3), (3, nf)
            # Column k of block (i, s) is J[i, nbr] e_k, read at row i where nbr has colour c.
            b = jnp.where(((ncol == c) & unknown)[..., None, None], jnp.moveaxis(r, 0, -1)[:, None], 0.0)
            g = jnp.where(((fcol == c) & corner)[..., None], jnp.moveaxis(q, 0, -1)[:, None, :], 0.0)
            return blocks + b, grads + g

        zero = (jnp.zeros((rows, D, 3, 3), dtype), jnp.zeros(faces.shape + (3,), dtype))
        blocks, grads = jax.lax.fori_loop(0, jnp.max(self.colours) + 1, one_colour, zero)
        return BlockSparseJacobian(blocks, nbr, s.reverse_slot, unknown), FaceJacobian(grads, faces)

    def factor(self, operator, y, previous):
        J, Jq = self.blocks(operator)
        args = jax.lax.stop_gradient((J.blocks, J.neighbors, J.reverse_slot, J.unknown_mask, Jq.grads, Jq.faces,
                                      mv.constraint_diagonal(y, self.system), self.system.rings.row_mask, previous))
        return preconditioner.factor_token(_FACTOR_IN[self.precision], *args)


# ---------------------------------------------------------------- the descent
# Why a descent stopped (InexactNewtonDescent's state.reason).
# A residual within this many ulps of the coordinates per row is a zero (see the module notes).
ROUNDOFF_ULPS = 1000.0

REASON_NAMES = ("", "exact", "gradient", "step", "energy", "stalled", "unconfirmed")


# The careful step after a stop that a cut step would have made (InexactNewtonDescent): up to
# BARRIER_ROUNDS re-solves with stiffened faces, for a stop after a step cut below CUT.
BARRIER_ROUNDS = 3
CUT = 0.125
# A stop met right after a careful step that the line search itself cut below CUT is made
# careful again, up to CAREFUL_RUN careful steps in a row (then it counts): one careful step cut
# to 1/2048 stopped the fold guard's solve of bricks on the teddy 1.9% above the energy it
# reaches run on (benchmarks/stopping.py, from the paper's minimiser); three reached it.
CAREFUL_RUN = 3

# An accurate solve whose factor's last solve converged so slowly that it would need more than
# PREDICTED_FAILURE x its CG budget (2 refresh_after) factors first (InexactNewtonDescent; read
# when a solver is made, as BARRIER_ROUNDS: inf turns it off).
PREDICTED_FAILURE = 1.0

# A test met at this many points in a row, each after an accurate solve that missed confirm_rtol,
# ends the solve "unconfirmed" (not converged; InexactNewtonDescent; read when a solver is made).
UNCONFIRMED_POINTS = 3

class _DescentState(eqx.Module):
    newton: Any  # the last Gauss-Newton step solved (the full step; -newton is the move)
    result: optx.RESULTS
    small: Any  # the point of this query met a stopping test: zero step, the solver stops
    reason: Any  # index into REASON_NAMES
    first: Any  # no point queried yet
    energy: Any  # E = ½||r||² at the last queried point (inf before the first)
    g0: Any  # ||∇E|| at the first point
    rel_step: Any  # ||newton of the step that led here|| / length
    token: Any  # the preconditioner in use
    refresh: Any  # factor the Gauss-Newton matrix before the next solve
    accurate: Any  # solve to accurate_rtol (a stopping test was met after an inexact solve)
    exact_enough: Any  # the last solve reached confirm_rtol
    cg_steps: Any  # CG iterations of the last solve (a failed attempt before a refresh included)
    refreshes: Any  # preconditioner refreshes so far
    unrefreshable: Any  # a refresh was refused (the factor would not fit in memory): no more tries
    eager: Any  # an accurate solve failed with the factor it had: refresh before each accurate solve
    previous: Any  # the point of the last query (how far the line search cut the step from it)
    stiff: Any  # careful steps in a row up to the last (0: it was not one; the barrier's full curvature, stiffened faces)
    stiffened: Any  # faces stiffened in the last step, summed over its re-solves
    rate: Any  # log(relative residual) per CG iteration of the last solve, with `token` (0: unknown)
    misses: Any  # consecutive points that met a test after an accurate solve that missed confirm_rtol


def _rate(rel, its):
    """CG's convergence rate, ``log(rel) / its``, of a solve that reached relative residual ``rel``
    in ``its`` iterations (0, unknown, where either gives no rate)."""
    ok = (its > 0) & (rel > 0) & (rel < 1) & jnp.isfinite(rel)
    return jnp.where(ok, jnp.log(jnp.where(ok, rel, 0.5)) / jnp.maximum(its, 1), 0.0)


def _energy(f_info):
    return 0.5 * sum(jnp.sum(leaf * leaf) for leaf in jax.tree.leaves(f_info.residual))


class InexactNewtonDescent(optx.NewtonDescent):
    """``optimistix.NewtonDescent`` for an inexact Gauss-Newton on a preconditioned CG solver.

    ``linear_solver`` is a :class:`NormalPCG`; each query may replace its ``token``
    (preconditioner), ``rtol`` and ``max_steps``:

    * ``forcing``: ``rtol = clip(sqrt(||g|| / ||g_0||), eta_min, eta_max)`` (else its own);
    * ``model`` (a :class:`GaussNewtonModel`): the Jacobian model of the steps, when it is not
      the exact one (the search and the tests always see the exact gradient; a model step
      that does not descend is replaced by the preconditioned gradient ``M⁻¹∇E``);
    * ``refresh`` (needs ``model``): when a solve needs more than ``refresh_after`` CG
      iterations, the next query factors the model's Gauss-Newton matrix there first and
      keeps that factor (``refresh_first``: at the first query too; ``refresh_after=0``: every
      query — exact steps);
    * stopping tests, made at each accepted point before its solve — a point that meets one
      gets a zero step and :class:`ArmijoGaussNewton` stops there (optimistix queries the
      next descent right after accepting a point, before its solver could stop; without this
      the last point would pay for a solve that is never used): ``gtol`` (``||∇E|| <=
      gtol``), ``grtol`` (``||∇E|| <= grtol ||∇E_0||``), ``etol`` (the step that reached this
      point lowered ``E`` by at most ``etol`` relative), ``stol`` (that step's norm over
      ``length`` was under ``stol`` and ``E`` fell by under ``sqrt(stol)`` relative);
      ``E = 0`` always stops. With ``confirm_rtol`` set, ``etol`` and ``stol`` only count
      when the solve of that step reached ``confirm_rtol``; when met after an inexact solve,
      later solves go to ``accurate_rtol`` (at most ``2 refresh_after`` CG iterations, then a
      refreshed factor; a refreshed factor first where the last solve's rate predicts more
      than ``PREDICTED_FAILURE`` x that budget, and after the first such refresh, unless
      ``eager_refresh=False``) and the test is made again. With ``barrier_rounds > 0``, on a
      problem with a fold guard, a test met right after a step the line search cut below
      ``cut`` does not count, and the next step is a careful one (the module notes: the
      barrier's whole curvature, and up to ``barrier_rounds`` re-solves with the faces that the
      full step would take below ``collapse`` of their distance to folding stiffened, by
      ``kappa_growth`` per round); a test met after a careful step counts, unless that step
      was cut below ``cut`` too and fewer than ``CAREFUL_RUN`` careful steps came in a row. With ``check_gap``
      (for a model Jacobian that is not the exact one), a stop on ``etol`` or ``stol`` where an exact Gauss-Newton
      step would still lower ``E`` by more than ``etol E`` (``½ ∇Eᵀ M⁻¹ ∇E``, ``M`` the
      preconditioner) is "stalled" (reason 5): the solve stops there, not converged. A test met
      at ``unconfirmed_points`` points in a row, each after an accurate solve that missed
      ``confirm_rtol``, is "unconfirmed" (reason 6): the solve stops there, not converged.

    All tests are invariant under a rigid motion of the problem.
    """

    gtol: Any = None
    grtol: Any = None
    etol: Any = None
    stol: Any = None
    length: Any = 1.0
    forcing: bool = eqx.field(default=False, static=True)
    eta_max: float = 0.1
    eta_min: float = 1e-10
    confirm_rtol: Any = None
    accurate_rtol: float = 1e-8
    check_gap: bool = eqx.field(default=False, static=True)
    model: GaussNewtonModel | None = None
    refresh: bool = eqx.field(default=False, static=True)
    refresh_after: int = eqx.field(default=30, static=True)
    refresh_first: bool = eqx.field(default=False, static=True)
    eager_refresh: bool = eqx.field(default=True, static=True)
    barrier_rounds: int = eqx.field(default=0, static=True)
    collapse: float = 0.5
    kappa_growth: float = 4.0
    cut: float = CUT
    predicted_failure: float = PREDICTED_FAILURE
    unconfirmed_points: int = eqx.field(default=UNCONFIRMED_POINTS, static=True)

    def init(self, y, f_info_struct):
        f = jnp.array(False)
        zero = jnp.array(0)
        token = jnp.asarray(getattr(self.linear_solver, "token", 0))
        return _DescentState(y, optx.RESULTS.successful, f, zero, jnp.array(True), jnp.array(jnp.inf),
                             jnp.array(0.0), jnp.array(jnp.inf), token, jnp.array(self.refresh_first), f,
                             jnp.array(True), zero, zero, f, f, y, zero, zero, jnp.array(0.0), zero)

    def _collapsing(self, y, newton, bm: mv.BarrierModel):
        """Guarded faces the full step ``y - newton`` would take below ``collapse`` of their
        distance to folding (of ``min(d, threshold)``; a non-finite step counts as folding)."""
        barrier = self.model.system.barrier
        d1 = mv.fold_measure(mv.full_vertices(jax.tree.map(lambda a, b: a - b, y, newton), self.model.system), barrier)
        return bm.hard & ~(d1 >= self.collapse * jnp.minimum(bm.d, barrier.threshold))

    def _solve(self, operator, f_info, token, rtol, max_steps, flat=True, extra=None):
        solver = self.linear_solver
        if isinstance(solver, NormalPCG):
            # min_steps only with the starting (flat-texture) factor: after a refresh each CG
            # iteration is a solve with the 3n x 3n factor, and the texture is a rough one.
            min_steps = jnp.where(flat, solver.min_steps, 0)
            solver = eqx.tree_at(lambda s: (s.token, s.rtol, s.max_steps, s.min_steps), solver,
                                 (token, rtol, max_steps, min_steps))
            if extra is not None:
                solver = dataclasses.replace(solver, extra=extra)
        sol = lx.linear_solve(operator, f_info.residual, solver, throw=False)
        # (Another lineax solver, e.g. a direct one in a test: taken as exact.)
        its = sol.stats.get("num_steps", jnp.array(0))
        return sol.value, optx.RESULTS.promote(sol.result), its, sol.stats.get("residual", jnp.array(0.0))

    def query(self, y, f_info, state):
        E = _energy(f_info)
        g = f_info.compute_grad()
        gnorm = jnp.sqrt(tree_dot(g, g))
        g0 = jnp.where(state.first, gnorm, state.g0)
        drop = state.energy - E  # inf at the first point
        rel_step = jnp.sqrt(tree_dot(state.newton, state.newton)) / self.length
        rel_step = jnp.where(state.first, jnp.inf, rel_step)

        m = sum(leaf.size for leaf in jax.tree_util.tree_leaves(f_info.residual))
        n_y = sum(leaf.size for leaf in jax.tree_util.tree_leaves(y))
        coordinate = jnp.maximum(max(jnp.max(jnp.abs(leaf)) for leaf in jax.tree_util.tree_leaves(y)),
                                 self.length / np.sqrt(max(n_y // 3, 1)))
        floor = 0.5 * m * (ROUNDOFF_ULPS * jnp.finfo(E.dtype).eps * coordinate) ** 2
        exact = (E <= floor) | (gnorm == 0)
        grad_ok = jnp.array(False)
        if self.gtol is not None:
            grad_ok = grad_ok | (gnorm <= self.gtol)
        if self.grtol is not None:
            grad_ok = grad_ok | (gnorm <= self.grtol * g0)
        step_ok = energy_ok = jnp.array(False)
        if self.stol is not None:
            step_ok = (rel_step < self.stol) & (drop <= jnp.sqrt(self.stol) * E)
        if self.etol is not None:
            energy_ok = drop <= self.etol * E
        met = (step_ok | energy_ok) & ~state.first
        accurate = state.accurate
        misses = jnp.zeros_like(state.misses)
        unconfirmed = jnp.array(False)
        if self.confirm_rtol is not None:
            confirmed = met & state.exact_enough
            accurate = accurate | met
            # A test met again and again after accurate solves that could not reach confirm_rtol
            # (CG's budget and a fresh factor were not enough: a poor preconditioner, or round-off
            # at the minimiser): the energy no longer falls, and no step can confirm it. Stop there,
            # not converged, instead of factoring at every point until max_steps.
            misses = jnp.where(met & state.accurate & ~state.exact_enough, state.misses + 1, 0)
            unconfirmed = misses >= self.unconfirmed_points
        else:
            confirmed = met
        stiffen = jnp.array(False)
        if self.barrier_rounds:
            # A step the line search cut far short (alpha < cut) on the fold barrier lowers the
            # energy little because it is short, not because the point is a minimiser: a stop
            # there is not confirmed. The next step is a careful one instead (the barrier's
            # missing curvature, stiffened faces: below), and a test met after it counts (after a
            # careful step cut below `cut` as well, only once CAREFUL_RUN came in a row).
            dy = jax.tree.map(lambda a, b: a - b, y, state.previous)
            moved = jnp.sqrt(tree_dot(dy, dy))
            full = jnp.sqrt(tree_dot(state.newton, state.newton))
            alpha = jnp.where(full > 0, moved / jnp.where(full > 0, full, 1.0), 1.0)
            guarded = self.model.system.barrier.weight > 0
            stiffen = confirmed & guarded & (state.stiff < CAREFUL_RUN) & (alpha < self.cut)
            confirmed = confirmed & ~stiffen
            # After a stiffened step that lowered the energy by more than the tests allow, the
            # solve goes on with inexact steps again.
            accurate = accurate & ~((state.stiff > 0) & ~met)
        stop = exact | grad_ok | confirmed | unconfirmed
        reason = jnp.where(exact, 1, jnp.where(grad_ok, 2, jnp.where(confirmed, jnp.where(step_ok, 3, 4), 6)))
        if self.check_gap and self.etol is not None:
            # The steps of a model Jacobian (frozen, block-diagonal) can stop lowering the
            # energy short of the minimiser: their fixed point (J̃ᵀr = 0) is no stationary point
            # of E. A stop on the step or energy test then also needs the decrease an exact
            # Gauss-Newton step would still bring, ½ ∇Eᵀ M⁻¹ ∇E (M the preconditioner, about the
            # Gauss-Newton matrix), to be within etol of E; else the solve is "stalled": it
            # stops there and says it did not converge.
            def gap():
                return 0.5 * tree_dot(g, preconditioner.apply(state.token, g))

            by_test = confirmed & ~exact & ~grad_ok
            short = jax.lax.cond(by_test, gap, lambda: jnp.zeros((), E.dtype)) > self.etol * E
            reason = jnp.where(by_test & short, 5, reason)
        common = dict(first=jnp.array(False), energy=E, g0=g0, rel_step=rel_step, accurate=accurate, misses=misses)

        def stopped():
            return _DescentState(newton=jax.tree.map(jnp.zeros_like, y), result=optx.RESULTS.successful,
                                 small=jnp.array(True), reason=reason, token=state.token, refresh=state.refresh,
                                 exact_enough=state.exact_enough, cg_steps=jnp.array(0),
                                 refreshes=state.refreshes, unrefreshable=state.unrefreshable, eager=state.eager,
                                 previous=y, stiff=jnp.zeros_like(state.stiff), stiffened=jnp.zeros_like(state.stiffened),
                                 rate=state.rate,
                                 **common)

        def newton_solve():
            operator = f_info.jac
            if self.model is not None and self.model.jacobian != "full":
                operator = self.model.operator(y)
            if self.barrier_rounds:
                bm = mv.barrier_model(mv.full_vertices(y, self.model.system), self.model.system.barrier)
            rtol = getattr(self.linear_solver, "rtol", 0.0)
            if self.forcing:
                rtol = jnp.clip(jnp.sqrt(gnorm / g0), self.eta_min, self.eta_max)
            rtol = jnp.where(accurate, self.accurate_rtol, rtol)
            full_steps = max_steps = getattr(self.linear_solver, "max_steps", 0)
            refresh_first = jnp.array(False)
            if self.refresh:
                max_steps = jnp.where(accurate, max(2 * self.refresh_after, 1), max_steps)
                # An accurate solve that the factor in use is predicted to fail (at the rate of its
                # last solve, CG would need more than the accurate budget) factors first: a failed
                # attempt would cost that budget and then factor anyway.
                doomed = accurate & (state.rate < 0) & (
                    jnp.log(self.accurate_rtol) < state.rate * (self.predicted_failure * max(2 * self.refresh_after, 1)))
                refresh_first = state.refresh | doomed
            kappa0 = flags0 = jnp.zeros(())
            if self.barrier_rounds:
                # A careful step that would fold a guarded face (or take it below ``collapse`` of
                # its distance to folding) is solved again with that face stiffened: the curvature
                # the barrier has where the face should stop, growing by kappa_growth per round.
                # The line search would otherwise cut the whole step for a few faces, which the
                # Gauss-Newton model of the barrier cannot see while they are above the threshold.
                barrier = self.model.system.barrier
                target = jnp.maximum(self.collapse * jnp.minimum(bm.d, barrier.threshold),
                                     jnp.finfo(bm.d.dtype).tiny)
                floor = mv.barrier_curvature(target, barrier)  # φ'' where the face should stop
                kappa0, flags0 = jnp.zeros_like(bm.d), jnp.zeros_like(bm.d, dtype=bool)

            # The linear solves of one step, in one loop around one traced solve (XLA compiles
            # each traced copy: with two, jit(_step) took 2.94 s to compile at the test suite's
            # optimisation level, with one 2.41 s).
            # Attempts first, one or two: factor first if asked; if an accurate solve CG could not
            # finish with the factor it had, factor here and solve again. A refused factorisation
            # (the host hands the same token back: it would not fit in memory) ends the refreshes
            # of this solve, and CG gets its full max_steps instead. Then, on a careful step, up to
            # barrier_rounds re-solves with the collapsing faces stiffened.
            def body(c):
                attempt, k, kappa, flags, token, refresh_now, refreshes, off, _, spent, count, its0, _ = c
                refresh_now = refresh_now & ~off & attempt
                new = token
                if self.refresh:
                    new = jax.lax.cond(refresh_now, lambda: self.model.factor(operator, y, token), lambda: token)
                refused = refresh_now & (new == token)
                done = refresh_now & ~refused
                off = off | refused
                refreshes = refreshes + done.astype(refreshes.dtype)
                extra = None
                if self.barrier_rounds:
                    kappa = jnp.where(attempt | ~flags, kappa, jnp.maximum(self.kappa_growth * kappa, floor))
                    extra = (bm.grad_d, bm.missing + kappa, jnp.where(attempt, stiffen, True))
                out = self._solve(operator, f_info, new, rtol, jnp.where(attempt & off, full_steps, max_steps),
                                  flat=refreshes == 0, extra=extra)
                again = attempt & accurate & ~(out[3] <= self.accurate_rtol) & ~done & ~off
                if not self.refresh:
                    again = jnp.array(False)
                its0 = jnp.where(attempt, out[2], its0)
                more = again
                if self.barrier_rounds:
                    count = count + jnp.where(attempt, 0, jnp.sum(flags))
                    k = k + (~attempt).astype(k.dtype)
                    collapsing = self._collapsing(y, out[0], bm)
                    flags = jnp.where(attempt, stiffen & collapsing, collapsing)
                    more = again | ((k < self.barrier_rounds) & jnp.any(flags))
                return again, k, kappa, flags, new, again, refreshes, off, out, spent + out[2], count, its0, more

            dummy = jax.eval_shape(lambda: self._solve(operator, f_info, state.token, rtol, max_steps))
            dummy = jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), dummy)
            zero = jnp.zeros_like(dummy[2])
            init = (jnp.array(True), jnp.array(0), kappa0, flags0, state.token, refresh_first, state.refreshes,
                    state.unrefreshable, dummy, zero, jnp.array(0), zero, jnp.array(True))
            _, _, _, _, token, _, refreshes, off, out, spent, stiffened, its0, _ = jax.lax.while_loop(
                lambda c: c[-1], body, init)
            newton, result, its, rel = out
            eager, refresh_next = state.eager, jnp.array(False)
            if self.refresh:
                # An accurate solve that CG could not finish with the factor it had (it factored
                # again after up to 2 refresh_after iterations): the Gauss-Newton matrix moves too
                # much from step to step for an older factor (the fold barrier's rows), so every
                # later accurate solve factors first instead of paying for a failed CG run.
                failed = accurate & ~state.refresh & (refreshes > state.refreshes)
                eager = (state.eager | failed) if self.eager_refresh else state.eager
                refresh_next = ((its0 > self.refresh_after) | eager) & ~off
            if self.model is not None and self.model.jacobian != "full":
                # A model step may point uphill: take the preconditioned gradient instead,
                # which descends for any SPD preconditioner (and is no accurate step).
                uphill = ~(tree_dot(g, newton) > 0)
                newton = jax.tree.map(lambda a, b: jnp.where(uphill, a, b), preconditioner.apply(token, g), newton)
                rel = jnp.where(uphill, jnp.inf, rel)
            exact_enough = jnp.array(True) if self.confirm_rtol is None else rel <= self.confirm_rtol
            return _DescentState(newton=newton, result=result, small=jnp.array(False), reason=jnp.array(0),
                                 token=token, refresh=refresh_next, exact_enough=exact_enough, cg_steps=spent,
                                 refreshes=refreshes, unrefreshable=off, eager=eager, previous=y, stiff=jnp.where(stiffen, state.stiff + 1, 0),
                                 stiffened=stiffened, rate=_rate(rel, its), **common)

        return jax.lax.cond(stop, stopped, newton_solve)

    def step(self, step_size, state):
        return jax.tree.map(lambda p: -step_size * p, state.newton), state.result


class ArmijoGaussNewton(optx.AbstractGaussNewton):
    """Gauss-Newton with Armijo backtracking, from optimistix's parts.

    ``optimistix.GaussNewton`` takes unit steps (its search is a learning rate of 1): with the
    fold guard's barrier that steps straight through it, the energy infinite after one step
    on a rough texture. This is the same Newton descent with ``optimistix.BacktrackingArmijo``
    (an infinite or non-decreasing energy is refused and the step halved).

    Stopping: with an :class:`InexactNewtonDescent`, its tests alone (``rtol`` / ``atol`` are
    unused: optimistix's Cauchy test would stop on a short step from a truncated inner
    solve); with another descent, optimistix's Cauchy test on ``rtol`` / ``atol``. A line
    search that finds no decrease in ``max_backtracks`` halvings ends the solve with
    ``optimistix.RESULTS.nonlinear_divergence`` at the last accepted point.
    """

    rtol: float
    atol: float
    descent: optx.NewtonDescent
    norm: Any = optx.max_norm
    search: optx.BacktrackingArmijo = optx.BacktrackingArmijo(decrease_factor=0.5, slope=1e-4)
    verbose: Any = _quiet
    max_backtracks: int | None = 30

    def step(self, fn, y, args, options, state, tags):
        y, state, aux = super().step(fn, y, args, options, state, tags)
        terminate, result = state.terminate, state.result
        if isinstance(self.descent, InexactNewtonDescent):
            terminate = state.descent_state.small
        if self.max_backtracks is not None:
            # No decrease in max_backtracks halvings (2^-30 of the step): the energy is at its
            # rounding floor, or the model is poor. Stop and say so (nonlinear_divergence),
            # rather than halving on until max_steps.
            stuck = state.num_steps_since_acceptance >= self.max_backtracks
            terminate = terminate | stuck
            result = optx.RESULTS.where(stuck, optx.RESULTS.nonlinear_divergence, result)
        state = eqx.tree_at(lambda s: (s.terminate, s.result), state, (terminate, result))
        return y, state, aux


def make_solver(name: str, *, tol: float, length: float, token, system: mv.MVESystem, colours=None,
                jacobian: str = "full",
                assembly: str = "analytic", cg_max_steps: int = 200, confirm_rtol: float = 1e-6,
                refresh_after: int = 30):
    """The optimistix solver of :func:`solve`'s ``solver`` for an MVE ``system`` (see the module)."""
    if name in ("gn", "gn-direct"):
        direct = name == "gn-direct"
        if colours is None:
            colours = column_colouring(system.rings.neighbors, system.rings.mask, system.rings.row_mask)
        colours = jnp.asarray(colours)
        # min_steps: an inexact solve whose preconditioner is excellent (the flat-texture
        # factor on a smooth texture reaches 1e-6 in about 5 iterations) is made accurate for
        # little more, so no extra step is needed to confirm the stop (benchmarks/solvers.py:
        # 200² smooth, 5 -> 2 Gauss-Newton steps; rough textures unchanged).
        linear_solver = NormalPCG(rtol=1e-8 if direct else 0.1, max_steps=cg_max_steps, token=token,
                                  truncated_ok=True, min_steps=0 if direct else 8, min_rtol=confirm_rtol)
        f64 = functools.partial(jnp.asarray, dtype=jnp.float64)  # arrays, not static floats: one compilation
        descent = InexactNewtonDescent(
            linear_solver=linear_solver, grtol=f64(tol * tol), etol=f64(tol), stol=f64(tol), length=f64(length),
            forcing=not direct,
            confirm_rtol=f64(confirm_rtol), check_gap=jacobian != "full",
            model=GaussNewtonModel(system, colours, jacobian, assembly, "double" if direct else REFRESH_PRECISION),
            refresh=True,
            refresh_after=0 if direct else refresh_after, refresh_first=direct, barrier_rounds=BARRIER_ROUNDS,
            predicted_failure=PREDICTED_FAILURE, unconfirmed_points=UNCONFIRMED_POINTS)
        return ArmijoGaussNewton(rtol=0.0, atol=0.0, descent=descent)
    if name == "optimistix-lm":
        linear_solver = NormalPCG(rtol=confirm_rtol, max_steps=cg_max_steps, token=token)
        return optx.LevenbergMarquardt(rtol=tol, atol=tol * 1e-3, linear_solver=linear_solver)
    raise ValueError(f"unknown MVE solver {name!r}; use one of {SOLVERS}")


# optimistix's failure messages, as SolveResult.reason.
_REASONS = {optx.RESULTS[optx.RESULTS.nonlinear_max_steps_reached]: "max_iterations",
            optx.RESULTS[optx.RESULTS.nonlinear_divergence]: "line_search",
            optx.RESULTS[optx.RESULTS.nonfinite]: "non_finite"}


def solve(model, x0, *, solver: str = "gn", jacobian: str = "full", assembly: str = "analytic", tol: float = 1e-4,
          max_iterations: int = 50, cg_max_steps: int = 200, setup_seconds: float = 0.0, progress=None,
          method: str | None = None, crawl: tuple[int, float] | None = None) -> SolveResult:
    """Minimise the MVE energy of ``model`` (:func:`gttjax.models.mve_model`) from padded ``x0``.

    ``solver``: ``"gn"`` (inexact Gauss-Newton, preconditioned CG, refreshed factor),
    ``"gn-direct"`` (a factor of the Gauss-Newton matrix every step) or ``"optimistix-lm"``
    (``optimistix.LevenbergMarquardt`` on the same CG; optimistix's Cauchy test on ``tol``).
    ``max_iterations`` bounds the Gauss-Newton moves; ``progress`` is called with a line per move.
    ``crawl = (moves, alpha)``: stop, not converged (reason ``"crawling"``), once ``moves``
    moves in a row were each cut by the line search to a step of ``alpha`` or less (a solve
    pressed against a barrier that blocks every full step; for callers with somewhere better
    to go from there).

    The unknowns are solved about the start's centroid: the energy does not change under a
    translation, and every stopping test then measures against the patch's size wherever the
    mesh sits in space.
    """
    start = time.perf_counter()
    n = model.problem.n_unknown
    centre = np.asarray(x0)[:n].mean(axis=0) if n else np.zeros(3)
    # (in NumPy: op by op in JAX, each operation would be a program compiled per shape)
    real = np.asarray(model.system.rings.row_mask)[:, None]
    system = eqx.tree_at(lambda s: (s.fixed, s.handle_targets), model.system,
                         (device_array(np.asarray(model.system.fixed) - centre),
                          device_array(np.asarray(model.system.handle_targets) - centre)))
    y = device_array(np.where(real, np.asarray(x0) - centre, 0.0))
    length = rms_radius(np.asarray(x0)[:n]) * np.sqrt(max(n, 1))
    keys = ("energy", "reconstruction", "constraint", "barrier")
    hist = {k: [] for k in keys + ("step", "alpha", "cg_iterations", "factorizations", "careful", "stiffened_faces")}

    def record(terms):
        R, G, B = (float(v) for v in terms)
        for k, v in zip(keys, (R + G + B, R, G, B)):
            hist[k].append(v)
        return R + G + B

    # The residual's JVP is the exact Jacobian (the search's slope, the gradient test); the
    # steps use the ``jacobian`` model (InexactNewtonDescent.model).
    fn = residual_with_block_jvp("full", assembly)
    converged, reason, refreshes = False, "max_iterations", 0
    ours = solver != "optimistix-lm"
    # A host function's exception (a refresh that does not factor, say) fails the compiled step;
    # reraise_host_errors raises it as itself.
    with preconditioner.registered(model.lls.factor.solve, n) as token, CompileTimer() as ct, \
            host_call.reraise_host_errors():
        opt = make_solver(solver, tol=tol, length=length, token=token, system=system,
                          colours=model.problem.layout.column_colours if ours else None,
                          jacobian=jacobian,
                          assembly=assembly, cg_max_steps=cg_max_steps)
        state, terms = _init(fn, opt, y, system)
        E = record(terms)
        if not np.isfinite(E):
            reason, max_iterations = "non_finite", 0
        elif E == 0.0:
            converged, reason, max_iterations = True, "exact", 0
        if max_iterations > 0:
            moves, rejected, pending_cg = -1, 0, 0  # the first accepted "step" is the start itself
            pending_careful = (False, 0)
            pending_factors, factored = 0, 0
            for _ in range((max_iterations + 1) * (opt.max_backtracks + 2 if ours else 4)):
                y, state, done, result, terms = _step(fn, opt, y, system, state)
                if int(state.num_steps_since_acceptance) == 0:
                    moves += 1
                    if moves > 0:
                        E = record(terms)
                        hist["alpha"].append(0.5 ** rejected)
                        hist["cg_iterations"].append(pending_cg)
                        hist["factorizations"].append(pending_factors)
                        hist["careful"].append(pending_careful[0])
                        hist["stiffened_faces"].append(pending_careful[1])
                        ds = state.descent_state
                        hist["step"].append(float(ds.rel_step) if ours else float("nan"))
                        if progress is not None:
                            progress(f"Gauss-Newton {moves}: J = {E:.6e}, step {hist['step'][-1]:.2e}, "
                                     f"CG {pending_cg}, alpha {0.5 ** rejected:g}"
                                     + (", careful" if pending_careful[0] else ""))
                        if crawl is not None and len(hist["alpha"]) >= crawl[0] \
                                and max(hist["alpha"][-crawl[0]:]) <= crawl[1]:
                            reason = "crawling"
                            break
                    rejected = 0
                    pending_cg = int(state.descent_state.cg_steps) if ours else 0
                    if ours:
                        total = int(state.descent_state.refreshes)
                        pending_factors, factored = total - factored, total
                        pending_careful = (bool(state.descent_state.stiff), int(state.descent_state.stiffened))
                else:
                    rejected += 1
                if bool(done):
                    converged = result == optx.RESULTS.successful
                    if converged:
                        reason = REASON_NAMES[int(state.descent_state.reason)] if ours else "optimistix"
                        converged = reason not in ("stalled", "unconfirmed")
                    else:
                        reason = _REASONS.get(optx.RESULTS[result], optx.RESULTS[result])
                    break
                if moves >= max_iterations:
                    break
            if ours:
                refreshes = int(state.descent_state.refreshes)
                preconditioner.discard(int(state.descent_state.token))
    hist["preconditioner_refreshes"] = refreshes
    elapsed = time.perf_counter() - start
    # filter_jit compiles inside the first calls; CompileTimer only sees our own AOT cache,
    # so the first-call overhead of _init/_step shows up in "solve" on a cold run.
    return SolveResult(
        vertices=np.asarray(y)[:n] + centre,
        method=method or f"mve/{solver}/{jacobian}-{assembly}",
        converged=bool(converged),
        reason=reason,
        iterations=len(hist["step"]),
        history=hist,
        timings={"setup": setup_seconds, "compile": ct.seconds, "solve": elapsed - ct.seconds,
                 "total": setup_seconds + elapsed},
    )
