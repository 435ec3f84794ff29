"""Differentiable transfer: implicit gradients through the solve, vmap, jit without recompiles."""

from __future__ import annotations

from functools import partial

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest

import gttjax.differentiable as differentiable
from gttjax.differentiable import heightmap_source, transfer_solve, transfer_topology, unknown_rows
from gttjax.examples import cylinder_problem
from gttjax.errors import ArgumentError
from gttjax.models import BaseSurface, build_problem, solve_lap, solve_mve
from gttjax.solvers import mve_system as mv
from gttjax.solvers.gauss_newton import differentiable_residual

# Fourth-order central differences with step 1e-3: truncation O(ε⁴) ~ 1e-12 relative, while
# the forward solves (stopped at a gradient norm 1e-12 of the initial one) leave ~1e-9 noise
# in the loss, i.e. ~1e-6 / ε... divided by the stencil's 12ε: ~1e-7 relative. A plain
# 2-point stencil cannot reach 1e-5 on the λ direction (its noise/truncation optimum is ~3e-5
# here). The bar is 1e-5 relative.
# λ (= 1) takes a step of 1e-2: its loss is flatter, and at 1e-3 the solves' noise reaches
# ~1e-5 relative on this problem (measured: 5.8e-8 at 1e-2, 9.4e-7 at 1e-3, 2e-5 at 3e-4).
EPS, RTOL, TOL = 1e-3, 1e-5, 1e-12
EPS_LAMBDA = 1e-2


@pytest.fixture(scope="module")
def problem():
    P = cylinder_problem(14, rate=18, amplitude=0.03)  # 25 handles in a bucket of 28
    topo = transfer_topology(P.F_source, len(P.V_source), P.fixed_ids, P.handle_ids)
    return P, topo


# One compiled solve and one compiled gradient per method for the whole module (a fresh
# jax.jit per test compiled the same Gauss-Newton loop a dozen times). Inputs are padded to
# the topology's buckets, so every test below calls them with the same shapes.
@partial(jax.jit, static_argnames="method")
def _solve_with_info(topo, V_source, fixed, targets, lam, x0, method):
    return transfer_solve(topo, V_source, fixed, targets, lam, method=method, x0=x0, tol=TOL, return_info=True)


def _solve(topo, V_source, fixed, targets, lam, x0, method):
    return _solve_with_info(topo, V_source, fixed, targets, lam, x0, method)[0]


def _objective(x, weights):
    return jnp.sum(weights * x) + 0.5 * jnp.sum(x * x)


def _loss(V_source, fixed, targets, lam, x0, topo, weights, method):
    return _objective(_solve(topo, V_source, fixed, targets, lam, x0, method), weights)


_grad_jit = jax.jit(jax.grad(_loss, argnums=(0, 1, 2, 3, 4)), static_argnames="method")


def _padded_args(P, topo):
    nf, nh = topo.fixed_mask.shape[0], topo.handle_mask.shape[0]
    fixed = jnp.zeros((nf, 3)).at[: len(P.fixed_ids)].set(P.fixed_positions)
    targets = jnp.zeros((nh, 3)).at[: len(P.handle_ids)].set(P.handle_targets)
    x0 = jnp.where(topo.rings.row_mask[:, None], jnp.asarray(P.V_source)[topo.unknown_ids], 0.0)
    weights = jnp.asarray(np.random.default_rng(0).standard_normal((topo.rings.row_mask.shape[0], 3)))
    return [jnp.asarray(P.V_source), fixed, targets, jnp.asarray(1.0), x0], weights


@pytest.fixture(scope="module")
def gradients(problem):
    """method -> (the five inputs, the loss's weights, its gradient in each input), each method
    computed when first asked for (an xdist worker may run the tests of one method only)."""
    P, topo = problem
    args, weights = _padded_args(P, topo)

    class Lazy(dict):
        def __missing__(self, m):
            self[m] = (args, weights, _grad_jit(*args, topo, weights, m))
            return self[m]

    return Lazy()


@pytest.mark.parametrize("method", ["mve", "lap", "ncc"])
def test_forward_matches_the_reference_solvers(problem, method):
    P, topo = problem
    args, _ = _padded_args(P, topo)
    x = unknown_rows(topo, _solve(topo, *args, method))
    prob = build_problem(P.V_source, P.F_source, P.fixed_ids, P.fixed_positions, P.handle_ids,
                         P.handle_targets, lam=1.0)
    if method == "mve":
        ref = solve_mve(prob, tol=1e-12, max_iterations=100).vertices
    elif method == "lap":
        ref = solve_lap(prob).vertices
    else:
        from gttjax.models import solve_ncc

        ref = solve_ncc(prob, reaim=False).vertices
    assert np.abs(np.asarray(x) - ref).max() < 1e-8 * np.abs(ref).max()


