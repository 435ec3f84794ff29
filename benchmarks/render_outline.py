"""Before / after picture of the texture's side of the seam at the corners of a staircase patch
boundary: the USGS terrain on Spot's demo patch (a geodesic disk), GTT-MVE at default
settings, the texture at 96².

Before: the height map cut to the plain circle (``outline="round"``); the patch boundary of
whole faces has corners of 90° and 270°, and the texture's first ring glued along the smooth
circle is squeezed into slivers at them. After: the default (``outline="patch"``), the circle
carrying the corners of the patch boundary laid flat
(:func:`gttjax.geometry.footprint.cornered_circle`). Texture faces along the seam with an angle
under 10° are drawn red, the rest of the texture amber, the base grey; edges drawn. Prints
each one's smallest seam angles.

Run: ``pip install ".[viz,bench]" && python benchmarks/render_outline.py`` (about a minute);
writes ``docs/seam_outline_spot.png``.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import gttjax  # noqa: E402
from gttjax.cli import DEMO_CENTER, DEMO_RADIUS, data_path  # noqa: E402
from gttjax.geometry import geodesic_disk_patch  # noqa: E402
from gttjax.pipeline import transfer  # noqa: E402

from render_patch_corners import draw_seam_panels, seam_faces  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"


def main():
    import pyvista as pv

    pv.OFF_SCREEN = True
    V, F = gttjax.load_mesh(data_path("spot.obj"))
    patch = geodesic_disk_patch(V, F, np.array(DEMO_CENTER), DEMO_RADIUS)
    terrain = np.load(DATA / "jacksboro_dem_256.npy").astype(np.float64)
    runs = {}
    for label, outline in (("before: cut to the plain circle (outline='round')", "round"),
                           ("now: cut to the patch boundary's corners (the default)", "patch")):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            result = transfer((V, F), patch, terrain, resolution=96, outline=outline)
        seam, angles = seam_faces(result)
        q = result.quality
        print(f"{label}: texture seam angle {q['texture_seam_min_angle']:.2f}° ({int((angles < 10).sum())} faces "
              f"under 10°, {int((angles < 15).sum())} under 15°), base side {q['seam_min_angle']:.2f}°, folds "
              f"{q['flipped_faces']}, self-intersections {q['self_intersections']}, relief gain "
              f"{q['relief_gain']:.3f}, ok {q['ok']}")
        runs[label] = (result, seam, angles)

    # Look at the worst seam face of the one before.
    panels = [(f"{label}\ntexture seam angle {result.quality['texture_seam_min_angle']:.1f}° (red: under 10°)",
               result, seam, angles) for label, (result, seam, angles) in runs.items()]
    draw_seam_panels(panels, V.mean(axis=0), 0.9 * DEMO_RADIUS, None, ROOT / "docs" / "seam_outline_spot.png")


if __name__ == "__main__":
    main()
