"""Before / after picture of the bent encoding and of the balanced correspondence: a flat texture
(96² of zeros) on the bunny's ear tip, GTT-MVE as the paper has it (flat encoding, harmonic disk
map: ``bend=False, correspondence="harmonic"``), with the encoding bent onto the base
(``correspondence="harmonic"``), and at the defaults (bent, through the disk map evened out by
area), coloured by the signed distance of the texture from the base surface in % of the patch's
diameter (a flat texture should lie on the base: 0 everywhere).

Run: ``pip install ".[viz]" && python benchmarks/render_bend.py`` (about 30 s); writes
``docs/bend_ear_tip.png`` and prints each result's median and largest distances, the share of
texture vertices farther than 2%, and its quality verdict.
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
from gttjax.render import polydata  # noqa: E402

from _common import oblique_camera, texture_view  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CLIM = 2.0  # % of the patch diameter
VARIANTS = (("paper: flat encoding, harmonic map", dict(bend=False, correspondence="harmonic")),
            ("bent encoding, harmonic map", dict(correspondence="harmonic")),
            ("default: bent, balanced map", dict()))


def main():
    import igl
    import pyvista as pv

    pv.OFF_SCREEN = True
    V, F = gttjax.load_mesh(ROOT / "tests" / "data" / "bunny.off")
    # benchmarks/quality.py's "bunny (ear tip)": the vertex of largest y, a quarter of the size.
    patch = geodesic_disk_patch(V, F, int(np.argmax(V[:, 1])), 0.25 * np.ptp(V, axis=0).max())
    diameter = np.ptp(V[patch.vertex_ids], axis=0).max()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        results = {label: transfer((V, F), patch, np.zeros((96, 96)), resolution=96, **kw) for label, kw in VARIANTS}
    plotter = pv.Plotter(off_screen=True, window_size=[2100, 650], shape=(1, 3))
    for k, (label, result) in enumerate(results.items()):
        VT, FT = result.vertices, result.faces
        tex = texture_view(result)[0]
        if k == 0:  # one camera for all three, the paper's result's view
            _, centre, normal, extent = texture_view(result)
        used = np.unique(tex)
        d = np.zeros(len(VT))
        d[used] = igl.signed_distance(VT[used], V, F)[0] / diameter * 100
        far = np.mean(np.abs(d[used]) > CLIM) * 100
        print(f"{label}: median |distance| {np.median(np.abs(d[used])):.3g}%, largest {np.abs(d[used]).max():.3g}% "
              f"of the patch diameter; {far:.3g}% of the texture's vertices farther than {CLIM:g}%; "
              f"ok {result.quality['ok']} {result.quality['problems']}")
        mesh = polydata(VT, FT)
        mesh.point_data["distance"] = d
        base_part = polydata(V, F)
        plotter.subplot(0, k)
        plotter.set_background("white")
        plotter.add_mesh(base_part, color="#d0d0d0", opacity=0.25)
        plotter.add_mesh(mesh.extract_cells(np.arange(len(FT) - len(tex), len(FT))), scalars="distance",
                         cmap="coolwarm", clim=[-CLIM, CLIM], show_scalar_bar=k == 2,
                         scalar_bar_args={"title": "distance from the base (% of the patch diameter)",
                                          "color": "black"})
        plotter.add_text(f"{label}: median {np.median(np.abs(d[used])):.2f}%, largest "
                         f"{np.abs(d[used]).max():.1f}%", font_size=9, color="black")
        plotter.camera_position = oblique_camera(centre, normal, extent)
    out = ROOT / "docs" / "bend_ear_tip.png"
    plotter.screenshot(str(out))
    plotter.close()
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
