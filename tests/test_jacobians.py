"""Jacobians of the MVE residual: Prop. 6.1, autodiff (frozen and full), block-sparse products."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gttjax import descriptors as D
from gttjax.examples import cylinder_problem
from gttjax.geometry import build_one_rings
from gttjax.jacobians import autodiff_blocks, full_analytic_blocks, jacobian_blocks, prop61_blocks
from gttjax.models import build_problem, mve_model
from gttjax.solvers import mve_system as mv


def _perturbed(V, F, amount=0.002, seed=0):
    topo = build_one_rings(F, len(V))
    Vp = topo.pad_vertices(V)
    w, b = D.mve_encoding(Vp, topo.rings)
    rng = np.random.default_rng(seed)
    Vq = V + amount * np.ptp(V, axis=0).max() * rng.standard_normal(V.shape)
    return topo, topo.pad_vertices(Vq), w, b


def _rel(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return np.abs(a - b).max() / np.abs(b).max()


@pytest.fixture(scope="module", params=["bunny.off", "grid"])
def perturbed(request, meshes, grid):
    V, F = grid if request.param == "grid" else meshes[request.param]
    return _perturbed(V, F)


def test_prop61_equals_frozen_autodiff(perturbed):
    topo, Vq, w, b = perturbed
    # Two independent evaluations of the same closed form: agreement to round-off (the
    # issue's bar is 1e-10 relative; observed ~1e-15).
    assert _rel(prop61_blocks(Vq, topo.rings, w, b), autodiff_blocks(Vq, topo.rings, w, b, True)) < 1e-10


def test_full_analytic_equals_full_autodiff(perturbed):
    topo, Vq, w, b = perturbed
    full = autodiff_blocks(Vq, topo.rings, w, b, False)
    assert _rel(full_analytic_blocks(Vq, topo.rings, w, b), full) < 1e-10
    # And the normal's derivative is not negligible: full and frozen differ.
    assert _rel(prop61_blocks(Vq, topo.rings, w, b), full) > 1e-3


def test_block_diagonal_drops_cross_coordinate_entries(perturbed):
    topo, Vq, w, b = perturbed
    frozen = np.asarray(prop61_blocks(Vq, topo.rings, w, b))
    bd = np.asarray(jacobian_blocks(Vq, topo.rings, w, b, "block-diagonal"))
    off = ~np.eye(3, dtype=bool)
    assert np.all(bd[..., off] == 0)
    np.testing.assert_array_equal(np.diagonal(bd, axis1=-2, axis2=-1), np.diagonal(frozen, axis1=-2, axis2=-1))
    assert np.abs(frozen[..., off]).max() > 0


@pytest.fixture(scope="module")
def system():
    P = cylinder_problem(24, rate=20)
    prob = build_problem(P.V_source, P.F_source, P.fixed_ids, P.fixed_positions, P.handle_ids, P.handle_targets)
    model = mve_model(prob)
    rng = np.random.default_rng(3)
    x = prob.layout.pad_unknowns(P.exact[prob.layout.unknown_ids] + 0.01 * rng.standard_normal((prob.n_unknown, 3)))
    return prob, model.system, jnp.asarray(x)


def _residual(x, system):
    return mv.residuals(x, system)[0]


def test_full_jacobian_matches_central_differences_with_second_order_decay(system):
    prob, sys_, x = system
    n = prob.n_unknown
    J = mv.linearize(x, sys_, "full")[0].J
    rng = np.random.default_rng(4)
    d = np.zeros(x.shape)
    d[:n] = rng.standard_normal((n, 3))
    d = jnp.asarray(d / np.linalg.norm(d))
    Jd = np.asarray(J.mv(d))
    errors = []
    for eps in (1e-2, 1e-3, 1e-4):
        fd = (np.asarray(_residual(x + eps * d, sys_)) - np.asarray(_residual(x - eps * d, sys_))) / (2 * eps)
        errors.append(np.linalg.norm(fd - Jd) / np.linalg.norm(Jd))
    # Central differences are O(ε²): each 10x smaller ε cuts the error ~100x (allow 30x for
    # higher-order terms), until round-off (~1e-16/ε² · |r|) takes over below ~1e-5.
    assert errors[0] / errors[1] > 30 and errors[1] / errors[2] > 30, errors
    assert errors[2] < 1e-8


def test_frozen_jacobian_is_not_the_derivative(system):
    prob, sys_, x = system
    J = mv.linearize(x, sys_, "frozen")[0].J
    d = jnp.zeros_like(x).at[: prob.n_unknown].set(1.0)
    _, exact = jax.jvp(lambda y: _residual(y, sys_), (x,), (d,))
    assert _rel(J.mv(d), exact) > 1e-4  # Prop. 6.1 omits the normals' derivative


@pytest.mark.parametrize("jacobian", ["full"])
def test_block_sparse_products_match_jvp_and_vjp(system, jacobian):
    prob, sys_, x = system
    lin = mv.linearize(x, sys_, jacobian)[0]
    J, Jt = lin.J, lin.Jt
    rng = np.random.default_rng(5)
    v = np.zeros(x.shape)
    v[: prob.n_unknown] = rng.standard_normal((prob.n_unknown, 3))
    v = jnp.asarray(v)
    _, jvp = jax.jvp(lambda y: _residual(y, sys_), (x,), (v,))
    _, pullback = jax.vjp(lambda y: _residual(y, sys_), x)
    (vjp,) = pullback(v)
    assert _rel(J.mv(v), jvp) < 1e-12
    assert _rel(J.rmv(v, Jt), vjp) < 1e-12
    assert _rel(J.rmv(v), vjp) < 1e-12


def test_diagonal_blocks_are_identity(system):
    """∂r_i/∂v_i = I: F_i does not depend on v_i (Prop. 6.1)."""
    prob, sys_, x = system
    i = 37
    for c in range(3):
        e = jnp.zeros_like(x).at[i, c].set(1.0)
        _, col = jax.jvp(lambda y: _residual(y, sys_), (x,), (e,))
        np.testing.assert_allclose(np.asarray(col)[i], np.eye(3)[c], atol=1e-15)


def test_scipy_assembly_matches_matvec(system):
    prob, sys_, x = system
    n = prob.n_unknown
    J = mv.linearize(x, sys_, "full")[0].J
    Js = J.to_scipy(n)
    v = np.random.default_rng(6).standard_normal((n, 3))
    vp = np.zeros(x.shape)
    vp[:n] = v
    ours = np.asarray(J.mv(jnp.asarray(vp)))[:n]
    np.testing.assert_allclose((Js @ v.T.ravel()).reshape(3, n).T, ours, atol=1e-13)
    # Sparse with the one-ring stencil: at most 3 (valence + 1) non-zeros per row.
    assert Js.nnz <= 3 * n * 3 * (prob.layout.topology.max_valence + 1)
