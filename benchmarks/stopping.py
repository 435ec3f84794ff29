"""Where the default MVE solve stops on a rough texture, against the same solve run on.

For every case of ``benchmarks/quality.py`` with the bricks height map (the texture on which
the fold guard's solves are hardest), GTT-MVE at the defaults (tol 1e-4), and the same transfer
with tol 1e-10 and at most 200 Gauss-Newton iterations. Each row: the default's iterations,
stopping test, the line-search step factor of its last move (1: a full Gauss-Newton step),
how many of its moves were careful steps (:mod:`gttjax.solvers.gauss_newton`: a stop right
after a step cut below 1/8 does not count, and the next step is solved with the barrier's
whole curvature), its energy; the continued solve's iterations, stop and energy; the relative
energy difference; folded faces and crossings of both. A stop right after a step the line
search cut far short would be a stop because the step was cut, not at a minimum: the
continued solve shows how far above it the default's energy is. The same defaults with careful
steps off (``gauss_newton.BARRIER_ROUNDS = 0``: the rule before, which stopped there) run as
a third solve, for the before and after in one run.

Run: ``python benchmarks/stopping.py``; prints a table and rewrites its section of RESULTS.md.
"""

from __future__ import annotations

from unittest import mock

import jax

jax.config.update("jax_enable_x64", True)

from _common import fmt, machine, table, write_section  # noqa: E402
from quality import CASES, RESOLUTION, load_case, run, textures  # noqa: E402

from gttjax.solvers import gauss_newton  # noqa: E402


def without_careful_steps(*args, **kw):
    with mock.patch.object(gauss_newton, "BARRIER_ROUNDS", 0):
        return run(*args, **kw)


def main():
    bricks = textures()["bricks (skimage)"]
    rows = []
    for label, mesh, centre, radius in CASES:
        V, F, patch = load_case(mesh, centre, radius)
        default, t0 = run(V, F, patch, bricks, resolution=RESOLUTION)
        longer, t1 = run(V, F, patch, bricks, resolution=RESOLUTION, tol=1e-10, max_iterations=200)
        before, t2 = without_careful_steps(V, F, patch, bricks, resolution=RESOLUTION)
        a, b, c = default.report, longer.report, before.report
        E0, E1, E2 = a["energy"][-1], b["energy"][-1], c["energy"][-1]
        h = default.solve.history
        rows.append([label, a["iterations"], a["reason"], f"{h['alpha'][-1]:.3g}", sum(h["careful"]), f"{E0:.6g}",
                     b["iterations"], b["reason"] if b["converged"] else f"{b['reason']} (not converged)",
                     f"{E1:.6g}", f"{(E1 - E0) / E0:+.2e}",
                     f"{a['quality']['flipped_faces']} / {a['quality']['self_intersections']}",
                     f"{b['quality']['flipped_faces']} / {b['quality']['self_intersections']}", fmt(t0), fmt(t1),
                     c["iterations"], f"{before.solve.history['alpha'][-1]:.3g}", f"{(E1 - E2) / E2:+.2e}",
                     f"{c['quality']['flipped_faces']} / {c['quality']['self_intersections']}", fmt(t2)])
        print(rows[-1], flush=True)
    header = ["case", "its (default)", "stop", "last step factor", "careful moves", "energy", "its (tol 1e-10)",
              "stop (tol 1e-10)",
              "energy (tol 1e-10)", "relative difference", "folds / crossings (default)",
              "folds / crossings (tol 1e-10)", "time (s)", "time, tol 1e-10 (s)", "its (careful off)",
              "last step factor (careful off)", "relative difference (careful off)",
              "folds / crossings (careful off)", "time, careful off (s)"]
    text = (f"## Where the default solve stops (`python benchmarks/stopping.py`)\n\n{machine()}. Every case of "
            f"quality.py with the bricks height map at {RESOLUTION}², GTT-MVE at the defaults (tol 1e-4) and the "
            "same transfer with tol 1e-10 and at most 200 iterations. *Last step factor*: the line search's "
            "step length on the default's last move (1: a full Gauss-Newton step). *Careful moves*: the "
            "default's moves solved as careful steps, after a stop that a step cut below 1/8 would have made "
            "(such a stop does not count). *Careful off*: the defaults with careful steps off (the rule "
            "before), its relative difference also against the tol 1e-10 solve.\n\n" + table(header, rows))
    print(text)
    write_section("stopping", text)


if __name__ == "__main__":
    main()