@jax.jit
def _solve_bent(topo, V_source, fixed, targets, lam, x0, points, normals):
    return transfer_solve(topo, V_source, fixed, targets, lam, method="mve", base_surface=(points, normals), x0=x0,
                          tol=TOL)


def test_bent_encoding_is_the_pipelines_and_nears_the_exact_displacement(problem):
    P, topo = problem
    args, _ = _padded_args(P, topo)
    # The cylinder under each source vertex (cylinder_problem: θ = (u - ½)·π/2, R = 1).
    L = np.pi / 2
    theta = (P.V_source[:, 0] / L - 0.5) * (np.pi / 2)
    normals = np.stack([np.sin(theta), np.zeros_like(theta), np.cos(theta)], axis=1)
    points = normals + np.outer(P.V_source[:, 1], [0.0, 1.0, 0.0])
    x = unknown_rows(topo, _solve_bent(topo, *args, jnp.asarray(points), jnp.asarray(normals)))
    prob = build_problem(P.V_source, P.F_source, P.fixed_ids, P.fixed_positions, P.handle_ids,
                         P.handle_targets, lam=1.0, base_surface=BaseSurface(points, normals))
    ref = solve_mve(prob, tol=1e-12, max_iterations=100).vertices
    assert np.abs(np.asarray(x) - ref).max() < 1e-8 * np.abs(ref).max()
    # Bent onto the cylinder, the texture lands nearer the exact displacement mapping than
    # encoded flat (which only the handles bend).
    flat = unknown_rows(topo, _solve(topo, *args, "mve"))
    exact = P.exact[prob.layout.unknown_ids]
    assert np.abs(np.asarray(x) - exact).max() < 0.3 * np.abs(np.asarray(flat) - exact).max()  # measured 0.16


def test_base_surface_is_refused_where_there_is_no_encoding_to_bend(problem):
    P, topo = problem
    args, _ = _padded_args(P, topo)
    surface = (args[0], args[0])
    with pytest.raises(ArgumentError, match="bends the MVE encoding"):
        transfer_solve(topo, *args[:4], method="lap", base_surface=surface)
    with pytest.raises(ArgumentError, match="shape"):
        transfer_solve(topo, *args[:4], base_surface=(args[0][:5], args[0]))


@pytest.mark.parametrize("method", ["mve", "lap", "ncc"])
@pytest.mark.parametrize("wrt", ["heights", "handle_targets", "boundary", "lambda"])
def test_gradients_match_central_differences(problem, gradients, method, wrt):
    P, topo = problem
    args, weights, grads = gradients[method]
    index = {"heights": 0, "boundary": 1, "handle_targets": 2, "lambda": 3}[wrt]
    rng = np.random.default_rng(1)
    direction = rng.standard_normal(np.shape(args[index]))
    if wrt == "heights":
        direction[:, :2] = 0.0  # perturb the heights only
    elif wrt == "boundary":
        direction[len(P.fixed_ids):] = 0.0  # the real slots (padding is tested below)
    elif wrt == "handle_targets":
        direction[len(P.handle_ids):] = 0.0
    direction = jnp.asarray(direction)

    def at(t):
        moved = list(args)
        moved[index] = args[index] + t * direction
        # (the loss around the compiled solve, which the forward tests share: a jitted loss
        # would compile the same solve loop once more per method)
        return float(_objective(_solve(topo, *moved, method), weights))

    eps = EPS_LAMBDA if wrt == "lambda" else EPS
    fd = (-at(2 * eps) + 8 * at(eps) - 8 * at(-eps) + at(-2 * eps)) / (12 * eps)
    ad = float(jnp.sum(grads[index] * direction))
    assert abs(ad - fd) <= RTOL * abs(fd), (ad, fd)


