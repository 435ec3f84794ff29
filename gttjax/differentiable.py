"""Differentiable transfer: ``V* = solve(θ)`` as a pure JAX function with implicit gradients.

``θ = (source vertices, Dirichlet positions, handle targets, λ)``. The forward pass minimises
the GTT energy ``E(x; θ)`` (GTT-MVE (26) or GTT-LAP (24); see :mod:`gttjax.models`) by
Gauss-Newton inside ``lax.while_loop``: each step solves ``(JᵀJ + 2λSᵀS) p = -∇E`` by
conjugate gradients on JVP/VJP products of the residual, preconditioned by a sparse Cholesky
factor of ``(I - W)ᵀ(I - W) + 2λ SᵀS`` (``W`` the source's weights), factored once per ``θ`` on
the host (CHOLMOD through ``jax.pure_callback``, cached by content) and reused.

The backward pass differentiates the optimality condition ``∇_x E(x*; θ) = 0``: one adjoint
solve ``H u = x̄`` with the exact Hessian ``H = ∇²_x E(x*; θ)`` (Hessian-vector products,
CG with the same preconditioner, to 1e-8 relative residual), then
``θ̄ = -(∂∇_x E/∂θ)ᵀ u`` by one VJP. No Gauss-Newton
iteration is unrolled. The gradient is exact when ``x*`` is an exact minimiser; the forward
tolerance (``tol`` on the gradient, default 1e-10 relative) bounds its error.

The function is jittable (topology arrays are arguments, not constants) and vmappable
(``pure_callback`` runs the host factorisation once per batch element).

GTT-NCC's re-aiming (34) is an alternating scheme, not the minimiser of one energy; its
single solve (33) is GTT-LAP's machinery with mean-value weights: ``method="ncc"`` gives
that, differentiable in the same way.
"""

from __future__ import annotations

from collections import OrderedDict
from functools import partial

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .descriptors.laplacian import cotangent_weights
from .descriptors.mean_value import ring_difference
from .descriptors.mve import mve_encoding, mve_residual
from .descriptors.ncc import ncc_weights
from .descriptors.rings import Rings
from .geometry.dirichlet import dirichlet_layout, pad_to_bucket
from .descriptors.sparse import weight_matrix_from_arrays
from .solvers.cg import pcg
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


def transfer_topology(F_source, n_vertices: int, fixed_ids, handle_ids) -> TransferTopology:
    """Preprocess a texture mesh once (NumPy): rings in the unknown-first layout, handle rows."""
    F = np.asarray(F_source, dtype=np.int64)
    layout = dirichlet_layout(F, n_vertices, fixed_ids)
    local = layout.to_local[np.asarray(handle_ids, dtype=np.int64)]
    if np.any(local >= layout.n_rows):
        raise ValueError("handles must not be Dirichlet vertices")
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
    )


def _local_source(topo: TransferTopology, V_source):
    src_u = jnp.where(topo.rings.row_mask[:, None], V_source[topo.unknown_ids], 0.0)
    src_f = jnp.where(topo.fixed_mask[:, None], V_source[topo.fixed_ids], 0.0)
    return jnp.concatenate([src_u, src_f])


def _pad_like(mask, values):
    out = jnp.zeros((mask.shape[0],) + values.shape[1:], values.dtype)
    return out.at[: values.shape[0]].set(values)


def _prepare(topo, theta, method):
    """Frozen descriptors and padded data of ``θ``: what the energy needs besides ``x``."""
    V_source, fixed, targets, lam = theta
    src = _local_source(topo, V_source)
    if method == "mve":
        w, b = mve_encoding(src, topo.rings)
        delta = None
    else:
        w = cotangent_weights(src, topo.rings) if method == "lap" else ncc_weights(src, topo.rings)
        b = None
        delta = ring_difference(src, topo.rings, w)
    return dict(w=w, b=b, delta=delta, fixed=_pad_like(topo.fixed_mask, fixed),
                targets=_pad_like(topo.handle_mask, targets), lam=lam)


def _residuals(x, topo, data, method):
    V = jnp.concatenate([x, data["fixed"]])
    if method == "mve":
        r = mve_residual(V, topo.rings, data["w"], data["b"])
    else:
        r = ring_difference(V, topo.rings, data["w"]) - data["delta"]
    r = jnp.where(topo.rings.row_mask[:, None], r, x)
    c = jnp.where(topo.handle_mask[:, None], x[topo.handle_rows] - data["targets"], 0.0)
    return r, jnp.sqrt(2.0 * data["lam"]) * c


def energy(x, topo, data, method):
    r, c = _residuals(x, topo, data, method)
    return 0.5 * (jnp.sum(r * r) + jnp.sum(c * c))


# ---------------------------------------------------------------- host preconditioner
_FACTORS: OrderedDict = OrderedDict()


def _host_factor(w, nbr, mask, row_mask, handle_rows, handle_mask, lam):
    """The (cached) factor of ``A_uᵀA_u + 2λSᵀS``: the same matrix as :class:`DirichletLeastSquares`."""
    n = int(row_mask.sum())
    key = b"".join(np.ascontiguousarray(a).tobytes() for a in (w, nbr, lam, handle_rows, handle_mask))
    factor = _FACTORS.get(key)
    if factor is None:
        A = weight_matrix_from_arrays(np.arange(n), nbr[:n], mask[:n], w[:n], int(nbr.max()) + 1)
        factor = DirichletLeastSquares(A[:, :n], handle_rows[handle_mask], float(lam)).factor
        _FACTORS[key] = factor
        while len(_FACTORS) > 16:
            _FACTORS.popitem(last=False)
    return factor, n


