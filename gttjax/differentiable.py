"""Differentiable transfer: ``V* = solve(θ)`` as a pure JAX function with implicit gradients.

``θ = (source vertices, Dirichlet positions, handle targets, λ)``. The forward pass minimises
the GTT energy ``E(x; θ)`` (GTT-MVE (26) or GTT-LAP (24); see :mod:`gttjax.models`) with
``optimistix.least_squares`` and the library's one Gauss-Newton
(:class:`~gttjax.solvers.gauss_newton.ArmijoGaussNewton` with an
:class:`~gttjax.solvers.gauss_newton.InexactNewtonDescent`: Newton descent, Armijo
backtracking, stop at ``||∇E|| <= tol ||∇E(x0)||``), the solver the pipeline runs (there with
the forcing term, the preconditioner refresh and the step/energy stopping rule too). GTT-MVE's residual is the pipeline's
(:func:`gttjax.solvers.mve_system.residuals`), wrapped as
:func:`~gttjax.solvers.gauss_newton.differentiable_residual`: its JVP in ``x`` is the
block-sparse one-ring Jacobian (closed-form blocks assembled once per linearisation, as the
pipeline's steps use), its JVP in ``θ`` autodiff's. Each step solves ``(JᵀJ + 2λSᵀS) p = -∇E`` by
:class:`~gttjax.solvers.gauss_newton.NormalPCG` — conjugate gradients on JVP/VJP
products of the residual (GTT-LAP and GTT-NCC: autodiff's), preconditioned by a sparse factor of
``(I - W)ᵀ(I - W) + 2λ SᵀS`` (``W`` the source's weights), factored once per solve on the host
and applied by token (:mod:`gttjax.solvers.preconditioner`).

Derivatives come from ``optimistix.ImplicitAdjoint``: the implicit function theorem on
``∇_x E(x*; θ) = 0``, one solve with the exact Hessian ``H = ∇²_x E(x*; θ)`` (Hessian-vector
products; :class:`~gttjax.solvers.gauss_newton.SymmetricPCG` with the same
preconditioner, to 1e-8 relative residual, raising if it does not get there) per tangent —
forward mode, ``jax.jvp`` — or per cotangent — reverse mode, ``jax.grad``, one adjoint solve.
No Gauss-Newton iteration is unrolled. The derivative is exact when ``x*`` is an exact
minimiser; the forward tolerance (``tol``, default 1e-10 relative) bounds its error.

The function is jittable (topology arrays are arguments, not constants) and vmappable (one
host call factors every batch member; one host call per CG iteration applies all factors).

GTT-NCC's re-aiming (34) is an alternating scheme, not the minimiser of one energy; its
single solve (33) is GTT-LAP's machinery with mean-value weights: ``method="ncc"`` gives
that, differentiable in the same way.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Int

from ._args import choice, index_array, integer, real
from ._config import needs_x64
from .descriptors.laplacian import cotangent_weights
from .descriptors.mean_value import ring_difference
from .descriptors.mve import bent_mve_heights, mve_encoding
from .descriptors.ncc import ncc_weights
from .descriptors.rings import Rings
from .geometry.dirichlet import dirichlet_layout, pad_to_bucket
from .descriptors.sparse import weight_matrix_from_arrays
from .errors import ArgumentError
from .solvers import mve_system as mv
from .solvers import preconditioner
from .solvers.gauss_newton import (ArmijoGaussNewton, InexactNewtonDescent, NormalPCG, SymmetricPCG,
                                   differentiable_residual)
from .solvers.linear import DirichletLeastSquares

METHODS = ("mve", "lap", "ncc")


class TransferTopology(eqx.Module):
    """Index arrays of one texture mesh's Dirichlet problem (a pytree of integer arrays)."""

    rings: Rings
    unknown_ids: Int[Array, " rows"]  # mesh id of each row (padding rows: 0)
    fixed_ids: Int[Array, " nf"]  # mesh id of each fixed slot (padding: 0)
    fixed_mask: Array
    handle_rows: Int[Array, " m"]
    handle_mask: Array
    reverse_slot: Int[Array, "rows D"]  # the one-ring transpose map (block-sparse Jacobians)


