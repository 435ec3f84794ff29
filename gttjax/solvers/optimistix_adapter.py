"""GTT-MVE with optimistix: our Gauss-Newton from its parts, and ``LevenbergMarquardt``, matrix-free.

The parts here are the library's optimistix core: :class:`ArmijoGaussNewton` (Newton descent
with ``optimistix.BacktrackingArmijo``; :class:`StoppingNewtonDescent` adds gradient and energy tests),
:class:`NormalPCG` (its linear solver) and :class:`SymmetricPCG` (the implicit derivative's
Hessian solves). ``solver="optimistix-gn"`` / ``"optimistix-lm"`` of the pipeline run them
through :func:`optimistix_solve`; :func:`gttjax.differentiable.transfer_solve` runs them in
``optimistix.least_squares``.

Two pieces make optimistix usable at real sizes:

* the residual is wrapped in ``jax.custom_jvp`` whose JVP is the block-sparse one-ring
  product, so optimistix's linearisation never traces the descriptor kernels twice and
  never builds a dense Jacobian;
* :class:`NormalPCG`, a lineax solver: conjugate gradients on ``AᵀA`` (never formed) with a
  2-norm relative stopping test and a preconditioner — the same fixed sparse factor of
  ``(I - W)ᵀ(I - W) + 2λSᵀS`` our own Gauss-Newton uses, reached through
  ``jax.pure_callback`` by a token (:mod:`gttjax.solvers.preconditioner`: no shared slot,
  so concurrent solves keep their own factors; the factor lives on the host).

The solve runs optimistix's ``init`` / ``step`` / ``terminate`` in a Python loop around one
compiled step, which is what lets it report the energy history per iteration.
"""

from __future__ import annotations

import functools
import time
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx

from ..jacobians.blocks import jacobian_blocks
from ..jacobians.operator import BlockSparseJacobian
from . import mve_system as mv
from . import preconditioner
from ._compile import CompileTimer, call
from .cg import pcg, tree_dot
from .result import SolveResult

