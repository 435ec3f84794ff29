"""The paper's Example 4 (§7.4, Fig. 10-11): GTT-MVE performance over textures, sizes, patches.

    python benchmarks/paper_example4.py [--sizes 100 200 300] [--repeats 1]

* **Performance (Fig. 11).** Four height maps — the bundled gravel, the USGS terrain (rough
  and smooth relief of real data), scikit-image's bricks, and a smooth synthetic bump field —
  at ``--sizes`` (longer side) on three patches (Spot's demo patch, a geodesic disk on the
  unit sphere, one on the torus), relief 2% of the patch diameter, GTT-MVE at the pipeline's
  defaults (tol 1e-4, fold guard on): texture vertices, total time, Gauss-Newton iterations,
  final energy, whether the fold guard was needed, folded faces, crossing pairs.
* **Convergence (Fig. 10).** On Spot's demo patch at the middle size, each texture's problem
  solved again from ``V⁽⁰⁾`` = the texture's own (rigidly placed) position (``init="source"``),
  the paper's energy (26) without the fold guard, tolerance 1e-8: ``J₃(V)`` per iteration,
  plotted in ``docs/paper_example4.png``.

Writes the ``paper4`` section of ``benchmarks/RESULTS.md``.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
import warnings
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from _common import fmt, machine, table, write_section  # noqa: E402
from gttjax.examples import bumpy_heights  # noqa: E402
from gttjax.geometry import geodesic_disk_patch  # noqa: E402
from gttjax.models import solve_mve  # noqa: E402
from gttjax.pipeline import transfer  # noqa: E402
from paper_examples import BASES  # noqa: E402
from quality import textures as quality_textures  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def textures():
    """``benchmarks/quality.py``'s real height maps and a smooth synthetic bump field."""
    return {**quality_textures(), "smooth bumps": bumpy_heights(256, amplitude=1.0, seed=0)}


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", type=int, nargs="+", default=[100, 200, 300])
    p.add_argument("--repeats", type=int, default=1, help="timed runs per row (median), after one warm-up")
    args = p.parse_args()
    tex = textures()
    rows, kept = [], {}
    for base in ("spot (free-form)", "sphere", "torus"):
        make, centre, radius = BASES[base]
        V, F = make()
        patch = geodesic_disk_patch(V, F, centre, radius)
        for tname, h in tex.items():
            for size in args.sizes:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    run = lambda: transfer((V, F), patch, h, resolution=size, height=0.02)  # noqa: E731
                    if size == args.sizes[0]:
                        run()  # compile this texture's bucket once
                    times, result = [], None
                    for _ in range(args.repeats):
                        t = time.perf_counter()
                        result = run()
                        times.append(time.perf_counter() - t)
                r, q = result.report, result.quality
                guard = r["fold_guard"]
                rows.append([base, tname, f"{size}²", r["texture_vertices"], fmt(float(np.median(times))),
                             r["iterations"], fmt(result.solve.energy, 6), "yes" if r["converged"] else "no",
                             "yes" if guard.get("used") else "no", q["flipped_faces"], q["self_intersections"]])
                print(" | ".join(str(c) for c in rows[-1]), flush=True)
                if base == "spot (free-form)" and size == args.sizes[len(args.sizes) // 2]:
                    kept[tname] = result

    # Fig. 10: J3 from the texture's own position, tol 1e-8.
    conv_rows, curves = [], {}
    for tname, result in kept.items():
        t = time.perf_counter()
        problem = dataclasses.replace(result.problem, guard=None)  # J3: the paper's energy (26)
        res = solve_mve(problem, init="source", tol=1e-8, max_iterations=200)
        el = time.perf_counter() - t
        curves[tname] = res.history["energy"]
        conv_rows.append([tname, res.iterations, fmt(res.history["energy"][0], 4), fmt(res.energy, 10), res.reason,
                          fmt(el)])
        print(conv_rows[-1], flush=True)
    _plot(curves, args.sizes[len(args.sizes) // 2])

    header = ["base", "texture", "size", "texture vertices", "time (s)", "GN iterations", "final J", "converged",
              "guard used", "folded faces", "crossing pairs"]
    body = (f"## The paper's Example 4: GTT-MVE performance (`python benchmarks/paper_example4.py`)\n\n"
            f"{machine()}; pipeline defaults (tol 1e-4, fold guard on, used only where the paper's energy folds), "
            f"relief 2% of the patch diameter, one warm-up per texture, median of {args.repeats} timed run(s). "
            "Time is the whole transfer (patch to quality report).\n\n" + table(header, rows)
            + "\n\n### Convergence of J₃ from the texture's own position, tol 1e-8 (Fig. 10)\n\n"
            f"Spot's demo patch, {args.sizes[len(args.sizes) // 2]}², `init=\"source\"`, the paper's energy "
            "(26) without the fold guard, so that J is J₃.\n\n![J3 per iteration](../docs/paper_example4.png)\n\n"
            + table(["texture", "iterations", "J at V⁽⁰⁾", "final J", "stop", "time (s)"], conv_rows) + "\n")
    print(body)
    write_section("paper4", body)


def _plot(curves, size):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for tname, energy in curves.items():
        ax.semilogy(energy, "o-", ms=3, label=tname)
    ax.set_xlabel("Gauss-Newton iteration")
    ax.set_ylabel("J₃(V)")
    ax.set_title(f"GTT-MVE from the texture's own position, {size}², tol 1e-8", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    out = ROOT / "docs" / "paper_example4.png"
    fig.savefig(out, dpi=110)
    print("wrote", out)


if __name__ == "__main__":
    main()
