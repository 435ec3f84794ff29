"""Patch selection and a whole 128² transfer on large bases (issue 8, item 7).

Spot subdivided by midpoint subdivision (``igl.upsample``) to about 47k, 187k and 750k
vertices with the demo's patch (a geodesic disk of radius 0.35 on the flank), and Fertility
(a scan) subdivided to 1.15M vertices with the patch of ``benchmarks/quality.py`` (radius 8%
of its size around its highest point); the bundled gravel at 128², MVE defaults. Times
``geodesic_disk_patch`` (median of 3) and ``transfer`` twice: the first call is the one a
fresh process makes (it compiles whatever its sizes need that the earlier rows did not), the
second is warm; the stage timings are the warm call's. The patch grows with the base (the
same geodesic disk), so the solve's own size is capped by the texture (128²) but the base's
patch is not.

Run: ``python benchmarks/large_base.py``; prints a table and rewrites its section of
RESULTS.md.
"""

from __future__ import annotations

import statistics
from pathlib import Path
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

ROOT = Path(__file__).resolve().parents[1]


def _cases():
    V, F = gttjax.load_mesh(data_path("spot.obj"))
    for level in range(5):
        if level:
            V, F = igl.upsample(V, F, 1)
        if level in (0, 2, 3, 4):
            yield "spot", V, F, np.array(DEMO_CENTER), DEMO_RADIUS
    V, F = gttjax.load_mesh(ROOT / "tests" / "data" / "fertility.off")
    centre = V[int(np.argmax(V[:, 2]))]
    radius = 0.08 * float(np.ptp(V, axis=0).max())
    V, F = igl.upsample(V, F, 4)
    yield "fertility", V, F, centre, radius


def main():
    heights = read_heightmap(data_path("gravel_160.png"))
    rows = []
    for name, V, F, centre, radius in _cases():
        times = []
        for _ in range(3):
            t = time.perf_counter()
            patch = geodesic_disk_patch(V, F, centre, radius)
            times.append(time.perf_counter() - t)
        totals = []
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for _ in range(2):
                t = time.perf_counter()
                result = transfer((V, F), patch, heights, resolution=128, height=0.025)
                totals.append(time.perf_counter() - t)
        st = result.report["timings"]
        q = result.report["quality"]
        rows.append([name, f"{V.shape[0]:,}", f"{patch.n_vertices:,}", fmt(statistics.median(times)), fmt(totals[0]),
                     fmt(totals[1]), fmt(st["patch"]), fmt(st["boundary"]), fmt(st["constraints"]), fmt(st["solve"]),
                     fmt(st["stitch"]), fmt(st["quality"]), result.report["iterations"], result.report["handles"],
                     q["flipped_faces"], q["self_intersections"]])
        print(rows[-1], flush=True)
    header = ["base", "base vertices", "patch vertices", "geodesic_disk_patch (s)", "transfer, first (s)",
              "transfer, warm (s)", "load+validate", "boundary", "disk maps + handles", "solve", "stitch", "quality",
              "GN its", "handles", "folds", "self-int."]
    text = (f"## Large bases (`python benchmarks/large_base.py`)\n\n{machine()}. Spot subdivided with "
            "`igl.upsample` with the demo's patch, and Fertility subdivided to 1.15M vertices with a patch of "
            "radius 8% of its size around its highest point; the bundled gravel at 128², MVE defaults. Patch "
            "selection median of 3; the transfer twice, the first call as a fresh process for that size would "
            "make it (the first row compiles everything, later rows what their sizes need anew), the stages "
            "are the warm call's.\n\n" + table(header, rows))
    print(text)
    write_section("large_base", text)


if __name__ == "__main__":
    main()