def _token_pcg(matvec, b, token, rtol, max_steps, truncated_ok=False):
    """Preconditioned CG (the factor named by ``token``) as a lineax solver's ``compute`` result:
    ``successful`` when ``||b - A x||₂ <= rtol ||b||₂`` (or, with ``truncated_ok``, whenever the
    residual is finite), ``max_steps_reached`` otherwise."""
    x, rnorm, k = pcg(matvec, b, lambda r: preconditioner.apply(token, r), rtol, max_steps)
    ok = (rnorm <= rtol * jnp.sqrt(tree_dot(b, b))) | (rnorm == 0)
    if truncated_ok:
        ok = ok | jnp.isfinite(rnorm)
    return x, lx.RESULTS.where(ok, lx.RESULTS.successful, lx.RESULTS.max_steps_reached), {"num_steps": k}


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
    ``max_steps_reached``.
    """

    rtol: float
    max_steps: int
    token: Any
    truncated_ok: bool = False

    def init(self, operator, options):
        lin = lx.linearise(operator)
        return lin, lin.transpose()

    def compute(self, state, vector, options):
        lin, lin_t = state
        b = lin_t.mv(vector)
        return _token_pcg(lambda v: lin_t.mv(lin.mv(v)), b, self.token, self.rtol, self.max_steps, self.truncated_ok)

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
        dx = tangents[0]
        V = mv.full_vertices(x, system)
        blocks = jacobian_blocks(V, system.rings, system.w, system.b, jacobian, assembly)
        J = BlockSparseJacobian.from_blocks(blocks, system.rings, system.reverse_slot, system.rings.row_mask)
        out = mv.search_residuals(x, system)
        dc = jnp.sqrt(2.0 * system.lam) * jnp.where(system.handle_mask[:, None], dx[system.handle_rows], 0.0)
        dq = jax.jvp(lambda y: mv.barrier_residual(mv.full_vertices(y, system), system.barrier), (x,), (dx,))[1]
        return out, (J.mv(dx), dc, dq)

    def with_aux(x, system):
        return residual(x, system), None

    return with_aux


@eqx.filter_jit
def _init(fn, solver, y, system):
    f_struct, aux_struct = jax.eval_shape(fn, y, system)
    return solver.init(fn, y, system, {}, f_struct, aux_struct, frozenset())


@eqx.filter_jit
def _step(fn, solver, y, system, state):
    y, state, _ = solver.step(fn, y, system, {}, state, frozenset())
    done, result = solver.terminate(fn, y, system, {}, state, frozenset())
    return y, state, done, result


def _quiet(**kwargs) -> None:
    return None


class _StoppingState(eqx.Module):
    newton: Any
    result: optx.RESULTS
    small: Any  # a stopping test held at the point of this descent
    energy: Any  # the energy at that point (infinite before the first)


def _energy(f_info):
    return 0.5 * sum(jnp.sum(leaf * leaf) for leaf in jax.tree.leaves(f_info.residual))


class StoppingNewtonDescent(optx.NewtonDescent):
    """``optimistix.NewtonDescent`` with stopping tests that skip the linear solve once met.

    At each accepted point (where optimistix asks for the next descent): with ``gtol`` set,
    the gradient test ``||∇E||₂ ≤ gtol``; with ``etol`` set, the energy test — the step that
    reached this point lowered the energy ``E = ½||r||²`` by at most ``etol`` relative. A
    point that meets one gets a zero step instead of a Newton solve, and
    :class:`ArmijoGaussNewton` stops there: optimistix computes the next descent right after
    accepting a point, before its solver can stop, so without this the last accepted point
    would pay for one more full (CG) solve that is never used. Both tests are invariant under
    a rigid motion of the problem.
    """

    gtol: Any = None
    etol: Any = None

    def init(self, y, f_info_struct):
        return _StoppingState(y, optx.RESULTS.successful, jnp.array(False), jnp.array(jnp.inf))

    def query(self, y, f_info, state):
        energy = _energy(f_info) if self.etol is not None else jnp.array(jnp.inf)

        def solve():
            inner = optx.NewtonDescent.query(self, y, f_info, None)
            return _StoppingState(inner.newton, inner.result, jnp.array(False), energy)

        if self.gtol is None and self.etol is None:
            return solve()
        small = jnp.array(False)
        if self.gtol is not None:
            g = f_info.compute_grad()
            small = small | (jnp.sqrt(tree_dot(g, g)) <= self.gtol)
        if self.etol is not None:
            previous = state.energy
            small = small | (jnp.isfinite(previous) & jnp.isfinite(energy) & (previous - energy <= self.etol * energy))
        return jax.lax.cond(small, lambda: _StoppingState(jax.tree.map(jnp.zeros_like, y), optx.RESULTS.successful,
                                                          jnp.array(True), energy), solve)

    def step(self, step_size, state):
        return jax.tree.map(lambda p: -step_size * p, state.newton), state.result


class ArmijoGaussNewton(optx.AbstractGaussNewton):
    """Gauss-Newton with Armijo backtracking, from optimistix's parts.

    ``optimistix.GaussNewton`` takes unit steps (its search is a learning rate of 1): with the
    fold guard's barrier that steps straight through it, the energy infinite after one step
    on a rough texture. This is the same Newton descent with ``optimistix.BacktrackingArmijo``
    (an infinite or non-decreasing energy is refused and the step halved).

    Stopping: optimistix's Cauchy test on ``rtol`` / ``atol``, or, when the descent is a
    :class:`StoppingNewtonDescent`, its tests at the last accepted point: the gradient test
    ``||∇E||₂ ≤ gtol`` (which does not depend on where the mesh sits in space, and is what the
    implicit derivative of the minimiser assumes: ``∇E = 0``) and the relative energy
    decrease test ``etol``. A line search that finds
    no decrease in ``max_backtracks`` halvings ends the solve with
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
        if isinstance(self.descent, StoppingNewtonDescent):
            small = state.descent_state.small
            # With a gradient test, that test alone (the implicit derivative's ∇E = 0);
            # otherwise optimistix's Cauchy test or the energy test.
            terminate = small if self.descent.gtol is not None else terminate | small
        if self.max_backtracks is not None:
            # No decrease in max_backtracks halvings (2^-30 of the step): the energy is at its
            # rounding floor, or the model is poor. Stop and say so (nonlinear_divergence),
            # rather than halving on until max_steps.
            stuck = state.num_steps_since_acceptance >= self.max_backtracks
            terminate = terminate | stuck
            result = optx.RESULTS.where(stuck, optx.RESULTS.nonlinear_divergence, result)
        state = eqx.tree_at(lambda s: (s.terminate, s.result), state, (terminate, result))
        return y, state, aux


