"""Peak memory of a whole transfer against the texture's size: the basis of gttjax's memory check.

    python benchmarks/memory.py [--resolutions 100 200 400]

Each case is a fresh process: GTT-MVE on the demo patch of Spot with the bundled gravel map
resampled to the resolution shown (height 0.025). It reports the process's peak resident
memory (``ru_maxrss``) before the transfer (imports, mesh, patch) and after it, and fits
``peak ≈ base + per_vertex · texture vertices`` over the cases (least squares). The constants
``BASE_BYTES`` and ``BYTES_PER_TEXTURE_VERTEX`` in ``gttjax/pipeline/texture.py`` come from this.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

import numpy as np

from _common import machine, table, write_section

CHILD = r"""
import json, resource, sys, warnings
import jax, numpy as np
jax.config.update("jax_enable_x64", True)
import gttjax
from gttjax.cli import DEMO_CENTER, DEMO_RADIUS, data_path
from gttjax.geometry import geodesic_disk_patch
from gttjax.pipeline import transfer
from gttjax.pipeline.texture import read_heightmap
V, F = gttjax.load_mesh(data_path("spot.obj"))
patch = geodesic_disk_patch(V, F, np.array(DEMO_CENTER), DEMO_RADIUS)
heights = read_heightmap(data_path("gravel_160.png"))
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
warnings.simplefilter("ignore")
r = transfer((V, F), patch, heights, resolution=int(sys.argv[1]), height=0.025)
after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print(json.dumps({"n": r.report["texture_vertices"], "before": before, "after": after}))
"""


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--resolutions", type=int, nargs="+", default=[100, 200, 400])
    args = p.parse_args()
    rows, ns, peaks = [], [], []
    for res in args.resolutions:
        env = {"GTTJAX_MEMORY_CHECK": "0", "PATH": "/usr/bin:/bin", "JAX_PLATFORMS": "cpu"}
        import os

        env.update({k: v for k, v in os.environ.items() if k.startswith(("GTTJAX_FACTORIZATION", "HOME"))})
        out = subprocess.run([sys.executable, "-c", CHILD, str(res)], capture_output=True, text=True, check=True,
                             env=env)
        d = json.loads(out.stdout.strip().splitlines()[-1])
        ns.append(d["n"])
        peaks.append(d["after"])
        rows.append([f"{res}²", d["n"], f"{d['before'] / 1e9:.2f}", f"{d['after'] / 1e9:.2f}",
                     f"{(d['after'] - d['before']) / d['n'] / 1e3:.1f}"])
        print(rows[-1], flush=True)
    A = np.column_stack([np.ones(len(ns)), ns])
    (base, per), *_ = np.linalg.lstsq(A, np.asarray(peaks, dtype=float), rcond=None)
    text = table(["texture", "texture vertices", "peak before the transfer (GB)", "peak after (GB)",
                  "growth per texture vertex (kB)"], rows)
    fit = f"Least-squares fit: peak ≈ {base / 1e9:.2f} GB + {per / 1e3:.1f} kB × texture vertices."
    print(text)
    print(fit)
    write_section("memory", f"## Peak memory of a transfer (`python benchmarks/memory.py`)\n\n{machine()}; "
                  f"GTT-MVE, Spot's demo patch, bundled gravel, one fresh process per row.\n\n{text}\n\n{fit}\n")


if __name__ == "__main__":
    main()
