"""The fold-guarded transfer against the texture's resolution: the same patch, finer height maps.

    python benchmarks/texture_resolution.py [--sizes 96 144 192]

quality.py measures its cases at 96²; a user may well ask for twice that. Here two of its
patches (the demo patch of Spot, the bunny's back) take the bundled gravel and the bricks at
each size (longer side), GTT-MVE defaults (the relief 5% of the patch diameter, as there). Each
row: the texture's vertices, then per solve the transfer made (the paper's energy, and the fold
guard's where that folded or crossed) its Gauss-Newton steps, the steps the line search cut
below 1/8 (``report["solves"]``'s ``cut_steps``), the careful steps among them, the
preconditioner refreshes and CG iterations; and the output's folds, crossings, relief gain,
the gate's verdict and the whole transfer's time (warm: a first transfer at each size compiles
first, untimed).

What it asks: the guarded solve is the one that slows down on rough textures (the barrier
blocks the steps: a few faces that the Gauss-Newton model sees no barrier on would fold at
the full step, and the line search cuts it); does that grow with the resolution, and where
does its time go?

Run: ``python benchmarks/texture_resolution.py`` (about 25 minutes on 2 cores, most of it the
bricks at 192²; ``--sizes 96 144`` for a shorter run); prints a table and rewrites its section
of RESULTS.md.
"""

from __future__ import annotations

import argparse

import jax

jax.config.update("jax_enable_x64", True)

from _common import fmt, machine, table, write_section  # noqa: E402
from quality import CASES, load_case, run, textures  # noqa: E402

PATCHES = ("spot (demo patch)", "bunny (back)")
TEXTURES = ("gravel (bundled)", "bricks (skimage)")


def _solves(report):
    """Each solve's steps (cut, careful), refreshes and CG iterations, in the order made."""
    return "; ".join(f"{s['stage']}: {s['iterations']} ({s['cut_steps']} cut, {s['careful_steps']} careful), "
                     f"{s['preconditioner_refreshes']} refreshes, {s['cg_iterations']} CG"
                     for s in report["solves"])


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", type=int, nargs="+", default=[96, 144, 192])
    args = p.parse_args()
    tex = textures()
    rows = []
    for label, mesh, centre, radius in CASES:
        if label not in PATCHES:
            continue
        V, F, patch = load_case(mesh, centre, radius)
        for size in args.sizes:
            run(V, F, patch, tex[TEXTURES[0]], resolution=size)  # compiles this size's programs
            for name in TEXTURES:
                result, seconds = run(V, F, patch, tex[name], resolution=size)
                rp, q = result.report, result.report["quality"]
                rows.append([label, name, f"{size}²", f"{rp['texture_vertices']:,}", _solves(rp),
                             sum(s["iterations"] for s in rp["solves"]), q["flipped_faces"], q["self_intersections"],
                             f"{q['relief_gain']:.3g}", "yes" if q["ok"] else "no", fmt(seconds)])
                print(rows[-1], flush=True)
    header = ["case", "texture", "size", "texture vertices", "solves: steps (cut, careful), refreshes, CG",
              "steps in all", "folds", "self-int.", "relief gain", "ok", "time (s)"]
    text = (f"## The fold-guarded transfer against the texture's resolution (`python benchmarks/texture_resolution.py`)"
            f"\n\n{machine()}. Two of quality.py's patches, the bundled gravel and the bricks resampled to each size "
            "(longer side), relief 5% of the patch diameter, GTT-MVE defaults; warm (a transfer at each size "
            "compiled first). *cut*: steps the line search cut below 1/8; *careful*: the careful steps among "
            "the solve's moves (a stop met right after a cut step waits for one).\n\n" + table(header, rows))
    print(text)
    write_section("texture_resolution", text)


if __name__ == "__main__":
    main()