def _host_precondition(w, nbr, mask, row_mask, handle_rows, handle_mask, lam, r):
    factor, n = _host_factor(np.asarray(w), np.asarray(nbr), np.asarray(mask), np.asarray(row_mask),
                             np.asarray(handle_rows), np.asarray(handle_mask), np.asarray(lam))
    r = np.asarray(r)
    out = r.copy()
    out[:n] = factor.solve(r[:n])
    return out


def _preconditioner(topo, data):
    args = (data["w"], topo.rings.neighbors, topo.rings.mask, topo.rings.row_mask, topo.handle_rows,
            topo.handle_mask, data["lam"])

    def apply(r):
        return jax.pure_callback(_host_precondition, jax.ShapeDtypeStruct(r.shape, r.dtype), *args, r,
                                 vmap_method="sequential")

    return apply


def _gauss_newton(x0, topo, data, method, tol, max_steps, cg_steps):
    precondition = _preconditioner(topo, data)
    cdiag = jnp.zeros(x0.shape[0], x0.dtype).at[topo.handle_rows].add(
        jnp.where(topo.handle_mask, 2.0 * data["lam"], 0.0))
    E = partial(energy, topo=topo, data=data, method=method)
    g0 = jnp.sqrt(jnp.sum(jax.grad(E)(x0) ** 2))

    def step(x):
        res = lambda y: _residuals(y, topo, data, method)[0]
        r, jvp = jax.linearize(res, x)
        vjp = jax.linear_transpose(jvp, x)
        g = jax.grad(E)(x)

        def normal(p):
            return vjp(jvp(p))[0] + cdiag[:, None] * p

        p, _, _ = pcg(normal, -g, precondition, 1e-3, cg_steps)
        slope = jnp.sum(g * p)
        e0 = E(x)

        def ls_cond(c):
            alpha, k = c
            return (E(x + alpha * p) > e0 + 1e-4 * alpha * slope) & (k < 30)

        alpha, _ = jax.lax.while_loop(ls_cond, lambda c: (0.5 * c[0], c[1] + 1), (jnp.asarray(1.0, x.dtype), 0))
        return x + alpha * p, jnp.sqrt(jnp.sum(g * g))

    def cond(c):
        _, gnorm, k = c
        return (gnorm > tol * g0) & (k < max_steps)

    def body(c):
        x, _, k = c
        x_new, gnorm = step(x)
        return x_new, gnorm, k + 1

    x, gnorm, k = jax.lax.while_loop(cond, body, (x0, g0, jnp.asarray(0)))
    return x, k, gnorm


@partial(jax.custom_vjp, nondiff_argnums=(3, 4, 5, 6))
def _solve(x0, topo, theta, method, tol, max_steps, cg_steps):
    data = _prepare(topo, theta, method)
    return _gauss_newton(x0, topo, data, method, tol, max_steps, cg_steps)[0]


def _solve_fwd(x0, topo, theta, method, tol, max_steps, cg_steps):
    x = _solve(x0, topo, theta, method, tol, max_steps, cg_steps)
    return x, (x, topo, theta)


def _zeros_cotangent(tree):
    def z(a):
        a = jnp.asarray(a)
        if jnp.issubdtype(a.dtype, jnp.floating):
            return jnp.zeros_like(a)
        return np.zeros(a.shape, dtype=jax.dtypes.float0)

    return jax.tree.map(z, tree)


def _solve_bwd(method, tol, max_steps, cg_steps, res, x_bar):
    x, topo, theta = res
    data = _prepare(topo, theta, method)
    grad_x = lambda y, th: jax.grad(energy)(y, topo, _prepare(topo, th, method), method)
    hvp = lambda v: jax.jvp(lambda y: grad_x(y, theta), (x,), (v,))[1]
    u, _, _ = pcg(hvp, x_bar, _preconditioner(topo, data), 1e-8, 20 * cg_steps)
    _, pullback = jax.vjp(lambda th: grad_x(x, th), theta)
    (theta_bar,) = pullback(-u)
    return _zeros_cotangent(x), _zeros_cotangent(topo), theta_bar


_solve.defvjp(_solve_fwd, _solve_bwd)


def transfer_solve(topo: TransferTopology, V_source, fixed_positions, handle_targets, lam, *,
                   method: str = "mve", x0=None, tol: float = 1e-10, max_steps: int = 50,
                   cg_steps: int = 200) -> Float[Array, "n 3"]:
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
        λ.
    method : ``"mve"``, ``"lap"`` or ``"ncc"`` (the single solve (33)).
    x0 : (rows, 3), optional
        Initial guess (default: the source's unknown vertices where they are). Gradients do
        not flow into ``x0``: the minimiser does not depend on it.
    tol : float
        Stop when ``||∇E|| <= tol ||∇E(x0)||``.

    Returns
    -------
    (rows, 3) array; rows past the real unknowns are zero. Use :func:`unknown_rows` to slice.
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; use one of {METHODS}")
    theta = (jnp.asarray(V_source), jnp.asarray(fixed_positions), jnp.asarray(handle_targets), jnp.asarray(lam))
    if x0 is None:
        x0 = jnp.where(topo.rings.row_mask[:, None], theta[0][topo.unknown_ids], 0.0)
    x0 = jax.lax.stop_gradient(jnp.asarray(x0))
    return _solve(x0, topo, theta, method, float(tol), int(max_steps), int(cg_steps))


def unknown_rows(topo: TransferTopology, x):
    """The real (unpadded) rows of a :func:`transfer_solve` result (not jittable: sizes vary)."""
    return x[: int(np.asarray(topo.rings.row_mask).sum())]


def heightmap_source(V_flat, heights):
    """Source vertices of a height-map texture: the grid ``V_flat`` with ``z = heights.ravel()``."""
    return jnp.asarray(V_flat).at[:, 2].set(jnp.ravel(heights))
