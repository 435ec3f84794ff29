"""Why the relief gain fell short of 1 (issue 8): the texture's size, then amplitude against registration.

    python benchmarks/relief_diagnosis.py

For a geodesic disk on a planar grid (where the texture's own shape is the exact answer), the
Spot demo patch and the bunny's back, × the bundled gravel, the USGS terrain and bricks, at 96²
and 5% relief (``benchmarks/quality.py``'s cases, pipeline defaults), with the texture sized by
the patch's area (the default) and by the paper's boundary-length rule, compares the offsets
achieved along the base normal with the offsets asked for:

* *relief gain*: the report's least-squares slope of achieved against asked;
* *std ratio*: std of the achieved offsets over std of the asked — the amplitude, whatever the
  registration;
* *correlation* of achieved and asked (the gain is std ratio × correlation);
* *slide*: RMS of the tangential distance between each texture vertex and its displacement-
  mapped place, in texture pixels (the median source edge);
* *drift*: std of the achieved offsets averaged over a ball of 5% of the patch diameter (the
  carrier's low-frequency deviation from the base), over the std of the asked offsets; next to
  it the same average of the asked offsets (what a faithful result would show: drift above it
  is the carrier's, not the texture's).

Then the terrain on every case of ``benchmarks/quality.py`` with a falloff of its relief towards
the boundary (0, 15%, 30% of the footprint's radius), and every case with each height map, the
relief held where the correspondence stretches the texture (``hold_relief``) and encoded as
asked.

Every transfer runs with ``match_relief=False``: this measures the relief the solve makes, which
the default's matching round (a gain above 1.1 lowered where it is too high) would hide.

Writes the ``relief`` section of ``benchmarks/RESULTS.md`` (about 10 minutes on 2 cores).
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.spatial import cKDTree

from _common import fmt, machine, table, write_section
from quality import CASES, RESOLUTION, load_case, textures
from gttjax.examples import planar_grid_disk
from gttjax.pipeline import transfer


FALLOFFS = (0.0, 0.15, 0.3)


def main():
    rows = []
    tex = textures()
    cases = [("plane (grid disk)", *planar_grid_disk(40))]
    for label, mesh, centre, radius in CASES:
        if label in ("spot (demo patch)", "bunny (back)"):
            cases.append((label, *load_case(mesh, centre, radius)))
    for label, V, F, patch in cases:
        for tname, h in tex.items():
            for rule in ("area", "boundary"):
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    r = transfer((V, F), patch, h, resolution=RESOLUTION, scale_by=rule, match_relief=False)
                c = r.correspondence
                X = r.vertices[c.output_ids]
                p, n, asked = c.base_points, c.base_normals, c.offsets
                off = np.einsum("ij,ij->i", X - p, n)
                a0, o0 = asked - asked.mean(), off - off.mean()
                D = X - c.displaced()
                tangential = D - np.einsum("ij,ij->i", D, n)[:, None] * n
                src, Fs = r.problem.source, r.problem.faces
                pixel = float(np.median(np.linalg.norm(src[Fs[:, 0]] - src[Fs[:, 1]], axis=1)))
                diameter = r.quality["relief_requested"] / 0.05  # relief asked = 5% of the diameter
                neighbours = cKDTree(p).query_ball_point(p, 0.05 * diameter)
                low = np.array([off[i].mean() for i in neighbours])
                low_asked = np.array([asked[i].mean() for i in neighbours])
                rows.append([label, tname, rule, fmt(r.quality["relief_gain"]), fmt(o0.std() / a0.std()),
                             fmt(float(np.corrcoef(a0, o0)[0, 1])),
                             fmt(float(np.sqrt(np.mean(np.sum(tangential ** 2, axis=1)))) / pixel),
                             fmt(low.std() / a0.std()), fmt(low_asked.std() / a0.std())])
                print(" | ".join(str(v) for v in rows[-1]), flush=True)
    text = table(["case", "texture", "sized by", "relief gain", "std ratio", "correlation", "slide (px)", "drift / relief std",
                  "asked low-pass / relief std"],
                 rows)
    # The terrain is mostly low-frequency relief, and its disk's boundary is not at one height:
    # glued onto the base, the seam cuts those offsets off. A falloff of the relief towards the
    # boundary asks only for what the seam allows.
    falloff_rows = []
    for label, mesh, centre, radius in CASES:
        V, F, patch = load_case(mesh, centre, radius)
        row = [label]
        for falloff in FALLOFFS:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                r = transfer((V, F), patch, tex["terrain (USGS DEM)"], resolution=RESOLUTION, falloff=falloff, match_relief=False)
            row.append(fmt(r.quality["relief_gain"]))
        falloff_rows.append(row)
        print(" | ".join(str(v) for v in row), flush=True)
    text += ("\n\nThe terrain on every case of `benchmarks/quality.py`, relief gain against the falloff of the "
             "relief towards the boundary (a fraction of the footprint's radius, `falloff=`):\n\n"
             + table(["case"] + [f"falloff {f:g}" for f in FALLOFFS], falloff_rows))
    # GTT-MVE keeps detail up to a local similarity: where the correspondence stretches the
    # texture, its relief grows with it. hold_relief (default) encodes it divided by the stretch.
    hold_rows = []
    for label, mesh, centre, radius in CASES:
        V, F, patch = load_case(mesh, centre, radius)
        for tname, h in tex.items():
            row = [label, tname, None, None]
            for hold in (True, False):
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    r = transfer((V, F), patch, h, resolution=RESOLUTION, hold_relief=hold, match_relief=False)
                q = r.quality
                if hold:
                    row[2] = f"{q['area_stretch'][0]:.2f}-{q['area_stretch'][1]:.2f}"
                    row[3] = fmt(r.report["hold_relief"]["smallest_factor"])
                row += [fmt(q["relief_gain"]), fmt(q["max_distance_from_base"] / q["relief_requested"]),
                        r.report["iterations"], "yes" if q["ok"] else "no"]
            hold_rows.append(row)
            print(" | ".join(str(v) for v in row), flush=True)
    text += ("\n\nEvery case of `benchmarks/quality.py` and its three height maps, GTT-MVE with the relief held "
             "where the correspondence stretches the texture (`hold_relief=True`, default) and encoded as asked "
             "(`hold_relief=False`). *Area stretch*: 5th-95th percentile of the texture faces' area on the base "
             "over their own.\n\n"
             + table(["case", "texture", "area stretch", "smallest factor held", "relief gain (held)",
                      "distance / asked (held)", "its (held)", "ok (held)", "relief gain (as asked)",
                      "distance / asked (as asked)", "its (as asked)", "ok (as asked)"], hold_rows))
    write_section("relief", f"## Relief gain: texture size, amplitude and registration (`python benchmarks/relief_diagnosis.py`)\n\n"
                  f"{machine()}; {RESOLUTION}², relief 5% of the patch diameter, pipeline defaults. The gain is "
                  "std ratio × correlation. Sized by the boundary's length (the paper's rule) the texture is "
                  "larger than the area it covers (a boundary of mesh edges zigzags) and shrinks in the solve, "
                  "its relief with it, even on a plane; sized by the patch's area the gain is close to 1.\n\n"
                  + text + "\n")
    print(text)


if __name__ == "__main__":
    main()
