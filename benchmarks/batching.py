"""Throughput of batched differentiable solves: ``jax.vmap`` over 16 textures vs a Python loop.

    python benchmarks/batching.py [--size 64] [--batch 16] [--repeats 3]

Each member is GTT-MVE on an n x n quarter-cylinder texture (20% handles, λ = 1) with its own
heights (the base texture scaled by 0.5-1.5), solved by ``gttjax.differentiable.transfer_solve``
to its default tolerance. The loop calls one jitted solve per member; the batch is one jitted
``vmap`` of it. Under vmap the host preconditioner is applied to all members in one callback
per CG iteration and every member is factored in one callback; the while loop runs until
the slowest member has converged. Both are timed warm (compiled), medians of ``--repeats``.
The preconditioner applications per member (a CG iteration each) show the lockstep's extra
work; the last columns give the share of the wall time spent on the host (the factorisations
and the preconditioner's callbacks; the rest is the compiled JAX work).
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from _common import fmt, host_seconds, machine, median_time, table, write_section
from gttjax.solvers import host_call
from gttjax.differentiable import heightmap_source, transfer_solve, transfer_topology
from gttjax.examples import cylinder_problem

# The host side of every solve (factorisations and preconditioner applications), as gttjax
# times it (host_call.host_time), by the names of its host functions.
HOST = ("factor_differentiable", "preconditioner_apply")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--size", type=int, default=64)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()
    P = cylinder_problem(args.size, rate=20.0)
    topo = transfer_topology(P.F_source, len(P.V_source), P.fixed_ids, P.handle_ids)
    V_flat = jnp.asarray(P.V_source)
    scales = np.random.default_rng(0).uniform(0.5, 1.5, (args.batch, 1))
    batch = jnp.asarray(P.V_source[:, 2][None] * scales)
    fixed, targets = jnp.asarray(P.fixed_positions), jnp.asarray(P.handle_targets)

    def solve(h):
        x, info = transfer_solve(topo, heightmap_source(V_flat, h), fixed, targets, 1.0, return_info=True)
        return x, info.iterations, info.converged

    one = jax.jit(solve)
    many = jax.jit(jax.vmap(solve))

    def loop():
        outs = [one(h) for h in batch]
        jax.block_until_ready(outs)
        return outs

    def vmapped():
        return jax.block_until_ready(many(batch))

    loop()
    vmapped()  # compile both
    before = host_call.host_time()
    t_loop, outs = median_time(loop, args.repeats)
    middle = host_call.host_time()
    t_vmap, (xs, its, conv) = median_time(vmapped, args.repeats)
    after = host_call.host_time()
    host_loop = host_seconds(before, middle, HOST) / args.repeats
    host_vmap = host_seconds(middle, after, HOST) / args.repeats
    # Preconditioner applications (a CG iteration each, and any made for the start), counted by
    # their host calls: one per member and application in the loop; one per application for the
    # whole batch under vmap, whose members iterate in lockstep (each runs as many CG iterations
    # as the slowest member needs, step by step).
    applies = "preconditioner_apply"
    cg_loop = (middle[applies][0] - before.get(applies, (0, 0.0))[0]) / (args.repeats * args.batch)
    cg_vmap = (after[applies][0] - middle[applies][0]) / args.repeats
    looped = np.stack([np.asarray(o[0]) for o in outs])
    diff = float(np.abs(np.asarray(xs) - looped).max() / np.abs(looped).max())
    assert bool(np.all(conv)) and all(bool(o[2]) for o in outs)
    rows = [[f"{args.size}²", args.batch, fmt(t_loop), fmt(t_vmap), f"{t_loop / t_vmap:.2f}x",
             f"{int(min(o[1] for o in outs))}-{int(max(o[1] for o in outs))}", f"{int(np.max(its))}",
             f"{cg_loop:.1f}", f"{cg_vmap:.0f}", f"{diff:.1e}", f"{100 * host_loop / t_loop:.0f}%",
             f"{100 * host_vmap / t_vmap:.0f}%"]]
    text = table(["texture", "batch", "loop of jitted solves (s)", "jit(vmap) (s)", "throughput gain",
                  "GN iterations (loop)", "GN iterations (vmap, slowest)",
                  "preconditioner applications per member (loop, mean)", "(vmap, lockstep)", "max relative difference",
                  "host factor + preconditioner share (loop)", "(vmap)"], rows)
    print(text)
    write_section("batching", f"## Batched differentiable solves (`python benchmarks/batching.py`)\n\n"
                  f"{machine()}; warm, median of {args.repeats}.\n\n{text}\n")


if __name__ == "__main__":
    main()