def test_gradient_of_an_independent_input_is_exactly_zero(problem, gradients):
    P, topo = problem
    nf, nh = topo.fixed_mask.shape[0], topo.handle_mask.shape[0]
    k, m = len(P.fixed_ids), len(P.handle_ids)
    assert nf > k and nh > m  # the buckets have padding slots
    _, _, (_, g_fixed, g_targets, _, g_x0) = gradients["mve"]
    # Padding slots of the inputs do not influence the minimiser: exactly zero, not just small.
    assert np.array_equal(np.asarray(g_fixed[k:]), np.zeros((nf - k, 3)))
    assert np.array_equal(np.asarray(g_targets[m:]), np.zeros((nh - m, 3)))
    # Nor does the initial guess (the minimiser is unique): its cotangent is exactly zero.
    assert np.array_equal(np.asarray(g_x0), np.zeros_like(g_x0))
    # While the real slots do matter.
    assert np.abs(np.asarray(g_fixed[:k])).max() > 1e-6 and np.abs(np.asarray(g_targets[:m])).max() > 1e-6


# The solve's MVE residual (block-sparse JVP in x, autodiff's in the data) against the plain
# residual's own derivatives: first order in x and in the data, reverse mode, and the second
# order the implicit derivative's Hessian solves use. Compiled once each (module level).
def _plain(x, system):
    return mv.residuals(x, system)


def _solve_residual(x, system):
    return differentiable_residual()(x, system)[0]


def _derivatives(residual, x, system, dx, dsystem, u):
    _, by_x = jax.jvp(lambda y: residual(y, system), (x,), (dx,))
    _, both = jax.jvp(residual, (x, system), (dx, dsystem))
    energy = lambda y, s: 0.5 * sum(jnp.sum(a * a) for a in residual(y, s))
    grad_x, grad_data = jax.grad(energy, argnums=(0, 1), allow_int=True)(x, system)
    hvp = jax.jvp(lambda y: jax.grad(energy)(y, system), (x,), (dx,))[1]
    mixed = jax.jvp(lambda s: jax.grad(energy)(x, s), (system,), (dsystem,))[1]
    vjp = jax.vjp(lambda y: residual(y, system), x)[1](u)[0]
    return by_x, both, grad_x, (grad_data.w, grad_data.b, grad_data.fixed, grad_data.lam), hvp, mixed, vjp


_derivatives_plain = jax.jit(partial(_derivatives, _plain))
_derivatives_solve = jax.jit(partial(_derivatives, _solve_residual))


def test_the_solve_residual_has_the_plain_residuals_derivatives(problem):
    P, topo = problem
    args, _ = _padded_args(P, topo)
    theta = (jnp.asarray(P.V_source), args[1], args[2], jnp.asarray(1.0), None)
    system = differentiable._prepare(topo, theta, "mve")["system"]
    rng = np.random.default_rng(8)
    rows = topo.rings.row_mask[:, None]
    x = jnp.where(rows, jnp.asarray(P.V_source)[topo.unknown_ids] + 0.01 * rng.standard_normal((rows.shape[0], 3)),
                  0.0)
    dx = jnp.where(rows, jnp.asarray(rng.standard_normal(x.shape)), 0.0)
    dsystem = jax.tree.map(lambda a: jnp.zeros_like(a) if jnp.issubdtype(a.dtype, jnp.inexact) else
                           np.zeros(a.shape, jax.dtypes.float0), system)
    dsystem = eqx.tree_at(lambda s: (s.w, s.b, s.fixed, s.lam), dsystem,
                          (jnp.asarray(rng.standard_normal(system.w.shape)) * topo.rings.mask,
                           jnp.asarray(rng.standard_normal(system.b.shape)) * topo.rings.mask,
                           jnp.asarray(rng.standard_normal(system.fixed.shape)) * topo.fixed_mask[:, None],
                           jnp.asarray(0.3)))
    u = tuple(jnp.asarray(rng.standard_normal(a.shape)) for a in _plain(x, system))
    np.testing.assert_array_equal(np.asarray(_solve_residual(x, system)[0]), np.asarray(_plain(x, system)[0]))
    ours, plain = _derivatives_solve(x, system, dx, dsystem, u), _derivatives_plain(x, system, dx, dsystem, u)
    for a, b in zip(jax.tree.leaves(ours), jax.tree.leaves(plain)):
        a, b = np.asarray(a), np.asarray(b)
        assert np.abs(a - b).max() <= 1e-10 * max(np.abs(b).max(), 1e-300), (np.abs(a - b).max(), np.abs(b).max())
    data_part = np.asarray(plain[1][0]) - np.asarray(plain[0][0])
    assert np.abs(data_part).max() > 0 and np.abs(np.asarray(plain[5])).max() > 0  # the data's terms count


