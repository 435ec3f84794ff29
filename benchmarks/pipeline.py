"""Pipeline benchmark: `gttjax demo` and a 200x200 texture transfer on Spot, split by stage.

    python benchmarks/pipeline.py [--repeats 3]
    GTTJAX_FACTORIZATION=cholmod python benchmarks/pipeline.py   # its own section


Runs each transfer once to warm (compile), then times ``repeats`` runs and reports the
median of every stage of Algorithm 1 (patch, boundary, constraints, solve — itself split
into setup / compile / iterations — and stitch).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from unittest import mock

import numpy as np

from _common import fmt, machine, table, write_section
import gttjax
from gttjax.solvers import gauss_newton
from gttjax.cli import DEMO_CENTER, DEMO_RADIUS, data_path
from gttjax.geometry import geodesic_disk_patch
from gttjax.pipeline import transfer
from gttjax.pipeline.texture import read_heightmap

STAGES = ["patch", "boundary", "constraints", "solve", "stitch", "quality", "total"]


def _runs(kwargs, repeats):
    V, F = gttjax.load_mesh(data_path("spot.obj"))
    patch = geodesic_disk_patch(V, F, np.array(DEMO_CENTER), DEMO_RADIUS)
    heights = read_heightmap(data_path("gravel_160.png"))
    transfer((V, F), patch, heights, **kwargs)  # warm
    reports = [transfer((V, F), patch, heights, **kwargs).report for _ in range(repeats)]
    med = {s: statistics.median(r["timings"][s] for r in reports) for s in STAGES}
    solver = {s: statistics.median(r["solver_timings"][s] for r in reports) for s in ("setup", "compile", "solve")}
    return med, solver, reports[-1]


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()
    rows = []
    cases = {
        "demo defaults (128², height 0.025)": dict(resolution=128, height=0.025),
        "Spot, 200² gravel (height 0.025)": dict(resolution=200, height=0.025),
    }
    # The same rough case without the predicted-failure refresh (gauss_newton.PREDICTED_FAILURE:
    # an accurate solve first tries the factor in use however slowly its last solve converged).
    runs = [(name, kw, gauss_newton.PREDICTED_FAILURE) for name, kw in cases.items()]
    runs.append(("Spot, 200² gravel, no predicted-failure refresh", cases["Spot, 200² gravel (height 0.025)"],
                 float("inf")))
    for name, kw, predicted in runs:
        with mock.patch.object(gauss_newton, "PREDICTED_FAILURE", predicted):
            med, solver, rep = _runs(kw, args.repeats)
        rows.append([name, rep["texture_vertices"], rep["iterations"], sum(rep["cg_iterations"]),
                     rep["preconditioner_refreshes"]] + [fmt(med[s]) for s in STAGES] +
                    [fmt(solver["setup"]), fmt(solver["solve"])])
        print(rows[-1], flush=True)
    # A fresh process, twice: with an empty compilation cache (a first run), then with the
    # programs the first run kept (every later run of the command line).
    fresh = []
    with tempfile.TemporaryDirectory() as cache:
        env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
        env["GTTJAX_COMPILATION_CACHE"] = cache
        for _ in range(2):
            t = time.perf_counter()
            subprocess.run([sys.executable, "-m", "gttjax.cli", "demo", "-o", "/tmp/gttjax-bench-demo", "-q",
                            "--no-render"], check=True, env=env)
            fresh.append(time.perf_counter() - t)
    text = table(["case", "texture vertices", "GN iterations", "CG iterations", "refreshes"] +
                 [f"{s} (s)" for s in STAGES] +
                 ["solve: setup (s)", "solve: iterations (s)"], rows)
    note = (f"`gttjax demo --no-render` as a fresh process (imports, JIT compilation and all): {fresh[0]:.2f} s "
            f"the first time, {fresh[1]:.2f} s once the command line's compilation cache holds the programs of "
            "that first run (the Gauss-Newton step included; a process still traces and lowers each program "
            "to find it there).")
    print(text), print(note)
    # One section per factorisation backend: the default (SuperLU) and any optional one run with
    # GTTJAX_FACTORIZATION=..., side by side.
    from gttjax.solvers.cholesky import resolve_backend

    backend = resolve_backend()
    name, title = ("pipeline", "") if backend == "superlu" else (f"pipeline-{backend}", f", {backend} backend")
    write_section(name, f"## Pipeline{title} (`python benchmarks/pipeline.py`)\n\n{machine()}; warm (compiled), "
                  f"median of {args.repeats}. GTT-MVE on the demo patch of Spot (geodesic disk, radius "
                  f"{DEMO_RADIUS}), gravel height map resampled to the size shown. The solve stage's setup is "
                  f"the encoding and the sparse factorisation. *No predicted-failure refresh*: the same rough case with "
                  f"`gauss_newton.PREDICTED_FAILURE` = inf, so that an accurate solve first tries the factor in use "
                  f"(the behaviour before it), in the same run.\n\n{text}\n\n{note}\n")


if __name__ == "__main__":
    main()