@needs_x64
def transfer_topology(F_source, n_vertices: int, fixed_ids, handle_ids) -> TransferTopology:
    """Preprocess a texture mesh once (NumPy): rings in the unknown-first layout, handle rows."""
    n_vertices = integer("n_vertices", n_vertices, low=1)
    if np.ndim(F_source) != 2 or np.shape(F_source)[1] != 3:
        raise ArgumentError(f"F_source must be an (m, 3) array of vertex ids, got shape {np.shape(F_source)}")
    F = index_array("F_source", F_source, n_vertices, what="vertex ids").reshape(-1, 3)
    layout = dirichlet_layout(F, n_vertices, fixed_ids)
    local = layout.to_local[index_array("handle_ids", handle_ids, n_vertices, what="vertex ids")]
    if np.any(local >= layout.n_unknown):
        raise ArgumentError("handle_ids must not contain Dirichlet (fixed) vertices")
    rows, handle_mask = pad_to_bucket(local)
    unknown = np.zeros(layout.n_rows, dtype=np.int64)
    unknown[: layout.n_unknown] = layout.unknown_ids
    fixed = np.zeros(layout.n_fixed_bucket, dtype=np.int64)
    fixed[: layout.fixed_ids.size] = layout.fixed_ids
    return TransferTopology(
        rings=layout.topology.rings,
        unknown_ids=jnp.asarray(unknown),
        fixed_ids=jnp.asarray(fixed),
        fixed_mask=jnp.asarray(np.arange(layout.n_fixed_bucket) < layout.fixed_ids.size),
        handle_rows=jnp.asarray(rows),
        handle_mask=jnp.asarray(handle_mask),
        reverse_slot=jnp.asarray(layout.reverse_slot),
    )


def _local_source(topo: TransferTopology, V_source):
    src_u = jnp.where(topo.rings.row_mask[:, None], V_source[topo.unknown_ids], 0.0)
    src_f = jnp.where(topo.fixed_mask[:, None], V_source[topo.fixed_ids], 0.0)
    return jnp.concatenate([src_u, src_f])


def _pad_like(mask, values):
    out = jnp.zeros((mask.shape[0],) + values.shape[1:], values.dtype)
    return out.at[: values.shape[0]].set(values)


def _prepare(topo, theta, method):
    """Frozen descriptors and padded data of ``θ``: what the energy needs besides ``x``.

    GTT-MVE's is the pipeline's own :class:`~gttjax.solvers.mve_system.MVESystem` (without the
    fold barrier), so both solve one residual; GTT-LAP's and GTT-NCC's single solve (33) is the
    linear residual ``(I - W) V - δ``.
    """
    V_source, fixed, targets, lam, surface = theta
    src = _local_source(topo, V_source)
    fixed = _pad_like(topo.fixed_mask, fixed)
    targets = _pad_like(topo.handle_mask, targets)
    if method == "mve":
        w, b = mve_encoding(src, topo.rings)
        if surface is not None:
            points, normals = surface
            b = bent_mve_heights(b, topo.rings, src, _local_source(topo, points), _local_source(topo, normals))
        system = mv.MVESystem(rings=topo.rings, reverse_slot=topo.reverse_slot, w=w, b=b, fixed=fixed,
                              handle_rows=topo.handle_rows, handle_targets=targets, handle_mask=topo.handle_mask,
                              lam=lam, barrier=mv.no_barrier(src.dtype))
        return dict(w=w, lam=lam, system=system)
    w = cotangent_weights(src, topo.rings) if method == "lap" else ncc_weights(src, topo.rings)
    return dict(w=w, delta=ring_difference(src, topo.rings, w), fixed=fixed, targets=targets, lam=lam)


def _residuals(x, topo, data, method):
    if method == "mve":
        return mv.residuals(x, data["system"])
    V = jnp.concatenate([x, data["fixed"]])
    r = ring_difference(V, topo.rings, data["w"]) - data["delta"]
    r = jnp.where(topo.rings.row_mask[:, None], r, x)
    c = jnp.where(topo.handle_mask[:, None], x[topo.handle_rows] - data["targets"], 0.0)
    return r, jnp.sqrt(2.0 * data["lam"]) * c


def energy(x, topo, data, method):
    return 0.5 * sum(jnp.sum(a * a) for a in _residuals(x, topo, data, method))


# ---------------------------------------------------------------- host preconditioner
@preconditioner.factor_builder("differentiable")
def _build_factor(w, nbr, mask, row_mask, handle_rows, handle_mask, lam):
    """The factor of ``A_uᵀA_u + 2λSᵀS``: the same matrix as :class:`DirichletLeastSquares`."""
    n = int(row_mask.sum())
    A = weight_matrix_from_arrays(np.arange(n), nbr[:n], mask[:n], w[:n], int(nbr.max()) + 1)
    factor = DirichletLeastSquares(A[:, :n], handle_rows[handle_mask], float(lam)).factor
    return factor.solve, n


