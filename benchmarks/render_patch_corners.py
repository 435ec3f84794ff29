"""Before / after picture of the texture's side of the seam where the patch boundary has sharp
corners: skimage's bricks on Fertility (a scan), the patch of ``benchmarks/quality.py`` (a
geodesic disk of radius 8% of the mesh's size around its highest point), GTT-MVE at default
settings, the texture at 96².

Before: the geodesic disk as selected (``smooth=False``), whose boundary of whole faces has
corners of 45° and 322° inside the patch; the texture glued along it is squeezed into slivers
at them. After: the default, whose sharpest corners are evened out by adding or removing the
wedge of faces there (:func:`gttjax.geometry.smooth_patch_boundary`). Texture faces along the
seam with an angle under 10° are drawn red, the rest of the texture amber, the base grey;
edges drawn. Prints each one's smallest seam angles and its corners.

Run: ``pip install ".[viz,bench]" && python benchmarks/render_patch_corners.py`` (about a
minute); writes ``docs/seam_corners_fertility.png``.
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
from gttjax.quality import triangle_angles  # noqa: E402
from gttjax.render import polydata  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"


def corner_range(V, F, patch):
    """Smallest and largest angle inside the patch at its boundary vertices (degrees)."""
    Fp = F[patch.face_ids]
    inside = np.bincount(Fp.ravel(), triangle_angles(V, Fp).ravel(), minlength=len(V))
    b = inside[patch.vertex_ids[patch.boundary]]
    return float(b.min()), float(b.max())


def seam_faces(result):
    """Output texture faces with a vertex on the seam, and their smallest angles."""
    FT = result.faces
    tex = np.arange(len(FT) - len(result.problem.faces), len(FT))
    on_seam = np.zeros(len(result.vertices), dtype=bool)
    on_seam[result.correspondence.output_ids[result.problem.layout.fixed_ids]] = True
    seam = tex[on_seam[FT[tex]].any(axis=1)]
    return seam, triangle_angles(result.vertices, FT[seam]).min(axis=1)


def draw_seam_panels(panels, centre, distance, up, out):
    """Side-by-side seam close-ups, one per ``(title, result, seam, angles)`` of
    :func:`seam_faces`: the base grey, the texture amber, its seam faces under 10° red (outlined,
    or they vanish under the edges), edges drawn. All look at the first panel's worst seam face
    from ``distance`` away, along the direction from ``centre`` (the base's middle) to it, with
    ``up`` upwards. Writes ``out``."""
    import pyvista as pv

    _, result, seam, angles = panels[0]
    focus = result.vertices[result.faces[seam[np.argmin(angles)]]].mean(axis=0)
    normal = focus - centre
    normal /= np.linalg.norm(normal)
    if up is None:
        up = (0, 0, 1) if abs(normal[2]) < 0.9 else (0, 1, 0)
    plotter = pv.Plotter(off_screen=True, window_size=[1400, 650], shape=(1, len(panels)))
    for k, (title, result, seam, angles) in enumerate(panels):
        VT, FT = result.vertices, result.faces
        n_tex = len(result.problem.faces)
        base = polydata(VT, FT[: len(FT) - n_tex])
        tex = polydata(VT, FT[len(FT) - n_tex:])
        sliver = np.zeros(n_tex)
        sliver[seam[angles < 10] - (len(FT) - n_tex)] = 1.0
        tex.cell_data["sliver"] = sliver
        plotter.subplot(0, k)
        plotter.set_background("white")
        plotter.add_mesh(base, color="#d0d0d0", show_edges=True, edge_color="#555555", line_width=0.5)
        plotter.add_mesh(tex, scalars="sliver", cmap=["#e3a857", "#e02020"], clim=[0, 1], show_scalar_bar=False,
                         show_edges=True, edge_color="#555555", line_width=0.5)
        if (angles < 10).any():
            plotter.add_mesh(polydata(VT, FT[seam[angles < 10]]), color="#e02020", style="wireframe", line_width=5)
        plotter.add_text(title, font_size=9, color="black")
        plotter.camera_position = [tuple(focus + distance * normal), tuple(focus), up]
    plotter.screenshot(str(out))
    plotter.close()
    print(f"wrote {out}")


def main():
    import pyvista as pv
    from skimage import data as skd

    pv.OFF_SCREEN = True
    V, F = gttjax.load_mesh(DATA / "fertility.off")
    centre = int(np.argmax(V[:, 2]))
    radius = 0.08 * float(np.ptp(V, axis=0).max())
    bricks = np.asarray(skd.brick(), dtype=np.float64)
    runs = {}
    for label, smooth in (("before: the geodesic disk as selected (smooth=False)", False),
                          ("now: its sharpest corners evened out (the default)", True)):
        patch = geodesic_disk_patch(V, F, centre, radius, smooth=smooth)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            result = transfer((V, F), patch, bricks, resolution=96)
        seam, angles = seam_faces(result)
        lo, hi = corner_range(V, F, patch)
        q = result.quality
        print(f"{label}: patch corners {lo:.0f}-{hi:.0f}°, texture seam angle {q['texture_seam_min_angle']:.2f}° "
              f"({int((angles < 10).sum())} faces under 10°), base side {q['seam_min_angle']:.2f}°, "
              f"folds {q['flipped_faces']}, self-intersections {q['self_intersections']}, ok {q['ok']}")
        runs[label] = (result, seam, angles, lo, hi)

    # Look at the worst seam face of the one before.
    panels = [(f"{label}\npatch corners {lo:.0f}-{hi:.0f}°; texture seam angle "
               f"{result.quality['texture_seam_min_angle']:.1f}° (red: under 10°)", result, seam, angles)
              for label, (result, seam, angles, lo, hi) in runs.items()]
    draw_seam_panels(panels, V.mean(axis=0), 2.2 * radius, (0, 0, 1), ROOT / "docs" / "seam_corners_fertility.png")


if __name__ == "__main__":
    main()
