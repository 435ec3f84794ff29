"""``vmap`` against a loop on XLA:CPU: batched one-ring gathers, and the MVE residual's derivatives.

    python benchmarks/batched_gather.py [--size 64] [--batch 16] [--repeats 40]

``benchmarks/batching.py`` finds ``jax.vmap`` of 16 solves slower than a Python loop over
them. This measures two kinds of work a solve repeats, on the one-rings of an n x n
texture (``gttjax.examples.cylinder_problem``), for ``--batch`` members:

* *one-ring product*: ``r = v - Σ_j w_ij v_j`` gathered over each vertex's ring and its
  transpose scattered back (``(I - W)ᵀ(I - W) v``: the flat texture's Gauss-Newton product, the
  gather/scatter pattern of every descriptor kernel and of their derivatives);
* *MVE residual, JVP + VJP*: ``Jᵀ(J v)`` of :func:`gttjax.differentiable.transfer_solve`'s MVE
  residual at a member's start (the normal-equation product of its CG, the encoding made
  beforehand; the residual's primal is recomputed at each call), through ``jax.jvp`` and
  ``jax.vjp``.

Each is timed as a loop of one jitted call per member and as one jitted ``vmap`` (whose arrays
carry the batch as their leading axis, so that a gathered row is ``batch`` pieces far apart in
memory); the one-ring product also written by hand with the batch as the minor axis (``(n, 3,
batch)``: a gathered row is one contiguous block), and as ``vmap`` would run it with a
batching rule that gathers and scatters in that layout (transposes around them). Medians of
``--repeats`` warm calls, the cases taken in turn (one call of each per round); the last
column is per-member throughput against the loop.
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

from _common import fmt, machine, table, write_section
import gttjax.differentiable as differentiable
from gttjax.differentiable import heightmap_source, transfer_topology
from gttjax.examples import cylinder_problem


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--size", type=int, default=64)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--repeats", type=int, default=40)
    args = p.parse_args()
    B = args.batch
    P = cylinder_problem(args.size, rate=20.0)
    topo = transfer_topology(P.F_source, len(P.V_source), P.fixed_ids, P.handle_ids)
    rings = topo.rings
    rows = rings.neighbors.shape[0]
    nbr = jnp.minimum(rings.neighbors, rows - 1)  # fixed neighbours folded onto a row: the pattern is what counts
    mask = rings.mask & (rings.neighbors < rows)
    w = jnp.where(mask, 1.0, 0.0) / jnp.maximum(jnp.sum(mask, axis=1, keepdims=True), 1)
    rng = np.random.default_rng(0)
    V = jnp.asarray(rng.standard_normal((B, rows, 3)))

    def ring(v):  # (rows, 3)
        r = v - jnp.einsum("nd,ndk->nk", w, v[nbr])
        return r - jnp.zeros_like(v).at[nbr].add(w[..., None] * r[:, None, :])

    def ring_minor(vt):  # (rows, 3, B): the batch as the minor axis
        r = vt - jnp.einsum("nd,ndkb->nkb", w, vt[nbr])
        return r - jnp.zeros_like(vt).at[nbr].add(w[..., None, None] * r[:, None])

    def ring_rule(v):  # (B, rows, 3): vmap's layout outside, gathers and scatters in (rows, B, 3)
        g = jnp.moveaxis(jnp.moveaxis(v, 0, 1)[nbr], 2, 0)  # (B, rows, D, 3)
        r = v - jnp.einsum("nd,bndk->bnk", w, g)
        s = jnp.moveaxis(w[None, ..., None] * r[:, :, None, :], 0, 2)  # (rows, D, B, 3)
        return r - jnp.moveaxis(jnp.zeros((rows, B, 3), v.dtype).at[nbr].add(s), 1, 0)

    one, many = jax.jit(ring), jax.jit(jax.vmap(ring))
    minor, rule = jax.jit(ring_minor), jax.jit(ring_rule)
    Vt = jnp.moveaxis(V, 0, -1)
    ref = many(V)
    assert np.allclose(np.moveaxis(np.asarray(minor(Vt)), -1, 0), ref) and np.allclose(rule(V), ref)
    assert np.allclose(np.stack([one(v) for v in V]), ref)

    # The MVE residual of transfer_solve at each member's start (heights scaled 0.5-1.5).
    V_flat = jnp.asarray(P.V_source)
    heights = jnp.asarray(P.V_source[:, 2][None] * rng.uniform(0.5, 1.5, (B, 1)))
    fixed, targets = jnp.asarray(P.fixed_positions), jnp.asarray(P.handle_targets)
    d = jnp.asarray(rng.standard_normal((rows, 3))) * rings.row_mask[:, None]

    def start(h):  # a member's encoded problem and start (not timed)
        theta = (heightmap_source(V_flat, h), fixed, targets, jnp.asarray(1.0), None)
        return differentiable._prepare(topo, theta, "mve"), jnp.where(rings.row_mask[:, None],
                                                                     theta[0][topo.unknown_ids], 0.0)

    def normal_product(data, x):
        def f(y):
            return differentiable._residuals(y, topo, data, "mve")

        Jd = jax.jvp(f, (x,), (d,))[1]
        return jax.vjp(f, x)[1](Jd)[0]

    members = [jax.jit(start)(h) for h in heights]
    stacked = jax.jit(jax.vmap(start))(heights)
    mone, mmany = jax.jit(normal_product), jax.jit(jax.vmap(normal_product))
    np.testing.assert_allclose(np.stack([mone(*m) for m in members]), mmany(*stacked), rtol=1e-9, atol=1e-12)

    cases = [
        ("one-ring product", "loop of jitted calls", lambda: [one(v) for v in V]),
        ("one-ring product", "jit(vmap) (batch-major gathers)", lambda: many(V)),
        ("one-ring product", "batch as the minor axis, by hand", lambda: minor(Vt)),
        ("one-ring product", "vmap layout, gathers and scatters batch-minor", lambda: rule(V)),
        ("MVE residual, JVP + VJP", "loop of jitted calls", lambda: [mone(*m) for m in members]),
        ("MVE residual, JVP + VJP", "jit(vmap) (batch-major gathers)", lambda: mmany(*stacked)),
    ]
    # Round robin (every case once per round, medians over the rounds): a slow spell of this
    # shared machine then falls on every case alike.
    samples = {(k, how): [] for k, how, _ in cases}
    for _, _, fn in cases:
        jax.block_until_ready(fn())
    for _ in range(args.repeats):
        for k, how, fn in cases:
            t0 = time.perf_counter()
            jax.block_until_ready(fn())
            samples[(k, how)].append(time.perf_counter() - t0)
    times = {key: statistics.median(v) for key, v in samples.items()}
    out = []
    for k, how, _ in cases:
        t = times[(k, how)]
        loop = times[(k, "loop of jitted calls")]
        out.append([k, how, fmt(1e3 * t), fmt(1e3 * t / B), f"{loop / t:.2f}x"])
    text = table(["kernel", "how", f"{B} members (ms)", "per member (ms)", "throughput vs loop"], out)
    print(text)
    write_section("batched_gather", f"## Batched gathers on XLA:CPU (`python benchmarks/batched_gather.py`)\n\n"
                  f"{machine()}; {args.size}² texture ({rows} rows in its size bucket, rings of up to "
                  f"{rings.neighbors.shape[1]}), {B} members, float64, warm, medians of {args.repeats} rounds.\n\n"
                  f"{text}\n")


if __name__ == "__main__":
    main()