def _preconditioner_token(topo, data):
    """The token of this problem's factor (:mod:`gttjax.solvers.preconditioner`), factored once
    on the host in one callback. A preconditioner carries no derivative: its inputs are cut
    from differentiation (a callback has no JVP)."""
    w, lam = jax.lax.stop_gradient((data["w"], data["lam"]))
    return preconditioner.factor_token(_build_factor, w, topo.rings.neighbors, topo.rings.mask,
                                       topo.rings.row_mask, topo.handle_rows, topo.handle_mask, lam)


class SolveInfo(NamedTuple):
    """How a :func:`transfer_solve` ended (arrays: under ``vmap`` one entry per member)."""

    converged: Array  # result is successful: ||∇E(x)|| <= tol ||∇E(x0)|| at the returned x
    result: optx.RESULTS  # optimistix's result code (optx.RESULTS.successful, ...max_steps_reached, ...)
    iterations: Array  # Gauss-Newton steps taken (accepted moves of x)
    steps: Array  # Gauss-Newton steps tried, rejected (backtracked) ones included; at most max_steps
    gradient_norm: Array  # ||∇E(x)|| at the returned x
    initial_gradient_norm: Array  # ||∇E(x0)||
    line_search_failed: Array  # Armijo found no decrease (30 halvings, result nonlinear_divergence)


def _plain_residual_fn(method):
    def fn(x, args):
        topo, data = args
        return _residuals(x, topo, data, method)

    return fn


def _residual_fn(method):
    if method == "mve":
        # The solve's residual: its JVP in x is the block-sparse one-ring product (CG's products
        # are the blocks', not the linearised descriptor kernels), in the data autodiff's.
        residual = differentiable_residual()

        def fn(x, args):
            return residual(x, args[1]["system"])[0]

        return fn
    return _plain_residual_fn(method)


_RESIDUAL_FNS = {m: _residual_fn(m) for m in METHODS}  # one function object per method


def _plain_rewrite(optimum, _, inputs):
    """optimistix's least-squares rewrite, ``∇_x ½||r(x; θ)||²``, of GTT-MVE's plain residual
    (:func:`energy`: :func:`gttjax.solvers.mve_system.residuals`, the same function as the
    solve's ``fn``, whose derivatives are then autodiff's). A global function, as
    ``optimistix.implicit_jvp`` asks; ``inputs[3]`` is the solve's ``args``."""
    topo, data = inputs[3]
    return jax.grad(energy)(optimum, topo, data, "mve")


class _PlainAdjoint(optx.ImplicitAdjoint):
    """``optimistix.ImplicitAdjoint`` whose implicit-function-theorem solves differentiate the
    plain residual: GTT-MVE's solve residual has the block-sparse JVP in ``x``
    (:func:`~gttjax.solvers.gauss_newton.differentiable_residual`), whose second derivatives
    (the Hessian-vector products of the adjoint's CG) go through the closed-form blocks' and
    cost more than autodiff's of the residual itself; the value and the derivative are the same
    (``benchmarks/gradients.py``). GTT-LAP's and GTT-NCC's residuals (their data has no
    ``system``) keep optimistix's own rewrite."""

    def apply(self, primal_fn, rewrite_fn, inputs, tags):
        mve = "system" in inputs[3][1]
        return super().apply(primal_fn, _plain_rewrite if mve else rewrite_fn, inputs, tags)


def _gradient_norm(x, topo, data, method):
    return jnp.sqrt(jnp.sum(jax.grad(energy)(x, topo, data, method) ** 2))


