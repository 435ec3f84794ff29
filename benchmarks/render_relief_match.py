"""Before / after picture of ``match_relief``: the bundled gravel at 96² on the bunny's ear tip
(``benchmarks/quality.py``'s "bunny (ear tip)"), GTT-MVE with ``match_relief=False`` and at the
defaults, each texture vertex coloured by the relief's local gain: the least-squares slope of
the achieved offsets from the base (along its normal, as the quality figures measure them)
against the asked ones, over the texture vertices within 10% of the patch diameter of it on the
base. 1 is the relief asked; the ear tip's stretched texture carries more.

Run: ``pip install ".[viz]" && python benchmarks/render_relief_match.py`` (about 40 s); writes
``docs/relief_match_ear_tip.png`` and prints each result's relief gain, largest distance from
the base over the relief asked, folds, crossings and verdict.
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
from gttjax.quality import relief_gain  # noqa: E402
from gttjax.render import polydata  # noqa: E402

from _common import oblique_camera, texture_view  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
VARIANTS = (("match_relief=False", dict(match_relief=False)), ("default (match_relief)", dict()))
RADIUS = 0.1  # of the patch diameter: the neighbourhood of each local slope


def local_gain(result, radius):
    """Each texture vertex's relief gain over the texture vertices within ``radius`` on the base."""
    from scipy.spatial import cKDTree

    c = result.correspondence
    achieved, asked = c.offsets_of(result.vertices[c.output_ids]), c.offsets
    gain = np.array([relief_gain(asked[near], achieved[near])
                     for near in cKDTree(c.base_points).query_ball_point(c.base_points, radius)])
    return np.where(np.isfinite(gain), gain, 1.0)  # 1 where the relief asked is flat


def main():
    import pyvista as pv

    pv.OFF_SCREEN = True
    V, F = gttjax.load_mesh(ROOT / "tests" / "data" / "bunny.off")
    patch = geodesic_disk_patch(V, F, int(np.argmax(V[:, 1])), 0.25 * np.ptp(V, axis=0).max())
    diameter = np.ptp(V[patch.vertex_ids], axis=0).max()
    gravel = read_heightmap(data_path("gravel_160.png"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        results = {label: transfer((V, F), patch, gravel, resolution=96, **kw) for label, kw in VARIANTS}
    plotter = pv.Plotter(off_screen=True, window_size=[1400, 650], shape=(1, 2))
    for k, (label, result) in enumerate(results.items()):
        q = result.quality
        tex = texture_view(result)[0]
        if k == 0:  # one camera for both
            _, centre, normal, extent = texture_view(result)
        g = np.ones(len(result.vertices))
        g[result.correspondence.output_ids] = local_gain(result, RADIUS * diameter)
        line = (f"{label}: relief gain {q['relief_gain']:.2f}, largest distance {q['max_distance_from_base'] / q['relief_requested']:.2f}"
                f" x the relief asked, {q['flipped_faces']} folds, {q['self_intersections']} crossings")
        lg = np.log(np.maximum(g[result.correspondence.output_ids], 1e-2))
        print(line + f", ok {q['ok']}; local gain: RMS of its log {np.sqrt(np.mean(lg ** 2)):.3f}, "
              f"{np.mean(np.abs(lg) > np.log(1.25)) * 100:.0f}% of the vertices outside 0.8-1.25; "
              f"match_relief {result.report['match_relief']}")
        mesh = polydata(result.vertices, result.faces)
        mesh.point_data["gain"] = g
        plotter.subplot(0, k)
        plotter.set_background("white")
        plotter.add_mesh(polydata(V, F), color="#d0d0d0", opacity=0.25)
        plotter.add_mesh(mesh.extract_cells(np.arange(len(result.faces) - len(tex), len(result.faces))),
                         scalars="gain", cmap="coolwarm", clim=[0.5, 1.5], show_scalar_bar=k == 1, smooth_shading=True,
                         scalar_bar_args={"title": "local relief gain (1 = as asked)", "color": "black"})
        plotter.add_text(f"{label}: gain {q['relief_gain']:.2f}, distance {q['max_distance_from_base'] / q['relief_requested']:.2f}"
                         " x asked", font_size=9, color="black")
        plotter.camera_position = oblique_camera(centre, normal, extent)
    out = ROOT / "docs" / "relief_match_ear_tip.png"
    plotter.screenshot(str(out))
    plotter.close()
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
