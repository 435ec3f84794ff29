"""Where the time of a warm 300x300 GTT-MVE solve goes (cProfile of one solve, by component).

    python benchmarks/profile_mve.py [--size 300]
"""

from __future__ import annotations

import argparse
import cProfile
import pstats

from _common import cylinder, fmt, host_seconds, machine, table, write_section
from gttjax.models import solve_mve
from gttjax.solvers import host_call

# Host calls run on XLA's threads, which cProfile does not see: gttjax times them itself
# (host_call.host_time), by the name each host function is registered under.
HOST = {"apply": ("preconditioner_apply",),
        "refresh": ("factor_gauss_newton_matrix_double", "factor_gauss_newton_matrix_single")}


COMPONENTS = {
    "set-up (`mve_model`: encoding, checks, weight matrix, factorisation)": ("models.py", "mve_model"),
    "  CHOLMOD symbolic analysis": ("~", "<built-in method cvxopt.cholmod.symbolic>"),
    "  CHOLMOD numeric factorisation": ("~", "<built-in method cvxopt.cholmod.numeric>"),
    "Gauss-Newton loop (`gauss_newton.solve`)": ("gauss_newton.py", "solve"),
    "  compiled optimistix steps (linearise, CG, line search)": ("equinox/_jit.py", "__call__"),
    "    preconditioner applications (host call)": ("host", "apply"),
    "    Gauss-Newton matrix refreshes (host call: assemble + factor)": ("host", "refresh"),
}


def main():
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--size", type=int, default=300)
    args = p.parse_args()
    _, prob = cylinder(args.size)
    solve_mve(prob, tol=1e-8)  # warm: compile
    before = host_call.host_time()
    prof = cProfile.Profile()
    prof.enable()
    res = solve_mve(prob, tol=1e-8)
    prof.disable()
    after = host_call.host_time()
    stats = pstats.Stats(prof).stats
    total = res.timings["total"]
    rows = []
    for label, (file, func) in COMPONENTS.items():
        if file == "host":
            cum = host_seconds(before, after, HOST[func])
        else:
            cum = sum(v[3] for (f, _, name), v in stats.items() if name == func and (file == "~" or f.endswith(file)))
        rows.append([label, fmt(cum), f"{100 * cum / total:.0f}%"])
    text = table(["component", "seconds", "share of the solve"], rows)
    note = (f"Total {total:.2f} s (setup {res.timings['setup']:.2f} s, iterations {res.timings['solve']:.2f} s), "
            f"{res.iterations} Gauss-Newton iterations, {sum(res.history['cg_iterations'])} CG iterations in all. "
            "Indented rows are part of the row above them; the host calls run on XLA's threads and are "
            "timed by gttjax itself (`host_call.host_time`; cProfile sees only the main thread).")
    print(text), print(note)
    write_section("profile", f"## Where a {args.size}² GTT-MVE solve spends its time (`python benchmarks/profile_mve.py`)\n\n"
                  f"{machine()}; warm, one profiled solve (cProfile adds some overhead).\n\n{text}\n\n{note}\n")


if __name__ == "__main__":
    main()
