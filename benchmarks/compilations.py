"""How often a sweep of transfers compiles the Gauss-Newton step, under two bucket policies.

A process without a compilation cache (the two here have none) compiles the Gauss-Newton step
(``jit(_step)``) once per padded shape. The shapes are set by the texture's unknown rows, its fixed
(boundary) vertices and its faces. This script runs one sweep of GTT-MVE transfers on Spot
(the bundled gravel at several resolutions, geodesic disks of several radii around the demo's
centre) in two fresh processes:

* ``size buckets``: every count padded by ``size_bucket`` (4 buckets per octave; the fixed
  vertices with a minimum of 16), as before;
* ``row-set buckets`` (gttjax's): the fixed vertices padded to a power of two (at least 64,
  ``fixed_bucket``) and the faces to ``2 n_rows + n_fixed_bucket``
  (``DirichletLayout.face_bucket``), so only the row bucket (and the valence) tells sweeps
  apart.

It counts the step's compilations from JAX's compile log (``jax_log_compiles``) and their
seconds, and times the sweep. Same inputs, same results either way up to round-off.

Run: ``python benchmarks/compilations.py``; prints a table and rewrites its section of
RESULTS.md.
"""

from __future__ import annotations

import argparse
import json
import logging
import re
import subprocess
import sys
import time
import warnings
from pathlib import Path

RESOLUTIONS = (40, 48, 56, 64)
RADII = (0.3, 0.35)
POLICIES = ("size buckets", "row-set buckets")


def child(policy: str) -> dict:
    import jax

    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_log_compiles", True)
    import numpy as np

    import gttjax
    from gttjax.cli import DEMO_CENTER, data_path
    from gttjax.geometry import dirichlet, geodesic_disk_patch, size_bucket
    from gttjax.pipeline import transfer
    from gttjax.pipeline.texture import read_heightmap

    if policy == "size buckets":
        dirichlet.fixed_bucket = lambda n: size_bucket(n, minimum=16)
        dirichlet.DirichletLayout.face_bucket = property(lambda self: 0)  # pad_to_bucket's own size_bucket

    steps = []

    class Log(logging.Handler):
        def emit(self, record):
            m = re.search(r"Finished XLA compilation of jit\((\w+)\) in ([0-9.]+) sec", record.getMessage())
            if m and m.group(1) == "_step":
                steps.append(float(m.group(2)))

    logger = logging.getLogger("jax")
    logger.addHandler(Log())
    logger.propagate = False  # keep the compile log off the terminal
    V, F = gttjax.load_mesh(data_path("spot.obj"))
    gravel = read_heightmap(data_path("gravel_160.png"))
    rows, energies = [], []
    start = time.perf_counter()
    for radius in RADII:
        patch = geodesic_disk_patch(V, F, np.asarray(DEMO_CENTER), radius)
        for res in RESOLUTIONS:
            before = len(steps)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                r = transfer((V, F), patch, gravel, resolution=res, height=0.025)
            L = r.problem.layout
            rows.append((L.n_rows, L.n_fixed_bucket, len(steps) - before))
            energies.append(float(r.report["energy"][-1]))
    return {"seconds": time.perf_counter() - start, "steps": steps, "rows": rows, "energies": energies}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--child", choices=POLICIES)
    args = p.parse_args()
    if args.child:
        print(json.dumps(child(args.child)))
        return
    sys.path.insert(0, str(Path(__file__).parent))
    from _common import fmt, machine, table, write_section

    out = {}
    for policy in POLICIES:
        res = subprocess.run([sys.executable, __file__, "--child", policy], capture_output=True, text=True)
        if res.returncode != 0:
            raise SystemExit(f"{policy}: {res.stderr[-2000:]}")
        out[policy] = json.loads(res.stdout.strip().splitlines()[-1])
    base = out[POLICIES[0]]["energies"]
    rows = []
    for policy in POLICIES:
        o = out[policy]
        shapes = sorted({(r, f) for r, f, _ in o["rows"]})
        diff = max(abs(a - b) / abs(b) for a, b in zip(o["energies"], base))
        rows.append([policy, len(o["rows"]), len(o["steps"]), fmt(sum(o["steps"])), fmt(o["seconds"]),
                     " ".join(f"{r}/{f}" for r, f in shapes), f"{diff:.1e}"])
    header = ["policy", "transfers", "step compilations", "compiling the step (s)", "sweep (s)",
              "padded rows / fixed vertices", "largest relative energy difference"]
    body = "\n".join([
        "## Compilations of the Gauss-Newton step (`python benchmarks/compilations.py`)",
        "",
        f"{machine()}; each policy in a fresh process, XLA's default optimisation level. GTT-MVE on Spot, "
        f"geodesic disks of radius {', '.join(map(str, RADII))} around the demo's centre, the bundled gravel at "
        f"{', '.join(f'{r}²' for r in RESOLUTIONS)} (height 0.025), defaults otherwise; one sweep per policy. "
        "*size buckets*: the fixed vertices and the faces padded like the rows (4 buckets per octave), as before; "
        "*row-set buckets* (gttjax's): the fixed vertices to a power of two (at least 64) and the faces to "
        "2 n_rows + n_fixed_bucket. The energy column compares each transfer's final energy with the first "
        "policy's.",
        "",
        table(header, rows),
    ])
    print(body)
    write_section("compilations", body)


if __name__ == "__main__":
    main()