def _solve(x0, topo, theta, method, tol, max_steps, cg_steps, throw):
    """``optimistix.least_squares`` with our Gauss-Newton (:class:`ArmijoGaussNewton`: Newton
    descent, Armijo backtracking, a gradient stopping test) on the matrix-free preconditioned
    CG of the normal equations; derivatives by ``optimistix.ImplicitAdjoint`` — the implicit
    function theorem on ``∇E(x*; θ) = 0``, one Hessian solve per tangent (forward mode) or
    cotangent (reverse mode) by :class:`SymmetricPCG`, which raises if it does not converge."""
    data = _prepare(topo, theta, method)
    token = _preconditioner_token(topo, data)
    g0 = jax.lax.stop_gradient(_gradient_norm(x0, topo, data, method))
    inner = NormalPCG(rtol=GN_CG_RTOL, max_steps=cg_steps, token=token, truncated_ok=True)
    solver = ArmijoGaussNewton(rtol=0.0, atol=0.0, descent=InexactNewtonDescent(linear_solver=inner, gtol=tol * g0))
    adjoint = _PlainAdjoint(linear_solver=SymmetricPCG(rtol=ADJOINT_RTOL, max_steps=20 * cg_steps, token=token))
    sol = optx.least_squares(_RESIDUAL_FNS[method], solver, x0, args=(topo, data), max_steps=max_steps,
                             adjoint=adjoint, throw=throw)
    x = sol.value
    state = sol.state
    gnorm = jax.lax.stop_gradient(_gradient_norm(x, topo, data, method))
    info = SolveInfo(converged=sol.result == optx.RESULTS.successful, result=sol.result,
                     iterations=jnp.maximum(state.num_accepted_steps - 1, 0), steps=sol.stats["num_steps"], gradient_norm=gnorm,
                     initial_gradient_norm=g0, line_search_failed=state.num_steps_since_acceptance > 0)
    return x, info


GN_CG_RTOL = 1e-3  # each Gauss-Newton step's CG target (inexact Newton)
ADJOINT_RTOL = 1e-8  # the implicit derivative's Hessian solves

# transfer_solve's entry: one module-level jit, so that eager calls (and jax.grad of eager
# code) run one compiled program per shape bucket instead of dispatching the Gauss-Newton
# loop op by op (the README's gradient example: 21 s eager, see the commit).
_solve_jit = jax.jit(_solve, static_argnums=(3, 4, 5, 6, 7))


def _is_traced(a) -> bool:
    return isinstance(a, jax.core.Tracer)


def _check_rows(name, a, bucket, mask):
    """``a`` is (k, 3) with k the real count, or (bucket, 3) padded; checked at runtime if traced."""
    if a.ndim != 2 or a.shape[1] != 3:
        raise ArgumentError(f"{name} must be a (k, 3) array, got shape {a.shape}")
    if a.shape[0] > bucket:
        raise ArgumentError(f"{name} has {a.shape[0]} rows; the topology has {bucket} slots")
    if a.shape[0] == bucket:
        return a
    if _is_traced(mask):
        return eqx.error_if(a, a.shape[0] != jnp.sum(mask),
                            f"gttjax transfer_solve: {name} has {a.shape[0]} rows, not one per slot")
    k = int(np.asarray(mask).sum())
    if a.shape[0] != k:
        raise ArgumentError(f"{name} must have {k} rows (one per id) or {bucket} (padded), got {a.shape[0]}")
    return a


