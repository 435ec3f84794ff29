"""Jacobian benchmark: assembly cost, matvec cost and Gauss-Newton convergence per model.

For n x n height maps on a quarter cylinder (20% handles, λ = 1) it measures, warm:
the time to assemble the blocks of each Jacobian (Prop. 6.1 closed form, full closed form,
frozen autodiff, full autodiff), the time of one ``J v`` + ``Jᵀ u`` pair, and Gauss-Newton
iterations and wall time to the stopping rule (43) at 1e-8 with each Jacobian model.

    python benchmarks/jacobian.py [--sizes 50 100 200 300] [--repeats 3]

Prints a table, rewrites its section of benchmarks/RESULTS.md and saves jacobian.png.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from _common import cylinder, fmt, machine, median_time, table, write_section
from gttjax.models import initial_guess, mve_model, solve_mve
from gttjax.solvers import mve_system as mv
from gttjax.solvers._compile import call

ASSEMBLIES = [("Prop. 6.1 (closed form)", "frozen", "analytic"), ("full (closed form)", "full", "analytic"),
              ("frozen (autodiff)", "frozen", "autodiff"), ("full (autodiff)", "full", "autodiff")]
MODELS = ["full", "frozen", "block-diagonal"]


def _blocks(x, system, jacobian, assembly):
    V = mv.full_vertices(x, system)
    return mv.jacobian_blocks(V, system.rings, system.w, system.b, jacobian, assembly)


_blocks_jit = jax.jit(_blocks, static_argnames=("jacobian", "assembly"))


def _pair(J, Jt, v):
    return J.rmv(J.mv(v), Jt)


_pair_jit = jax.jit(_pair)


def run(sizes, repeats):
    rows, plot = [], {}
    for n in sizes:
        P, prob = cylinder(n)
        model = mve_model(prob)
        x = jnp.asarray(prob.layout.pad_unknowns(initial_guess(model, "linearized")))
        row = [f"{n}²", prob.n_unknown]
        for _, jac, asm in ASSEMBLIES:
            fn = lambda: jax.block_until_ready(call(_blocks_jit, x, model.system, jacobian=jac, assembly=asm))
            fn()
            row.append(fmt(median_time(fn, repeats)[0] * 1e3))
        lin = call(mv.linearize_jit, x, model.system, jacobian="full", assembly="analytic")[0]
        J, Jt = lin.J, lin.Jt
        v = jnp.ones_like(x)
        pair = lambda: jax.block_until_ready(call(_pair_jit, J, Jt, v))
        pair()
        row.append(fmt(median_time(pair, repeats)[0] * 1e3))
        for jac in MODELS:
            solve_mve(prob, jacobian=jac, tol=1e-8, max_iterations=60)  # warm
            t, res = median_time(lambda: solve_mve(prob, jacobian=jac, tol=1e-8, max_iterations=60), repeats)
            row.append(f"{res.iterations} / {fmt(t)} s" + ("" if res.converged else f" (not converged: {res.reason})"))
            plot.setdefault(jac, []).append((n, t, res.history["energy"]))
        rows.append(row)
        print(row, flush=True)
    header = ["texture", "unknowns"] + [f"assemble {a[0]} (ms)" for a in ASSEMBLIES] + ["J v + Jᵀu (ms)"] + \
             [f"GN {m}: iterations / time" for m in MODELS]
    return header, rows, plot


def rough_texture(repeats, resolution=80, height=0.03):
    """The same models on a rough real texture: gravel on the demo patch of Spot."""
    import gttjax
    from gttjax.cli import DEMO_CENTER, DEMO_RADIUS, data_path
    from gttjax.geometry import geodesic_disk_patch
    from gttjax.pipeline import transfer
    from gttjax.pipeline.texture import read_heightmap

    V, F = gttjax.load_mesh(data_path("spot.obj"))
    patch = geodesic_disk_patch(V, F, np.array(DEMO_CENTER), DEMO_RADIUS)
    heights = read_heightmap(data_path("gravel_160.png"))
    prob = transfer((V, F), patch, heights, method="lap", resolution=resolution, height=height).problem
    row = [f"gravel {resolution}² on Spot (height {height})", prob.n_unknown]
    for jac in MODELS:
        solve_mve(prob, jacobian=jac, max_iterations=40)  # warm
        t, res = median_time(lambda: solve_mve(prob, jacobian=jac, max_iterations=40), repeats)
        row.append(f"{res.iterations} / {fmt(t)} s, J = {res.energy:.4g}" +
                   ("" if res.converged else f" (not converged: {res.reason})"))
        print(row, flush=True)
    return table(["texture", "unknowns"] + [f"GN {m}: iterations / time / energy" for m in MODELS], [row])


def save_plot(plot, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    for jac, pts in plot.items():
        a.loglog([p[0] ** 2 for p in pts], [p[1] for p in pts], "o-", label=jac)
        n, _, E = pts[-1]
        E = np.asarray(E)
        b.semilogy(np.arange(E.size), (E - E.min()) / E.min() + 1e-16, "o-", label=f"{jac} ({n}²)")
    a.set_xlabel("texture vertices")
    a.set_ylabel("Gauss-Newton wall time to rule (43) at 1e-8 (s)")
    a.legend()
    a.grid(True, which="both", alpha=0.3)
    b.set_xlabel("Gauss-Newton iteration")
    b.set_ylabel("(J - J_min) / J_min")
    b.legend()
    b.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", type=int, nargs="+", default=[50, 100, 200, 300])
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()
    header, rows, plot = run(args.sizes, args.repeats)
    text = table(header, rows)
    print(text)
    rough = rough_texture(1)
    print(rough)
    png = Path(__file__).with_name("jacobian.png")
    save_plot(plot, png)
    write_section("jacobian", f"## Jacobians (`python benchmarks/jacobian.py`)\n\n{machine()}; float64, warm "
                  f"(compiled), median of {args.repeats}. Height maps on a quarter cylinder, 20% handles, "
                  f"λ = 1, initial guess `linearized`, our Gauss-Newton with CHOLMOD-preconditioned CG.\n\n"
                  f"{text}\n\n![Jacobian models](jacobian.png)\n\nOn a rough real texture the models part ways "
                  f"(one run each, rule (43) at its default 1e-4, at most 40 iterations): the frozen (Prop. 6.1) "
                  f"and block-diagonal models omit the normals' derivative, which the steep gravel makes large: "
                  f"their steps stop lowering the energy short of the full model's minimum, and the solve "
                  f"says so: where an exact Gauss-Newton step would still gain more than tol x J "
                  f"(½ ∇Jᵀ M⁻¹ ∇J, M the preconditioner) it ends \"stalled\", not converged.\n\n{rough}\n")


if __name__ == "__main__":
    main()
