"""Patch selection and a whole 128² transfer on large bases (issue 8, item 7).

Spot subdivided by midpoint subdivision (``igl.upsample``) to about 47k, 187k and 750k
vertices; the demo's patch (a geodesic disk of radius 0.35 on the flank) and the bundled
gravel at 128², MVE defaults. Times ``geodesic_disk_patch`` (median of 3) and one whole
``transfer`` with its stage timings. The patch grows with the base (the same geodesic disk),
so the solve's own size is capped by the texture (128²) but the base's patch is not.

Run: ``python benchmarks/large_base.py``; prints a table and rewrites its section of
RESULTS.md.
"""

from __future__ import annotations

import statistics
import time
import warnings

import jax

jax.config.update("jax_enable_x64", True)

import igl  # noqa: E402
import numpy as np  # noqa: E402

import gttjax  # noqa: E402
from gttjax.cli import DEMO_CENTER, DEMO_RADIUS, data_path  # noqa: E402
from gttjax.geometry import geodesic_disk_patch  # noqa: E402
from gttjax.pipeline import transfer  # noqa: E402
from gttjax.pipeline.texture import read_heightmap  # noqa: E402

from _common import fmt, machine, table, write_section  # noqa: E402


def main():
    V, F = gttjax.load_mesh(data_path("spot.obj"))
    heights = read_heightmap(data_path("gravel_160.png"))
    rows = []
    for level in range(5):
        if level:
            V, F = igl.upsample(V, F, 1)
        if level not in (0, 2, 3, 4):
            continue
        times = []
        for _ in range(3):
            t = time.perf_counter()
            patch = geodesic_disk_patch(V, F, np.array(DEMO_CENTER), DEMO_RADIUS)
            times.append(time.perf_counter() - t)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            t = time.perf_counter()
            result = transfer((V, F), patch, heights, resolution=128, height=0.025)
            total = time.perf_counter() - t
        st = result.report["timings"]
        q = result.report["quality"]
        rows.append([f"{V.shape[0]:,}", f"{patch.n_vertices:,}", fmt(statistics.median(times)), fmt(total),
                     fmt(st["patch"]), fmt(st["boundary"]), fmt(st["constraints"]), fmt(st["solve"]),
                     fmt(st["stitch"]), fmt(st["quality"]), q["flipped_faces"], q["self_intersections"]])
        print(rows[-1], flush=True)
    header = ["base vertices", "patch vertices", "geodesic_disk_patch (s)", "transfer (s)", "load+validate",
              "boundary", "disk maps + handles", "solve", "stitch", "quality", "folds", "self-int."]
    text = (f"## Large bases (`python benchmarks/large_base.py`)\n\n{machine()}. Spot subdivided with "
            "`igl.upsample`, the demo's patch and the bundled gravel at 128², MVE defaults; one transfer per "
            "row (the first row includes JIT compilation), patch selection median of 3.\n\n" + table(header, rows))
    print(text)
    write_section("large_base", text)


if __name__ == "__main__":
    main()