def make_solver(name: str, tol: float, cg_rtol: float, cg_max_steps: int, token):
    linear_solver = NormalPCG(rtol=cg_rtol, max_steps=cg_max_steps, token=token)
    if name == "optimistix-gn":
        # optimistix's Cauchy test, or the energy test of our own Gauss-Newton: at a tight tol
        # the Cauchy test alone kept stepping at the energy's round-off floor (300²: 16 steps
        # where the energy stopped falling after 3).
        descent = StoppingNewtonDescent(linear_solver=linear_solver, etol=tol)
        return ArmijoGaussNewton(rtol=tol, atol=tol * 1e-3, descent=descent)
    if name == "optimistix-lm":
        return optx.LevenbergMarquardt(rtol=tol, atol=tol * 1e-3, linear_solver=linear_solver)
    raise ValueError(f"unknown optimistix solver {name!r}")


# optimistix's failure messages, as the reasons our own Gauss-Newton gives (SolveResult.reason).
_REASONS = {optx.RESULTS[optx.RESULTS.nonlinear_max_steps_reached]: "max_iterations",
            optx.RESULTS[optx.RESULTS.nonlinear_divergence]: "line_search",
            optx.RESULTS[optx.RESULTS.nonfinite]: "non_finite"}


def optimistix_solve(model, x0, *, solver: str, jacobian: str = "full", assembly: str = "analytic",
                     tol: float = 1e-4, max_iterations: int = 50, cg_rtol: float = 1e-6,
                     cg_max_steps: int = 200, setup_seconds: float = 0.0) -> SolveResult:
    """Minimise the MVE energy of ``model`` with optimistix from padded ``x0``.

    ``tol`` is optimistix's ``rtol`` (its Cauchy test on steps and residuals), ``atol`` is
    ``1e-3·tol``, with the unknowns measured from their start's centroid (so the test does
    not depend on where the mesh sits). Each step's linear solve is :class:`NormalPCG` to
    ``cg_rtol``.
    """
    start = time.perf_counter()
    fn = residual_with_block_jvp(jacobian, assembly)
    # Solved about the start's centroid: the energy does not change under a translation, and
    # optimistix's step test (||Δy|| <= atol + rtol ||y||) then measures the step against the
    # patch's size wherever the mesh sits in space.
    n = model.problem.n_unknown
    centre = np.asarray(x0)[:n].mean(axis=0) if n else np.zeros(3)
    real = model.system.rings.row_mask[:, None]
    system = eqx.tree_at(lambda s: (s.fixed, s.handle_targets), model.system,
                         (model.system.fixed - centre, model.system.handle_targets - centre))
    y = jnp.where(real, jnp.asarray(x0) - centre, 0.0)
    hist = {"energy": [], "reconstruction": [], "constraint": []}

    def record(y):
        R, G, B = (float(v) for v in call(mv.energy_terms_jit, y, system))
        hist["energy"].append(R + G + B), hist["reconstruction"].append(R), hist["constraint"].append(G)

    with preconditioner.registered(model.lls.factor.solve, model.problem.n_unknown) as token:
        opt = make_solver(solver, tol, cg_rtol, cg_max_steps, token)
        with CompileTimer() as ct:
            record(y)
            state = _init(fn, opt, y, system)
            converged, reason, steps = False, "max_iterations", 0
            for steps in range(1, max_iterations + 1):
                y, state, done, result = _step(fn, opt, y, system, state)
                record(y)
                if bool(done):
                    converged = result == optx.RESULTS.successful
                    reason = "optimistix" if converged else _REASONS.get(optx.RESULTS[result], optx.RESULTS[result])
                    break
    elapsed = time.perf_counter() - start
    # filter_jit compiles inside the first calls; CompileTimer only sees our own AOT cache,
    # so the first-call overhead of _init/_step shows up in "solve" on a cold run.
    return SolveResult(
        vertices=np.asarray(y)[:n] + centre,
        method=f"mve/{solver}/{jacobian}-{assembly}",
        converged=bool(converged),
        reason=reason,
        iterations=steps,
        history=hist,
        timings={"setup": setup_seconds, "compile": ct.seconds, "solve": elapsed - ct.seconds,
                 "total": setup_seconds + elapsed},
    )
