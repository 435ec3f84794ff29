"""Before / after picture of the fold guard: the bundled gravel on the bunny's back, 96²,
relief 5% of the patch diameter, GTT-MVE with the paper's energy alone (``fold_guard=False``,
``limit_relief=False``) and with the guard (the default). Folded faces are drawn red, faces of
self-intersecting pairs purple, the rest of the texture amber.

Run: ``pip install ".[viz]" && python benchmarks/render_fold_guard.py`` (about 30 s); writes
``docs/fold_guard_bunny.png`` and prints both results' quality figures.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import gttjax  # noqa: E402
from gttjax.cli import data_path  # noqa: E402
from gttjax.geometry import geodesic_disk_patch  # noqa: E402
from gttjax.pipeline import transfer  # noqa: E402
from gttjax.pipeline.texture import read_heightmap  # noqa: E402
from gttjax.quality import flipped_faces, self_intersecting_pairs  # noqa: E402
from gttjax.render import polydata  # noqa: E402

from _common import texture_view  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def colours(result):
    """Per-face colour index: 0 base, 1 texture, 2 crossing, 3 folded."""
    V, F = result.vertices, result.faces
    tex = np.arange(len(F) - len(result.problem.faces), len(F))
    c = np.zeros(len(F))
    c[tex] = 1
    corr = result.correspondence
    normal = np.zeros((len(V), 3))
    normal[corr.output_ids] = corr.base_normals
    c[np.unique(self_intersecting_pairs(V, F, tex))] = 2
    c[flipped_faces(V, F, normal[F[tex]].sum(axis=1), tex)] = 3
    return c


def draw_kinds(plotter, result, keep=None):
    """The output on a white panel, its faces (``keep`` of them, default all) coloured by
    :func:`colours`: base grey, texture amber, crossing purple, folded red."""
    keep = slice(None) if keep is None else keep
    mesh = polydata(result.vertices, result.faces[keep])
    mesh.cell_data["kind"] = colours(result)[keep]
    plotter.set_background("white")
    plotter.add_mesh(mesh, scalars="kind", cmap=["#d0d0d0", "#e3a857", "#8e44ad", "#e02020"], clim=[0, 3],
                     show_scalar_bar=False, smooth_shading=False)


def main():
    import pyvista as pv

    pv.OFF_SCREEN = True
    V, F = gttjax.load_mesh(ROOT / "tests" / "data" / "bunny.off")
    patch = geodesic_disk_patch(V, F, 3310, 0.2 * np.ptp(V, axis=0).max())
    gravel = read_heightmap(data_path("gravel_160.png"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        results = {g: transfer((V, F), patch, gravel, resolution=96, fold_guard=g, limit_relief=g)
                   for g in (False, True)}
    plotter = pv.Plotter(off_screen=True, window_size=[1400, 650], shape=(1, 2))
    for k, (guard, result) in enumerate(results.items()):
        q = result.quality
        print(f"fold_guard={guard}: {q['flipped_faces']} folded faces, {q['self_intersections']} crossing pairs, "
              f"relief gain {q['relief_gain']:.3f}, {result.report['iterations']} iterations")
        _, centre, normal, extent = texture_view(result)
        plotter.subplot(0, k)
        draw_kinds(plotter, result)
        label = "fold guard (default)" if guard else "paper's energy alone (fold_guard=False)"
        plotter.add_text(f"{label}: {q['flipped_faces']} folded (red), {q['self_intersections']} crossing pairs "
                         "(purple)", font_size=9, color="black")
        plotter.camera_position = [tuple(centre + 2.4 * extent * normal), tuple(centre), (0, 1, 0)]
    out = ROOT / "docs" / "fold_guard_bunny.png"
    plotter.screenshot(str(out))
    plotter.close()
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
