"""Random patches: the default transfer on geodesic disks nobody chose, and the quality gate's verdict.

    python benchmarks/random_patches.py [--seed 7] [--per-mesh 4] [--resolution 64] [--texture gravel]

For each bundled mesh (spot, bunny, teddy, fertility, camelhead), ``--per-mesh`` geodesic disks
at random centres with random radii (8-30% of the mesh's size), the bundled gravel (or
``--texture``: ``terrain`` or ``bricks``, quality.py's other two height maps) at
``--resolution``, every other setting the default. Each row: the patch, the correspondence
used, the area stretch (5th-95th percentile), folded faces, self-intersecting pairs, the
vertices whose relief the crossing limit cut, the texture's smallest seam angle, the relief
achieved against asked, the largest distance from the base against the relief asked, the
Gauss-Newton steps of all its solves and how many the line search cut, the time, the
gate's verdict and its first complaint, or the error a patch that cannot be used raises. quality.py measures chosen cases in depth; this one asks how
often a user's arbitrary choice goes through. A seed other than 7 writes a section of its own in
RESULTS.md (seed 7's stays), and so does another texture (on the same disks as that seed's gravel run).
"""

from __future__ import annotations

import argparse
import time
import warnings

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import gttjax  # noqa: E402
from gttjax.errors import GTTError  # noqa: E402
from gttjax.geometry import geodesic_disk_patch  # noqa: E402
from gttjax.pipeline import transfer  # noqa: E402

from _common import fmt, machine, solve_steps, table, write_section  # noqa: E402
from quality import DATA, textures  # noqa: E402

TEXTURES = {"gravel": "gravel (bundled)", "terrain": "terrain (USGS DEM)", "bricks": "bricks (skimage)"}

MESHES = ("spot.obj", "bunny.off", "teddy.obj", "fertility.off", "camelhead.off")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--per-mesh", type=int, default=4)
    p.add_argument("--resolution", type=int, default=64)
    p.add_argument("--texture", choices=sorted(TEXTURES), default="gravel")
    args = p.parse_args()
    rng = np.random.default_rng(args.seed)
    heights = textures()[TEXTURES[args.texture]]
    rows, passed, flagged, refused = [], 0, 0, 0
    for name in MESHES:
        V, F = gttjax.load_mesh(DATA / name)
        size = np.ptp(V, axis=0).max()
        for _ in range(args.per_mesh):
            centre, fraction = int(rng.integers(len(V))), float(rng.uniform(0.08, 0.3))
            head = [name, centre, f"{fraction:.3f}"]
            try:
                patch = geodesic_disk_patch(V, F, centre, fraction * size)
                t = time.perf_counter()
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    result = transfer((V, F), patch, heights, resolution=args.resolution)
                seconds = time.perf_counter() - t
            except GTTError as exc:
                refused += 1
                rows.append(head + ["-"] * 11 + [f"{type(exc).__name__}: {str(exc)[:90]}"])
                print(rows[-1], flush=True)
                continue
            q, cut = result.quality, result.report["relief_limit"]
            limited = (f"{cut['limited_vertices']} of {result.report['texture_vertices']} "
                       f"({'; '.join(map(str, cut['crossings']))} pairs before)" if cut["rounds"] else "-")
            passed, flagged = passed + bool(q["ok"]), flagged + (not q["ok"])
            rows.append(head + [patch.n_vertices, result.report["correspondence"],
                                f"{q['area_stretch'][0]:.2f}-{q['area_stretch'][1]:.2f}", q["flipped_faces"],
                                q["self_intersections"], limited, fmt(q["texture_seam_min_angle"]), fmt(q["relief_gain"]),
                                fmt(q["max_distance_from_base"] / q["relief_requested"]), solve_steps(result.report), fmt(seconds),
                                "ok" if q["ok"] else q["problems"][0][:90]])
            print(rows[-1], flush=True)
    text = table(["mesh", "centre", "radius / size", "patch vertices", "correspondence", "area stretch", "folds",
                  "self-int.", "relief cut at", "texture seam (°)", "relief gain", "distance / asked",
                  "GN steps in solves (cut)", "time (s)", "verdict"], rows)
    print(text)
    # Each seed its own section: a run with another seed adds its table and keeps seed 7's.
    name, command = "random_patches", "python benchmarks/random_patches.py"
    if args.seed != 7:
        name, command = f"random_patches_seed{args.seed}", f"{command} --seed {args.seed}"
    if args.texture != "gravel":
        name, command = f"{name}_{args.texture}", f"{command} --texture {args.texture}"
    write_section(name, f"## Random patches (`{command}`)\n\n"
                  f"{machine()}; seed {args.seed}, {args.per_mesh} geodesic disks per mesh (radius 8-30% of its "
                  f"size), {TEXTURES[args.texture]} at {args.resolution}², defaults. *Relief cut at*: the texture "
                  "vertices whose relief `limit_relief` (default) cut where faces crossed, and the crossing pairs "
                  "before each cut. *GN steps in solves (cut)*: the Gauss-Newton steps of all the transfer's "
                  "solves (`report[\"solves\"]`: the paper's energy, the fold guard's, the relief limit's), and "
                  "how many of them the line search cut below 1/8 (`gauss_newton.CUT`): the fold barrier "
                  f"blocking the steps. {passed} passed the quality gate, "
                  f"{flagged} flagged, {refused} raised an error naming why the patch cannot be used.\n\n"
                  f"{text}\n")


if __name__ == "__main__":
    main()