def test_vmap_over_a_batch_equals_the_loop(problem):
    P, topo = problem
    args, _ = _padded_args(P, topo)
    V_flat = P.V_source.copy()
    rng = np.random.default_rng(2)
    batch = jnp.asarray(P.V_source[:, 2][None] * rng.uniform(0.5, 1.5, (3, 1)))

    def solve(heights):
        return _solve(topo, heightmap_source(V_flat, heights), *args[1:], "mve")

    batched = jax.jit(jax.vmap(solve))(batch)
    looped = jnp.stack([solve(h) for h in batch])
    # Under vmap the Gauss-Newton while_loop runs until every member has converged, so members
    # that converged early take extra (tiny) steps: equal to the solver's tolerance, ~1e-10.
    scale = np.abs(np.asarray(looped)).max()
    assert np.abs(np.asarray(batched) - np.asarray(looped)).max() < 1e-8 * scale
    assert not np.allclose(np.asarray(looped[0]), np.asarray(looped[1]))  # the batch members differ


def test_jit_does_not_recompile_within_a_bucket():
    a = cylinder_problem(30, rate=20, seed=4)
    b = cylinder_problem(31, rate=18.6, seed=5)  # same row/fixed/handle buckets
    ta = transfer_topology(a.F_source, len(a.V_source), a.fixed_ids, a.handle_ids)
    tb = transfer_topology(b.F_source, len(b.V_source), b.fixed_ids, b.handle_ids)

    @jax.jit
    def solve(topo, V, fixed, targets):
        return transfer_solve(topo, V, fixed, targets, 1.0, method="lap")

    # Arrays differ in length between the meshes; pad them to common buckets, as documented.
    n = max(len(a.V_source), len(b.V_source))
    nf = ta.fixed_mask.shape[0]
    assert nf == tb.fixed_mask.shape[0]
    pad = lambda X, rows: jnp.zeros((rows, 3)).at[: len(X)].set(X)
    solve(ta, pad(a.V_source, n), pad(a.fixed_positions, nf), a.handle_targets)
    before = solve._cache_size()
    out = solve(tb, pad(b.V_source, n), pad(b.fixed_positions, nf), b.handle_targets)
    assert solve._cache_size() == before == 1
    assert np.isfinite(np.asarray(out)).all()


def test_forward_mode_matches_reverse_mode(problem, gradients):
    """``jax.jvp`` through the solve (optimistix's implicit derivative, one Hessian solve per
    tangent) gives the directional derivative that the reverse-mode gradient gives."""
    P, topo = problem
    args, weights, grads = gradients["mve"]
    rng = np.random.default_rng(3)
    dV = np.zeros(np.shape(args[0]))
    dV[:, 2] = rng.standard_normal(len(dV))  # the heights
    dt = np.zeros(np.shape(args[2]))
    dt[: len(P.handle_ids)] = rng.standard_normal((len(P.handle_ids), 3))
    tangents = (jnp.asarray(dV), jnp.zeros_like(args[1]), jnp.asarray(dt), jnp.asarray(0.3))
    _, dloss = jax.jvp(lambda V, f, t, lam: _loss(V, f, t, lam, args[4], topo, weights, "mve"),
                       tuple(args[:4]), tangents)
    expected = sum(float(jnp.sum(g * d)) for g, d in zip(grads[:4], tangents))
    assert abs(float(dloss) - expected) <= 1e-8 * abs(expected), (float(dloss), expected)


def test_solve_reports_its_result_and_can_raise(problem):
    P, topo = problem
    args, _ = _padded_args(P, topo)
    x, info = transfer_solve(topo, *args[:4], method="lap", return_info=True)
    assert bool(info.converged) and info.result == optx.RESULTS.successful and not bool(info.line_search_failed)
    assert int(info.iterations) >= 1 and float(info.gradient_norm) <= 1e-10 * float(info.initial_gradient_norm)
    # One Gauss-Newton step with an inexact (1e-3) CG solve cannot reach 1e-10 on the linear
    # GTT-LAP problem: reported, or raised with throw=True.
    x, info = transfer_solve(topo, *args[:4], method="lap", max_steps=1, return_info=True)
    assert not bool(info.converged) and info.result == optx.RESULTS.nonlinear_max_steps_reached
    assert float(info.gradient_norm) > 1e-10 * float(info.initial_gradient_norm)
    with pytest.raises(Exception, match="maximum number of steps"):
        jax.block_until_ready(transfer_solve(topo, *args[:4], method="lap", max_steps=1, throw=True))
