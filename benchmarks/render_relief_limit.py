"""Before / after picture of the relief limit: the bundled gravel at 64², relief 5% of the patch
diameter, on a teddy disk across the crease where two lobes meet (vertex 1149 of
``random_patches.py``), GTT-MVE with the relief asked everywhere (``limit_relief=False``) and
with the relief cut around the faces that crossed (the default). Faces of self-intersecting
pairs are drawn purple, folded faces red, the rest of the texture amber; the texture vertices
whose relief was cut are marked blue. Only the faces near the crossings are drawn, seen along
the base's normal there (the lobe above the crease would hide them).

Then a wider disk on the same crease (radius 0.2 x the teddy's size, 64² gravel, the defaults),
where the fold-guarded solve with the texture handles runs out of steps: its solves and quality
figures (``transfer``'s ``fold_guard`` docs).

Run: ``pip install ".[viz]" && python benchmarks/render_relief_limit.py`` (about 2 minutes);
writes ``docs/relief_limit_teddy.png`` and prints the results' quality figures.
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

from gttjax.quality import self_intersecting_pairs  # noqa: E402
from render_fold_guard import draw_kinds  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main():
    import pyvista as pv

    pv.OFF_SCREEN = True
    V, F = gttjax.load_mesh(ROOT / "tests" / "data" / "teddy.obj")
    patch = geodesic_disk_patch(V, F, 1149, 0.178 * np.ptp(V, axis=0).max())
    gravel = read_heightmap(data_path("gravel_160.png"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        results = {lim: transfer((V, F), patch, gravel, resolution=64, limit_relief=lim) for lim in (False, True)}
    # Both panels look at where the relief asked made faces cross, along the base's normal there.
    plain = results[False]
    tex = np.arange(len(plain.faces) - len(plain.problem.faces), len(plain.faces))
    crossed = np.unique(plain.faces[np.unique(self_intersecting_pairs(plain.vertices, plain.faces, tex))])
    c = plain.correspondence
    at = np.isin(c.output_ids, crossed)
    focus = plain.vertices[c.output_ids[at]].mean(axis=0)
    normal = c.base_normals[at].mean(axis=0)
    normal /= np.linalg.norm(normal)
    extent = np.ptp(plain.vertices[c.output_ids], axis=0).max()
    plotter = pv.Plotter(off_screen=True, window_size=[1400, 650], shape=(1, 2))
    for k, (lim, result) in enumerate(results.items()):
        q, lim_report = result.quality, result.report["relief_limit"]
        print(f"limit_relief={lim}: {q['self_intersections']} crossing pairs, {q['flipped_faces']} folded faces, "
              f"relief cut at {lim_report['limited_vertices']} of {result.report['texture_vertices']} texture "
              f"vertices (rounds {lim_report['rounds']}, crossings before {lim_report['crossings']}), relief gain {q['relief_gain']:.3f}, "
              f"gate ok: {q['ok']}")
        # Only the faces within reach of the crossings: the lobe above the crease would hide them.
        near = np.all(np.linalg.norm(result.vertices[result.faces] - focus, axis=2) < 0.6 * extent, axis=1)
        cut = result.correspondence.output_ids[result.relief_factor < 1]
        eye = focus + 1.3 * extent * normal
        plotter.subplot(0, k)
        draw_kinds(plotter, result, near)
        label = "relief cut where faces cross (default)" if lim else "relief asked everywhere (limit_relief=False)"
        if cut.size:
            plotter.add_points(result.vertices[cut], color="#2060e0", point_size=3, render_points_as_spheres=True)
        plotter.add_text(f"{label}: {q['self_intersections']} crossing pairs (purple), relief gain "
                         f"{q['relief_gain']:.2f}", font_size=9, color="black")
        plotter.camera_position = [tuple(eye), tuple(focus), (0, 1, 0)]
    out = ROOT / "docs" / "relief_limit_teddy.png"
    plotter.screenshot(str(out))
    plotter.close()
    print(f"wrote {out}")
    wider(V, F, gravel)


def wider(V, F, gravel):
    patch = geodesic_disk_patch(V, F, 1149, 0.2 * np.ptp(V, axis=0).max())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = transfer((V, F), patch, gravel, resolution=64)
    q, r = result.quality, result.report
    print(f"radius 0.2: {q['self_intersections']} crossing pairs, {q['flipped_faces']} folded faces, relief gain "
          f"{q['relief_gain']:.3f}, gate ok: {q['ok']}, texture handles dropped: "
          f"{r['relief_limit'].get('texture_handles_dropped')}, {r['timings']['total']:.1f} s")
    for s in r["solves"]:
        print(f"  {s['stage']}: {s['iterations']} steps ({s['cut_steps']} cut), {s['reason']}, {s['seconds']:.1f} s")


if __name__ == "__main__":
    main()
