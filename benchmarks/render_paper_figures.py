"""The paper's Figs. 9 and 11 (Example 4) as renders of our own results.

    pip install ".[viz,bench]" && python benchmarks/render_paper_figures.py

* ``docs/paper_fig9.png`` (Fig. 9): GTT-LAP, GTT-NCC and GTT-MVE side by side, next to the
  base patch, on real meshes with real textures: the bundled gravel on Spot, the USGS terrain
  on the teddy, bricks on the bunny's back, and the 3D detail mesh ``three_peaks`` on Spot
  (handles by eq. 30). Pipeline defaults (MVE with its fold guard; LAP and NCC have none).
* ``docs/paper_fig11.png`` (Fig. 11): GTT-MVE on meshes in rows × textures in columns, each
  with its time (seconds, warm: every case is run twice and the second run is timed) and
  Gauss-Newton iterations.

Texture faces are drawn amber, folded faces red, faces of crossing pairs purple; each title
gives those counts. Height maps at 96², relief 5 % of the patch diameter. About 6 minutes on
2 cores; prints one line per result.
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import gttjax  # noqa: E402
from gttjax.pipeline import mesh_texture, transfer  # noqa: E402
from paper_example4 import textures as example4_textures  # noqa: E402
from quality import CASES, DATA, RESOLUTION, load_case  # noqa: E402
from render_fold_guard import colours  # noqa: E402
from _common import texture_view  # noqa: E402
from gttjax.render import polydata  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PALETTE = ["#d0d0d0", "#e3a857", "#8e44ad", "#e02020"]


def case(label):
    _, mesh, centre, radius = next(c for c in CASES if c[0] == label)
    return load_case(mesh, centre, radius)


def run(V, F, patch, texture, timed=False, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if timed:
            transfer((V, F), patch, texture, **kw)  # compile, so that the timed run is warm
        t = time.perf_counter()
        result = transfer((V, F), patch, texture, **kw)
        return result, time.perf_counter() - t


def view(result):
    """Camera position looking down the base normal at the texture."""
    _, centre, normal, extent = texture_view(result)
    up = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    return [tuple(centre + 2.2 * extent * normal + 0.6 * extent * up), tuple(centre), tuple(up)]


def draw(plotter, row, col, V, F, kind, camera, title):
    mesh = polydata(V, F)
    mesh.cell_data["kind"] = kind
    plotter.subplot(row, col)
    plotter.set_background("white")
    plotter.add_mesh(mesh, scalars="kind", cmap=PALETTE, clim=[0, 3], show_scalar_bar=False, smooth_shading=False)
    plotter.add_text(title, font_size=10, color="black")
    plotter.camera_position = camera


def save(plotter, out):
    """Write the picture as a 256-colour PNG (a third of the size of the full-colour one)."""
    from PIL import Image

    Image.fromarray(plotter.screenshot(return_img=True)).quantize(256).save(out, optimize=True)
    plotter.close()
    print(f"wrote {out}")


def summary(result):
    q = result.quality
    return f"{q['flipped_faces']} folded, {q['self_intersections']} crossing, gain {q['relief_gain']:.2f}"


def figure9(tex):
    import pyvista as pv

    rows = [("spot (demo patch)", "gravel (bundled)"), ("teddy (side)", "terrain (USGS DEM)"),
            ("bunny (back)", "bricks (skimage)"), ("spot (demo patch)", "three_peaks (3D detail)")]
    plotter = pv.Plotter(off_screen=True, window_size=[2000, 1700], shape=(len(rows), 4))
    for i, (label, tname) in enumerate(rows):
        V, F, patch = case(label)
        if tname.startswith("three_peaks"):
            texture, kw = mesh_texture(*gttjax.load_mesh(DATA / "three_peaks.off")), {}
        else:
            texture, kw = tex[tname], {"resolution": RESOLUTION}
        camera = None
        for j, method in enumerate(("mve", "ncc", "lap")):
            result, seconds = run(V, F, patch, texture, method=method, **kw)
            camera = camera or view(result)
            print(f"Fig. 9 | {label} | {tname} | {method} | {summary(result)} | {seconds:.2f} s", flush=True)
            draw(plotter, i, 3 - j, result.vertices, result.faces, colours(result), camera,
                 f"GTT-{method.upper()}: {summary(result)}")
        kind = np.zeros(len(F))
        kind[patch.face_ids] = 1
        draw(plotter, i, 0, V, F, kind, camera, f"{label}, patch (amber); texture: {tname}")
    save(plotter, ROOT / "docs" / "paper_fig9.png")


def figure11(tex):
    import pyvista as pv

    meshes = ["spot (demo patch)", "teddy (side)", "fertility", "camelhead"]
    names = ["gravel (bundled)", "terrain (USGS DEM)", "bricks (skimage)", "smooth bumps"]
    plotter = pv.Plotter(off_screen=True, window_size=[2200, 1800], shape=(len(meshes), len(names)))
    for i, label in enumerate(meshes):
        V, F, patch = case(label)
        for j, tname in enumerate(names):
            result, seconds = run(V, F, patch, tex[tname], timed=True, resolution=RESOLUTION)
            r = result.report
            print(f"Fig. 11 | {label} | {tname} | {r['iterations']} its | {seconds:.2f} s | {summary(result)}",
                  flush=True)
            draw(plotter, i, j, result.vertices, result.faces, colours(result), view(result),
                 f"{label} / {tname}: {seconds:.1f} s, {r['iterations']} its; {summary(result)}")
    save(plotter, ROOT / "docs" / "paper_fig11.png")


def main():
    import pyvista as pv

    pv.OFF_SCREEN = True
    tex = example4_textures()
    figure9(tex)
    figure11(tex)


if __name__ == "__main__":
    main()
