"""Differentiable transfer: implicit gradients through the solve, vmap, jit without recompiles."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gttjax.differentiable import heightmap_source, transfer_solve, transfer_topology, unknown_rows
from gttjax.examples import cylinder_problem
from gttjax.models import build_problem, solve_lap, solve_mve

# Fourth-order central differences with step 1e-3: truncation O(ε⁴) ~ 1e-12 relative, while
# the forward solves (stopped at a gradient norm 1e-12 of the initial one) leave ~1e-9 noise
# in the loss, i.e. ~1e-6 / ε... divided by the stencil's 12ε: ~1e-7 relative. A plain
# 2-point stencil cannot reach 1e-5 on the λ direction (its noise/truncation optimum is ~3e-5
# here). The bar is 1e-5 relative.
EPS, RTOL, TOL = 1e-3, 1e-5, 1e-12


@pytest.fixture(scope="module")
def problem():
    P = cylinder_problem(14, rate=20, amplitude=0.03)
    topo = transfer_topology(P.F_source, len(P.V_source), P.fixed_ids, P.handle_ids)
    return P, topo


def _loss(topo, P, method):
    rng = np.random.default_rng(0)
    weights = jnp.asarray(rng.standard_normal((topo.rings.row_mask.shape[0], 3)))

    def loss(V_source, fixed, targets, lam):
        x = transfer_solve(topo, V_source, fixed, targets, lam, method=method, tol=TOL)
        return jnp.sum(weights * x) + 0.5 * jnp.sum(x * x)

    return jax.jit(loss)


@pytest.mark.parametrize("method", ["mve", "lap", "ncc"])
def test_forward_matches_the_reference_solvers(problem, method):
    P, topo = problem
    x = unknown_rows(topo, transfer_solve(topo, P.V_source, P.fixed_positions, P.handle_targets, 1.0,
                                          method=method, tol=TOL))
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


@pytest.mark.parametrize("method", ["mve", "lap", "ncc"])
@pytest.mark.parametrize("wrt", ["heights", "handle_targets", "boundary", "lambda"])
def test_gradients_match_central_differences(problem, method, wrt):
    P, topo = problem
    loss = _loss(topo, P, method)
    args = [jnp.asarray(P.V_source), jnp.asarray(P.fixed_positions), jnp.asarray(P.handle_targets), jnp.asarray(1.0)]
    index = {"heights": 0, "boundary": 1, "handle_targets": 2, "lambda": 3}[wrt]
    grad = jax.grad(loss, argnums=index)(*args)
    rng = np.random.default_rng(1)
    direction = rng.standard_normal(np.shape(args[index]))
    if wrt == "heights":
        direction[:, :2] = 0.0  # perturb the heights only
    direction = jnp.asarray(direction)

    def at(t):
        moved = list(args)
        moved[index] = args[index] + t * direction
        return float(loss(*moved))

    fd = (-at(2 * EPS) + 8 * at(EPS) - 8 * at(-EPS) + at(-2 * EPS)) / (12 * EPS)
    ad = float(jnp.sum(grad * direction))
    assert abs(ad - fd) <= RTOL * abs(fd), (ad, fd)


def test_gradient_of_an_independent_input_is_exactly_zero():
    P = cylinder_problem(14, rate=18, amplitude=0.03)  # 25 handles in a bucket of 28
    topo = transfer_topology(P.F_source, len(P.V_source), P.fixed_ids, P.handle_ids)
    nf, nh = topo.fixed_mask.shape[0], topo.handle_mask.shape[0]
    k, m = len(P.fixed_ids), len(P.handle_ids)
    assert nf > k and nh > m  # the buckets have padding slots

    def loss(fixed_padded, targets_padded, x0):
        x = transfer_solve(topo, P.V_source, fixed_padded, targets_padded, 1.0, x0=x0, tol=TOL)
        return jnp.sum(x ** 2)

    fixed = jnp.zeros((nf, 3)).at[:k].set(P.fixed_positions)
    targets = jnp.zeros((nh, 3)).at[:m].set(P.handle_targets)
    g_fixed, g_targets, g_x0 = jax.grad(loss, argnums=(0, 1, 2))(fixed, targets, jnp.zeros((topo.rings.row_mask.shape[0], 3)))
    # Padding slots of the inputs do not influence the minimiser: exactly zero, not just small.
    assert np.array_equal(np.asarray(g_fixed[k:]), np.zeros((nf - k, 3)))
    assert np.array_equal(np.asarray(g_targets[m:]), np.zeros((nh - m, 3)))
    # Nor does the initial guess (the minimiser is unique): its cotangent is exactly zero.
    assert np.array_equal(np.asarray(g_x0), np.zeros_like(g_x0))
    # While the real slots do matter.
    assert np.abs(np.asarray(g_fixed[:k])).max() > 1e-6 and np.abs(np.asarray(g_targets[:m])).max() > 1e-6


def test_vmap_over_a_batch_equals_the_loop(problem):
    P, topo = problem
    V_flat = P.V_source.copy()
    rng = np.random.default_rng(2)
    batch = jnp.asarray(P.V_source[:, 2][None] * rng.uniform(0.5, 1.5, (3, 1)))

    def solve(heights):
        return transfer_solve(topo, heightmap_source(V_flat, heights), P.fixed_positions, P.handle_targets, 1.0,
                              tol=TOL)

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