@needs_x64
def transfer_solve(topo: TransferTopology, V_source, fixed_positions, handle_targets, lam, *,
                   method: str = "mve", base_surface=None, x0=None, tol: float = 1e-10, max_steps: int = 100,
                   cg_steps: int = 200, return_info: bool = False, throw: bool = False):
    """The minimiser ``x*`` (padded unknown rows) of the GTT energy, differentiable in every input.

    Parameters
    ----------
    topo : TransferTopology
        From :func:`transfer_topology` (one per texture mesh and Dirichlet/handle sets).
    V_source : (n_vertices, 3)
        Source texture vertices (heights are ``V_source[:, 2]`` for a height map).
    fixed_positions : (k, 3)
        Dirichlet positions, in the order of ``fixed_ids`` (or zero-padded to
        ``topo.fixed_mask.shape[0]`` rows: then meshes of one size bucket share a compilation).
    handle_targets : (m, 3)
        Handle targets ``v̄``, in the order of ``handle_ids`` (or padded to
        ``topo.handle_mask.shape[0]`` rows).
    lam : scalar
        λ ≥ 0 (checked: an :class:`~gttjax.errors.ArgumentError`, or under ``jit`` an
        equinox runtime error naming it).
    method : ``"mve"``, ``"lap"`` or ``"ncc"`` (the single solve (33)).
    base_surface : ((n_vertices, 3), (n_vertices, 3)), optional
        GTT-MVE only: the base point under each source vertex and the base's unit normal
        there; the encoding is then bent onto the base, as the pipeline's default
        (:class:`gttjax.models.BaseSurface`). Differentiable too.
    x0 : (rows, 3), optional
        Initial guess (default: the source's unknown vertices where they are). Gradients do
        not flow into ``x0``: the minimiser does not depend on it.
    tol : float
        Stop when ``||∇E|| <= tol ||∇E(x0)||``.
    max_steps : int
        Gauss-Newton steps tried at most, each halving of a step by the Armijo search counted
        as one (optimistix's convention).
    cg_steps : int
        CG iterations per Gauss-Newton step (an inexact solve to 1e-3 relative residual); the
        derivative's Hessian solves get ``20 * cg_steps`` to reach 1e-8, or raise.
    return_info : bool
        Also return a :class:`SolveInfo` (converged, optimistix result code, iterations,
        gradient norms, whether the line search failed). Gradients flow through ``x`` only.
    throw : bool
        Raise (an equinox runtime error, also under ``jit``) when the solve does not converge,
        instead of returning the last iterate with ``info.converged`` false.

    Returns
    -------
    (rows, 3) array (rows past the real unknowns are zero; :func:`unknown_rows` slices them),
    or ``(x, SolveInfo)`` with ``return_info=True``.
    """
    method = choice("method", method, METHODS)
    tol = real("tol", tol, low=0.0, low_open=True)
    max_steps = integer("max_steps", max_steps, low=1)
    cg_steps = integer("cg_steps", cg_steps, low=1)
    if not isinstance(topo, TransferTopology):
        raise ArgumentError(f"topo must come from transfer_topology(), got {type(topo).__name__}")
    V_source, fixed_positions, handle_targets, lam = (jnp.asarray(a) for a in (V_source, fixed_positions,
                                                                                handle_targets, lam))
    if V_source.ndim != 2 or V_source.shape[1] != 3:
        raise ArgumentError(f"V_source must be an (n_vertices, 3) array, got shape {V_source.shape}")
    if lam.ndim != 0:
        raise ArgumentError(f"lam must be a scalar, got shape {lam.shape}")
    fixed_positions = _check_rows("fixed_positions", fixed_positions, topo.fixed_mask.shape[0], topo.fixed_mask)
    handle_targets = _check_rows("handle_targets", handle_targets, topo.handle_mask.shape[0], topo.handle_mask)
    if _is_traced(lam):
        lam = eqx.error_if(lam, ~(jnp.isfinite(lam) & (lam >= 0)), "gttjax transfer_solve: lam must be finite and >= 0")
    elif not (np.isfinite(float(lam)) and float(lam) >= 0):
        raise ArgumentError(f"lam must be a finite number >= 0, got {float(lam)}")
    top = jnp.maximum(jnp.max(topo.unknown_ids), jnp.max(topo.fixed_ids))
    if _is_traced(top):
        V_source = eqx.error_if(V_source, top >= V_source.shape[0],
                                "gttjax transfer_solve: V_source has fewer rows than the topology's vertices")
    elif int(top) >= V_source.shape[0]:
        raise ArgumentError(f"V_source has {V_source.shape[0]} rows but the topology refers to vertex {int(top)}")
    if base_surface is not None:
        if method != "mve":
            raise ArgumentError(f"base_surface bends the MVE encoding; method {method!r} has none to bend")
        if not (isinstance(base_surface, (tuple, list)) and len(base_surface) == 2):
            raise ArgumentError("base_surface must be a pair (points, normals)")
        base_surface = tuple(jnp.asarray(a) for a in base_surface)
        for name, a in zip(("points", "normals"), base_surface):
            if a.shape != V_source.shape:
                raise ArgumentError(f"base_surface {name} must have V_source's shape {V_source.shape}, got {a.shape}")
    theta = (V_source, fixed_positions, handle_targets, lam, base_surface)
    if x0 is None:
        x0 = jnp.where(topo.rings.row_mask[:, None], theta[0][topo.unknown_ids], 0.0)
    x0 = jax.lax.stop_gradient(jnp.asarray(x0))
    if x0.shape != (topo.rings.row_mask.shape[0], 3):
        raise ArgumentError(f"x0 must have shape {(topo.rings.row_mask.shape[0], 3)}, got {x0.shape}")
    x, info = _solve_jit(x0, topo, theta, method, tol, max_steps, cg_steps, bool(throw))
    return (x, info) if return_info else x


def unknown_rows(topo: TransferTopology, x):
    """The real (unpadded) rows of a :func:`transfer_solve` result (not jittable: sizes vary)."""
    return x[: int(np.asarray(topo.rings.row_mask).sum())]


@needs_x64
def heightmap_source(V_flat, heights):
    """Source vertices of a height-map texture: the grid ``V_flat`` with ``z = heights.ravel()``."""
    return jnp.asarray(V_flat).at[:, 2].set(jnp.ravel(heights))
