"""Relief gain against the base's resolution: the same surface, meshed finer.

    python benchmarks/relief_resolution.py

Two of quality.py's patches whose relief comes out more than 10% above the one asked
(Fertility's top, 82 patch vertices under a 96² map; the bunny's ear tip, 169 patch vertices
on a thin lobe), and the demo patch as a control, each on the bundled mesh and on the same
mesh subdivided by midpoint subdivision (``igl.upsample``: every new vertex on an old edge,
so the surface is the same polyhedron, only its faces are smaller), the same geodesic disk,
the bundled gravel and the terrain at 96², GTT-MVE defaults but with the patch's handles
alone (``texture_rate=0``, the paper's handles) and ``match_relief=False`` (this measures the
relief the solve makes; the default's matching round, which lowers a gain above 1.1, would
hide it). Each row: the patch vertices,
the correspondence's area stretch (5th-95th percentile), the relief gain (the slope of the
achieved offsets from the base against the asked ones), the largest distance from the base
against the relief asked, folds, crossings and the gate's verdict.

What it asks: is a relief gain above 1 the texture's stretch on the base (which
``hold_relief`` compensates, relief_diagnosis.py), or the base's coarseness at the texture's
scale (a few patch vertices under thousands of texture vertices)? A second table holds, on
the bundled meshes, 1% and 5% of the texture's vertices at their displacement-mapped place
as well (``texture_rate``): handles the coarse patch lacks; and 10%, 20% and 40%, which hold
the result ever nearer the displacement mapping (eq. 1): how much of the excess relief more
such handles remove, and what they cost in iterations and time.
"""

from __future__ import annotations

import jax

jax.config.update("jax_enable_x64", True)

from _common import fmt, machine, table, write_section  # noqa: E402
from quality import DEMO_CENTER, DEMO_RADIUS, RESOLUTION, load_case, run, spread, textures  # noqa: E402

CASES = [
    ("fertility (top)", "fertility.off", "ztop", 0.08, (0, 1, 2)),
    ("bunny (ear tip)", "bunny.off", "top", 0.25, (0, 1, 2)),
    ("spot (demo patch)", "spot.obj", DEMO_CENTER, ("abs", DEMO_RADIUS), (0, 1)),
]
TEXTURES = ("gravel (bundled)", "terrain (USGS DEM)")
TEXTURE_RATES = (0.0, 1.0, 5.0, 10.0, 20.0, 40.0)


def main():
    tex = textures()
    rows, rate_rows = [], []
    for label, mesh, centre, radius, levels in CASES:
        for level in levels:
            V, F, patch = load_case(f"{mesh}@{level}" if level else mesh, centre, radius)
            for tname in TEXTURES:
                result, sec = run(V, F, patch, tex[tname], resolution=RESOLUTION, texture_rate=0.0, match_relief=False)
                q = result.report["quality"]
                rows.append([label, level, len(V), patch.n_vertices, tname, spread(q), fmt(q["relief_gain"]),
                             fmt(q["max_distance_from_base"] / q["relief_requested"]), q["flipped_faces"],
                             q["self_intersections"], "yes" if q["ok"] else "no", fmt(sec)])
                print(" | ".join(str(c) for c in rows[-1]), flush=True)
                if level:
                    continue
                for texture_rate in TEXTURE_RATES:
                    if texture_rate:
                        result, sec = run(V, F, patch, tex[tname], resolution=RESOLUTION, texture_rate=texture_rate, match_relief=False)
                        q = result.report["quality"]
                    rate_rows.append([label, patch.n_vertices, tname, fmt(texture_rate), result.report["handles"],
                                      fmt(q["relief_gain"]), fmt(q["max_distance_from_base"] / q["relief_requested"]),
                                      q["flipped_faces"], q["self_intersections"], result.report["iterations"],
                                      "yes" if q["ok"] else "no", fmt(sec)])
                    print(" | ".join(str(c) for c in rate_rows[-1]), flush=True)
    text = table(["case", "subdivisions", "base vertices", "patch vertices", "texture", "area stretch",
                  "relief gain", "distance / asked", "folds", "self-int.", "ok", "time (s)"], rows)
    rate_text = table(["case", "patch vertices", "texture", "texture_rate (%)", "handles", "relief gain",
                       "distance / asked", "folds", "self-int.", "its", "ok", "time (s)"], rate_rows)
    print(text)
    print(rate_text)
    write_section("relief_resolution",
                  "## Relief gain against the base's resolution (`python benchmarks/relief_resolution.py`)\n\n"
                  f"{machine()}; {RESOLUTION}², relief 5% of the patch diameter, GTT-MVE defaults but the "
                  "patch's handles alone (`texture_rate=0`, the paper's handles). The base "
                  "subdivided by midpoint subdivision (`igl.upsample`): the same polyhedron in smaller faces, "
                  "the same geodesic disk.\n\n" + text + "\n\nOn the bundled meshes, with texture vertices "
                  "held at their displacement-mapped place beside the patch's handles (`texture_rate`, percent "
                  "of the texture's interior vertices; 5 is the default):\n\n" + rate_text)


if __name__ == "__main__":
    main()
