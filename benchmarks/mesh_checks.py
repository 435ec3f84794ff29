"""The pipeline's mesh work outside the solve: base validation, the self-intersection check and the footprint mesh.

    python benchmarks/mesh_checks.py [--repeats 7]

Every transfer checks its texture for crossing faces twice (after the paper's energy, to
decide whether the fold guard is needed, and on the stitched output) and cuts the height map
to its footprint once; at 200² these were about a third of the time outside the Gauss-Newton
iterations. Timed here on fixed inputs, median of ``--repeats``:

* ``self_intersecting_pairs`` on a bent 160x160 grid (50k faces, all of them queried: the
  figure ``benchmarks/quality.py`` also reports) and on the stitched output of the Spot demo
  patch with the bundled gravel at 200² (its texture faces queried, as the pipeline does);
* ``footprint_mesh`` for that patch at 128² and 200² (the inputs the pipeline gives it);
* ``validate_mesh`` on Fertility subdivided to 1.15M vertices (``benchmarks/large_base.py``'s
  largest base, which every transfer on it validates whole).

The script imports whichever gttjax Python finds, so running it from another checkout (with
``PYTHONPATH`` pointing there) times that code on the same inputs.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from _common import fmt, machine, table, write_section
import gttjax
from gttjax.cli import DEMO_CENTER, DEMO_RADIUS, data_path
from gttjax.geometry import footprint as footprint_module
from gttjax.geometry import geodesic_disk_patch
from gttjax.pipeline import transfer
from gttjax.pipeline import texture as texture_module
from gttjax.pipeline.texture import read_heightmap
from gttjax.quality import self_intersecting_pairs


def _median_time(fn, repeats):
    fn()  # warm (caches, allocator)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def _spot_inputs(resolution):
    """A transfer of the demo patch with the gravel at ``resolution``, recording the inputs of
    its footprint mesh and of its output's self-intersection check (the stitched mesh and its
    texture's faces)."""
    V, F = gttjax.load_mesh(data_path("spot.obj"))
    patch = geodesic_disk_patch(V, F, np.array(DEMO_CENTER), DEMO_RADIUS)
    heights = read_heightmap(data_path("gravel_160.png"))
    pipeline = sys.modules["gttjax.pipeline.transfer"]
    calls = {"footprint": [], "check": []}

    def recording(module, name, key):
        original = getattr(module, name)

        def wrapper(*args, **kwargs):
            calls[key].append((args, kwargs))
            return original(*args, **kwargs)

        setattr(module, name, wrapper)
        return original

    originals = [recording(texture_module, "footprint_mesh", "footprint"),
                 recording(pipeline, "self_intersecting_pairs", "check")]
    try:
        transfer((V, F), patch, heights, resolution=resolution, height=0.025)
    finally:
        texture_module.footprint_mesh, pipeline.self_intersecting_pairs = originals
    stitched = [args for args, _ in calls["check"] if len(args) == 3]  # the output's check, texture faces given
    return calls["footprint"][-1], stitched[-1]


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeats", type=int, default=7)
    args = p.parse_args()
    rows = []

    x, y = np.meshgrid(np.linspace(0, 1, 160), np.linspace(0, 1, 160))
    V = np.column_stack([x.ravel(), y.ravel(), 0.1 * np.sin(6 * x.ravel())])
    F = gttjax.heightmap_mesh(np.zeros((160, 160)))[1]
    t = _median_time(lambda: self_intersecting_pairs(V, F), args.repeats)
    rows.append(["self_intersecting_pairs", "bent grid 160x160, every face", f"{F.shape[0]:,}",
                 self_intersecting_pairs(V, F).shape[0], fmt(t)])
    print(rows[-1], flush=True)

    for resolution in (128, 200):
        (fp_args, fp_kwargs), (V_out, F_out, tex) = _spot_inputs(resolution)
        if resolution == 200:
            t = _median_time(lambda: self_intersecting_pairs(V_out, F_out, tex), args.repeats)
            rows.append(["self_intersecting_pairs", "Spot demo patch, 200² gravel output, texture faces",
                         f"{F_out.shape[0]:,} ({np.size(tex):,} queried)",
                         self_intersecting_pairs(V_out, F_out, tex).shape[0], fmt(t)])
            print(rows[-1], flush=True)
        t = _median_time(lambda: footprint_module.footprint_mesh(*fp_args, **fp_kwargs), args.repeats)
        out = footprint_module.footprint_mesh(*fp_args, **fp_kwargs)
        rows.append(["footprint_mesh", f"Spot demo patch, {resolution}² gravel", f"{out[1].shape[0]:,}", "-", fmt(t)])
        print(rows[-1], flush=True)

    import igl

    from gttjax.geometry import validate_mesh

    V, F = gttjax.load_mesh(Path(__file__).resolve().parents[1] / "tests" / "data" / "fertility.off")
    V, F = igl.upsample(V, F, 4)
    t = _median_time(lambda: validate_mesh(V, F), args.repeats)
    rows.append(["validate_mesh", f"Fertility subdivided, {V.shape[0]:,} vertices", f"{F.shape[0]:,}", "-", fmt(t)])
    print(rows[-1], flush=True)

    root = Path(gttjax.__file__).resolve().parents[1]
    commit = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip() or "unknown"
    dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--", "gttjax"], capture_output=True,
                           text=True).stdout.strip()
    body = "\n\n".join([
        "## Mesh checks outside the solve (`python benchmarks/mesh_checks.py`)",
        f"{machine()}; median of {args.repeats} after one warm call; gttjax at commit {commit}"
        + (" with uncommitted changes." if dirty else "."),
        table(["function", "input", "faces", "crossing pairs found", "time (s)"], rows),
    ])
    print(body)
    write_section("mesh_checks", body)


if __name__ == "__main__":
    sys.exit(main())
