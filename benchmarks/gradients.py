"""Gradient benchmark: implicit gradient vs forward solve, and batch throughput.

* For n x n height maps on a quarter cylinder (20% handles, λ = 1): wall time of the jitted
  forward solve ``x*(θ)`` and of ``jax.grad`` of a loss of ``x*`` with respect to the heights,
  the handle targets, the boundary and λ together (one adjoint solve), warm, median.
* Batch throughput: ``jax.vmap`` over 1, 4, 16 textures of 64 x 64, solves per second.

Each row twice, with the solve's residual as it is (``"block"``: its JVP in the unknowns the
block-sparse one-ring Jacobian, :func:`gttjax.solvers.gauss_newton.differentiable_residual`)
and with the plain residual that autodiff linearises (``"autodiff"``, what
``transfer_solve`` used before), in the same run.

    python benchmarks/gradients.py [--sizes 100 200] [--batches 1 4 16] [--repeats 3]
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from _common import fmt, machine, median_time, table, write_section
import gttjax.differentiable as differentiable
from gttjax.differentiable import heightmap_source, transfer_solve, transfer_topology
from gttjax.examples import cylinder_problem


BLOCK = differentiable._RESIDUAL_FNS["mve"]
RESIDUALS = {"autodiff": differentiable._plain_residual_fn("mve"), "block": BLOCK}


def use(residual):
    """Make ``transfer_solve``'s MVE solves use ``residual`` (traces and compilations dropped)."""
    differentiable._RESIDUAL_FNS["mve"] = RESIDUALS[residual]
    jax.clear_caches()


def _setup(n):
    P = cylinder_problem(n, rate=20.0)
    topo = transfer_topology(P.F_source, len(P.V_source), P.fixed_ids, P.handle_ids)
    return P, topo


def gradient_vs_forward(sizes, repeats):
    rows = []
    for n, residual in [(n, r) for n in sizes for r in RESIDUALS]:
        use(residual)
        P, topo = _setup(n)
        V_flat = jnp.asarray(P.V_source)
        heights = V_flat[:, 2]
        target = jnp.asarray(np.random.default_rng(0).standard_normal((topo.rings.row_mask.shape[0], 3)))

        def loss(h, fixed, targets, lam):
            x = transfer_solve(topo, heightmap_source(V_flat, h), fixed, targets, lam, tol=1e-10)
            return jnp.sum((x - target) ** 2)

        args = (heights, jnp.asarray(P.fixed_positions), jnp.asarray(P.handle_targets), jnp.asarray(1.0))
        fwd = jax.jit(loss)
        grad = jax.jit(jax.grad(loss, argnums=(0, 1, 2, 3)))
        jax.block_until_ready(fwd(*args))
        jax.block_until_ready(grad(*args))
        t_f, _ = median_time(lambda: jax.block_until_ready(fwd(*args)), repeats)
        t_g, _ = median_time(lambda: jax.block_until_ready(grad(*args)), repeats)
        rows.append([f"{n}²", residual, fmt(t_f), fmt(t_g), fmt(t_g / t_f)])
        print(rows[-1], flush=True)
    return rows


def batch_throughput(batches, repeats, n=64):
    P, topo = _setup(n)
    V_flat = jnp.asarray(P.V_source)
    rng = np.random.default_rng(1)

    def solve(h):
        return transfer_solve(topo, heightmap_source(V_flat, h), P.fixed_positions, P.handle_targets, 1.0, tol=1e-8)

    rows = []
    for b, residual in [(b, r) for b in batches for r in RESIDUALS]:
        use(residual)
        batched = jax.jit(jax.vmap(solve))
        hs = jnp.asarray(V_flat[:, 2][None] * rng.uniform(0.5, 1.5, (b, 1)))
        jax.block_until_ready(batched(hs))
        t, _ = median_time(lambda: jax.block_until_ready(batched(hs)), repeats)
        rows.append([b, f"{n}²", residual, fmt(t), fmt(b / t)])
        print(rows[-1], flush=True)
    return rows


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", type=int, nargs="+", default=[100, 200])
    p.add_argument("--batches", type=int, nargs="+", default=[1, 4, 16])
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()
    g = table(["texture", "residual", "forward (s)", "gradient, 4 inputs (s)", "gradient / forward"],
              gradient_vs_forward(args.sizes, args.repeats))
    b = table(["batch", "texture", "residual", "wall time (s)", "solves / s"],
              batch_throughput(args.batches, args.repeats))
    use("block")
    print(g), print(b)
    write_section("gradients", f"## Gradients (`python benchmarks/gradients.py`)\n\n{machine()}; float64, "
                  f"jitted, warm, median of {args.repeats}. `gttjax.differentiable.transfer_solve` (GTT-MVE, "
                  f"tol 1e-10), quarter-cylinder height maps, 20% handles, λ = 1. The gradient is taken with "
                  f"respect to heights, handle targets, boundary and λ at once (one forward solve plus one "
                  f"adjoint solve). *block*: the solve's residual (its JVP in the unknowns the block-sparse "
                  f"one-ring Jacobian, the default); *autodiff*: the plain residual, which autodiff "
                  f"linearises (the default before commit ef3a774), in the same run.\n\n{g}\n\nBatch throughput (`jax.vmap`, tol 1e-8):\n\n{b}\n")


if __name__ == "__main__":
    main()
