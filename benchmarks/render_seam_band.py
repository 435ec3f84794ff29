"""Before / after picture of the seam band of a detail-mesh transfer: the bundled three_peaks
mesh (141 boundary vertices) on the demo-sized patch of Spot (44 boundary vertices), GTT-MVE at
default settings. The patch boundary is refined to the texture's 141 vertices; before, each
base face across a refined edge became a fan (``split_loop_edges``); now the band of base
faces across the boundary is rebuilt (``refine_seam_band``). Base faces with an angle under
10° are drawn red, the rest of the base grey, the texture amber; edges drawn.

Run: ``pip install ".[viz]" && python benchmarks/render_seam_band.py`` (about 20 s); writes
``docs/seam_band_three_peaks.png`` and prints the seam's smallest angles of both.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import gttjax  # noqa: E402
from gttjax.geometry import geodesic_disk_patch  # noqa: E402
from gttjax.pipeline import transfer  # noqa: E402
from gttjax.pipeline.boundary import distribute_by_length, loop_edge_lengths, split_loop_edges  # noqa: E402
from gttjax.pipeline.seam_band import refine_seam_band  # noqa: E402
from gttjax.render import polydata  # noqa: E402
from gttjax.pipeline.texture import mesh_texture  # noqa: E402
from gttjax.quality import triangle_angles  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"


def main():
    import pyvista as pv

    pv.OFF_SCREEN = True
    V, F = gttjax.load_mesh(DATA / "spot.obj")
    patch = geodesic_disk_patch(V, F, np.array((0.37, -0.15, 0.30)), 0.2 * float(np.ptp(V, axis=0).max()))
    tex = mesh_texture(*gttjax.load_mesh(DATA / "three_peaks.off"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = transfer((V, F), patch, tex)
    loop = patch.vertex_ids[patch.boundary]
    in_patch = np.zeros(len(F), dtype=bool)
    in_patch[patch.face_ids] = True
    counts = distribute_by_length(loop_edge_lengths(V, loop), tex.boundary.size - loop.size)
    V_fan, F_fan, _, origin = split_loop_edges(V, F, loop, counts, splittable=~in_patch)
    V_band, F_band, _, origin_band, smallest, rebuilt = refine_seam_band(V, F, loop, counts, in_patch)
    on_loop = np.isin(F, loop).any(axis=1)
    views = {"before: fans across the refined boundary edges": (V_fan, F_fan[~in_patch[origin]],
                                                               ~in_patch[origin] & on_loop[origin]),
             "now: the seam band rebuilt (refine_seam_band)": (V_band, F_band[~in_patch[origin_band]], None)}
    seam = result.correspondence.output_ids[result.problem.layout.fixed_ids]
    VT, FT = result.vertices, result.faces
    focus = VT[seam[len(seam) // 3]]
    normal = focus - V.mean(axis=0)
    normal /= np.linalg.norm(normal)
    extent = np.ptp(V[patch.vertex_ids], axis=0).max()
    tex_faces = FT[len(FT) - len(result.problem.faces):]
    texture = polydata(VT, tex_faces)
    plotter = pv.Plotter(off_screen=True, window_size=[1400, 650], shape=(1, 2))
    for k, (label, (Vb, Fb, _)) in enumerate(views.items()):
        angles = triangle_angles(Vb, Fb).min(axis=1)
        near = np.isin(Fb, np.unique(np.concatenate([loop, np.arange(len(V), len(Vb))]))).any(axis=1)
        worst = float(angles[near].min())
        print(f"{label}: smallest base angle along the seam {worst:.2f}°, {int(np.sum(near & (angles < 10)))} faces "
              f"under 10°")
        base = polydata(Vb, Fb)
        base.cell_data["sliver"] = (near & (angles < 10)).astype(float)
        plotter.subplot(0, k)
        plotter.set_background("white")
        plotter.add_mesh(base, scalars="sliver", cmap=["#d0d0d0", "#e02020"], clim=[0, 1], show_scalar_bar=False,
                         show_edges=True, edge_color="#555555", line_width=0.5)
        plotter.add_mesh(texture, color="#e3a857", show_edges=True, edge_color="#555555", line_width=0.5)
        plotter.add_text(f"{label}\nsmallest seam angle {worst:.1f}° (red: under 10°)", font_size=9, color="black")
        plotter.camera_position = [tuple(focus + 0.45 * extent * normal), tuple(focus), (0, 0, 1)]
    out = ROOT / "docs" / "seam_band_three_peaks.png"
    plotter.screenshot(str(out))
    plotter.close()
    print(f"transfer: seam_min_angle {result.quality['seam_min_angle']:.2f}°, ok {result.quality['ok']}; "
          f"band rebuilt: {rebuilt}, smallest {smallest:.2f}°")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
