"""The paper's Examples 1-3 (§7), rerunnable: shape preservation, the λ sweep, GTT-DM.

    python benchmarks/paper_examples.py [--size 150] [--seeds 3] [--quick]

* **Example 1 (shape preservation).** A flat ``size``² texture on a unit sphere, a unit open
  cylinder and a free-form surface (Spot), geodesic-disk patches, handle rates r = 1, 5, 20,
  50, 80, 95, 99 %, GTT-LAP / NCC / MVE: the symmetric point-to-surface Hausdorff distance
  ``d_H(M_I, M_T)`` between base and result, median and spread (min-max) over ``--seeds``
  handle draws. The paper's ``m = ⌊n_P r / 100⌋`` counts all patch vertices; gttjax draws
  handles among the patch's *interior* vertices (boundary vertices are Dirichlet already), so
  ``m = min(⌊n_P r / 100⌋, n_interior)`` and high rates plateau (the table shows m).
* **Example 2 (λ).** The bundled gravel map (relief 2% of the patch diameter) on the sphere
  for λ = 1e-6 ... 1e3 and the three methods: the final ``R(V)`` and ``λ g(V)``, and
  ``d_H(M_T, M_DT)`` to the exact displacement mapping; per-iteration ``R(V)``, ``λ g(V)`` and
  relief sections for three λ in ``docs/paper_example2.png``. Our Laplacian rows are
  normalised to a unit diagonal; the rows "lap (paper scaling)" solve the same problems with
  the paper's unnormalised cotangent Laplacian (``solve_lap(scaling="paper")``).
* **Example 3 (GTT-DM).** The same texture on sphere, cylinder and torus: ``d_H(M_DT, M_T)``
  between the exact displacement mapping (eq. 1, through the pipeline's own disk-map
  correspondence, ``TransferResult.correspondence.displaced()``) and each method's result,
  and the relief along a section (``docs/paper_example3.png``). Examples 2-3 use a 15% falloff
  of the relief towards the boundary (the glued boundary lies on the base; without it the
  displacement mapping has a cliff at the seam that dominates every distance).

The paper's methods run as the paper poses them, the texture encoded flat (``bend=False``);
the rows "mve bent" are gttjax's default GTT-MVE, its encoding bent onto the base.

Writes the ``paper`` section of ``benchmarks/RESULTS.md`` and the plots in ``docs/``.
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np
import trimesh

from _common import fmt, machine, table, write_section
from gttjax.cli import data_path
from gttjax.geometry import geodesic_disk_patch, load_mesh
from gttjax.metrics import hausdorff_surfaces
from gttjax.models import solve_lap
from gttjax.pipeline import transfer
from gttjax.pipeline.texture import read_heightmap
from gttjax.pipeline.transfer import QualityWarning

METHODS = ("lap", "ncc", "mve")
BENT = "mve bent"  # gttjax's default GTT-MVE, not the paper's: its rows come after the paper's methods
RATES = (1, 5, 20, 50, 80, 95, 99)
LAMBDAS = (1e-6, 1e-4, 1e-2, 1, 1e1, 1e2, 1e3)
# Examples 2-3 ramp the relief to zero over the outer 15% of the footprint: the glued boundary
# lies on the base, while the displacement mapping of a map that is not zero there has a cliff
# at the seam, which would dominate every Hausdorff distance.
FALLOFF = 0.15


def unit_sphere():
    m = trimesh.creation.icosphere(subdivisions=5)  # 10242 vertices
    return np.asarray(m.vertices), np.asarray(m.faces)


def unit_cylinder(n_around=160, n_along=120):
    """An open cylinder of radius 1 and height 2 (no caps), quads split into triangles."""
    t = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    z = np.linspace(-1, 1, n_along)
    T, Z = np.meshgrid(t, z)
    V = np.stack([np.cos(T).ravel(), np.sin(T).ravel(), Z.ravel()], axis=1)
    i, j = np.meshgrid(np.arange(n_along - 1), np.arange(n_around), indexing="ij")
    a = (i * n_around + j).ravel()
    b = (i * n_around + (j + 1) % n_around).ravel()
    c, d = a + n_around, b + n_around
    return V, np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])


def torus():
    m = trimesh.creation.torus(major_radius=1.0, minor_radius=0.4, major_sections=160, minor_sections=64)
    return np.asarray(m.vertices), np.asarray(m.faces)


def spot():
    return load_mesh(data_path("spot.obj"))


# (base, patch centre, geodesic radius)
BASES = {
    "sphere": (unit_sphere, np.array([0.0, 0.0, 1.0]), 0.8),
    "cylinder": (unit_cylinder, np.array([1.0, 0.0, 0.0]), 0.7),
    "spot (free-form)": (spot, np.array([0.37, -0.15, 0.30]), 0.35),
    "torus": (torus, np.array([1.4, 0.0, 0.0]), 0.35),
}


def _run(V, F, patch, heights, method, **kw):
    """The paper's model (the texture encoded flat, ``bend=False``) unless ``method`` is
    ``"mve bent"`` (gttjax's default GTT-MVE: the encoding bent onto the base)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", QualityWarning)
        return transfer((V, F), patch, heights, method=method.split()[0], bend=method == BENT, **kw)


def example1(size, seeds, n_points):
    rows = []
    flat = np.zeros((size, size))
    for name in ("sphere", "cylinder", "spot (free-form)"):
        make, centre, radius = BASES[name]
        V, F = make()
        patch = geodesic_disk_patch(V, F, centre, radius)
        n_p = patch.n_vertices
        n_int = n_p - patch.boundary.size
        for rate in RATES:
            m = min(int(n_p * rate / 100), n_int)
            for method in METHODS + (BENT,):
                d = []
                for seed in range(seeds):
                    r = _run(V, F, patch, flat, method, rate=rate, seed=seed)
                    d.append(hausdorff_surfaces(V, F, r.vertices, r.faces, n_points=n_points, seed=seed))
                d = np.asarray(d) / np.ptp(V, axis=0).max()
                rows.append([name, n_p, rate, m, method, f"{np.median(d):.2e}", f"{d.min():.2e}-{d.max():.2e}"])
                print(rows[-1], flush=True)
    return table(["base", "patch vertices n_P", "r (%)", "handles m", "method",
                  "d_H(M_I, M_T) / base size (median)", "min-max over seeds"], rows), rows


def example2(size, n_points, plot=False):
    rows, runs = [], {}
    gravel = read_heightmap(data_path("gravel_160.png"))
    make, centre, radius = BASES["sphere"]
    V, F = make()
    patch = geodesic_disk_patch(V, F, centre, radius)
    for method in METHODS + ("lap (paper scaling)", BENT):
        for lam in LAMBDAS:
            t = time.perf_counter()
            r = _run(V, F, patch, gravel, method, resolution=size, height=0.02, lam=lam, falloff=FALLOFF)
            el = time.perf_counter() - t
            rep = r.report
            corr = r.correspondence
            V_dt = r.vertices.copy()
            V_dt[corr.output_ids] = corr.displaced()
            VT = r.vertices
            if method != "lap (paper scaling)":
                rep = {k: rep[k] for k in ("reconstruction", "constraint", "iterations", "converged")}
            else:
                # The paper's unnormalised cotangent Laplacian on the same problem.
                res = solve_lap(r.problem, scaling="paper")
                VT = r.vertices.copy()
                VT[corr.output_ids] = r.problem.full_vertices(res.vertices)
                rep = {"reconstruction": res.history["reconstruction"], "constraint": res.history["constraint"],
                       "iterations": res.iterations, "converged": res.converged}
            d = hausdorff_surfaces(V_dt, r.faces, VT, r.faces, n_points=n_points)
            rows.append([method, f"{lam:g}", f"{rep['reconstruction'][-1]:.3e}", f"{rep['constraint'][-1]:.3e}",
                         f"{d / (2 * radius):.2e}", rep["iterations"], "yes" if rep["converged"] else "no",
                         r.quality["flipped_faces"] if method != "lap (paper scaling)" else "n/a", fmt(el)])
            print(rows[-1], flush=True)
            runs[(method, lam)] = (rep["reconstruction"], rep["constraint"], corr.base_points, corr.base_normals,
                                   VT[corr.output_ids], corr.displaced(), centre)
    if plot:
        _plot_example2(runs)
    return table(["method", "λ", "R(V)", "λ g(V)", "d_H(M_T, M_DT) / patch diameter", "iterations",
                  "converged", "folded faces", "time (s)"], rows), rows


def _section(B, N, P, c, width=0.01):
    """Positions along a section through the patch centre and the offsets along the base normal."""
    n = c / np.linalg.norm(c)
    tangent = np.cross(n, [0.0, 1.0, 0.0] if abs(n[1]) < 0.9 else [1.0, 0.0, 0.0])
    tangent /= np.linalg.norm(tangent)
    band = np.abs((B - c) @ np.cross(n, tangent)) < width
    s_ = (B[band] - c) @ tangent
    order = np.argsort(s_)
    return s_[order], np.einsum("ij,ij->i", P[band] - B[band], N[band])[order]


def _plot_example2(runs):
    """R(V) and λ g(V) per iteration (MVE, NCC), and relief sections for three λ per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from pathlib import Path

    shown = (1e-4, 1e-2, 1, 1e2)
    fig, axes = plt.subplots(2, 3, figsize=(15, 7))
    for ax, method in zip(axes[0, :2], ("mve", "ncc")):
        for lam, colour in zip(shown, ("C0", "C1", "C2", "C3")):
            R, G = runs[(method, lam)][:2]
            ax.semilogy(R, "-o", ms=3, color=colour, label=f"R(V), λ={lam:g}")
            ax.semilogy(np.maximum(G, 1e-30), "--s", ms=3, color=colour, label=f"λg(V), λ={lam:g}")
        ax.set_title(f"GTT-{method.upper()}: energy terms per iteration", fontsize=9)
        ax.set_xlabel("iteration"), ax.legend(fontsize=6, ncol=2)
    ax = axes[0, 2]
    for method, style in zip(METHODS + ("lap (paper scaling)",), ("-o", "-s", "-^", "-x")):
        lams = [lam for lam in LAMBDAS if (method, lam) in runs]
        ax.loglog(lams, [runs[(method, lam)][0][-1] for lam in lams], style, ms=4, label=f"R(V), {method.upper()}")
        ax.loglog(lams, [max(runs[(method, lam)][1][-1], 1e-30) for lam in lams], "--" + style[1], ms=4,
                  label=f"λg(V), {method.upper()}")
    ax.set_title("final energy terms against λ", fontsize=9), ax.set_xlabel("λ"), ax.legend(fontsize=6, ncol=2)
    for ax, method in zip(axes[1], METHODS):
        for lam, colour in zip((1e-6, 1e-2, 1e3), ("C0", "C2", "C3")):
            _, _, B, N, P, P_dt, c = runs[(method, lam)]
            s_, off = _section(B, N, P, c)
            ax.plot(s_, off, color=colour, lw=0.9, label=f"λ={lam:g}")
        s_, exact = _section(B, N, P_dt, c)
        ax.plot(s_, exact, "k-", lw=0.6, label="GTT-DM (exact)")
        ax.set_title(f"GTT-{method.upper()}: relief along a section, three λ", fontsize=9)
        ax.set_xlabel("position along the section"), ax.set_ylabel("offset along the base normal")
        ax.legend(fontsize=7)
    fig.tight_layout()
    out = Path(__file__).resolve().parents[1] / "docs" / "paper_example2.png"
    fig.savefig(out, dpi=100)
    print("wrote", out)


def example3(size, n_points, plot):
    rows = []
    gravel = read_heightmap(data_path("gravel_160.png"))
    sections = {}
    for name in ("sphere", "cylinder", "torus"):
        make, centre, radius = BASES[name]
        V, F = make()
        patch = geodesic_disk_patch(V, F, centre, radius)
        for method in METHODS + (BENT,):
            r = _run(V, F, patch, gravel, method, resolution=size, height=0.02, falloff=FALLOFF)
            corr = r.correspondence
            V_dt = r.vertices.copy()
            V_dt[corr.output_ids] = corr.displaced()
            d = hausdorff_surfaces(V_dt, r.faces, r.vertices, r.faces, n_points=n_points)
            rows.append([name, method, f"{d / (2 * radius):.2e}", r.quality["flipped_faces"],
                         f"{r.quality['relief_gain']:.2f}"])
            print(rows[-1], flush=True)
            sections[(name, method)] = (corr.base_points, corr.base_normals, r.vertices[corr.output_ids],
                                        corr.displaced(), centre)
    if plot:
        _plot_sections(sections)
    return table(["base", "method", "d_H(M_DT, M_T) / patch diameter", "folded faces", "relief gain"], rows), rows


def _plot_sections(sections):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted({k[0] for k in sections})
    fig, axes = plt.subplots(1, len(names), figsize=(5 * len(names), 3.6))
    for ax, name in zip(axes, names):
        for method, style in zip(METHODS, ("-", "--", ":")):
            B, N, P, P_dt, c = sections[(name, method)]
            s_, offset = _section(B, N, P, c)  # height above the base
            ax.plot(s_, offset, style, label=f"GTT-{method.upper()}")
            if method == "mve":
                s_, exact = _section(B, N, P_dt, c)
                ax.plot(s_, exact, "k-", lw=0.6, label="GTT-DM (exact)")
        ax.set_title(f"{name}: relief along a section through the patch centre", fontsize=9)
        ax.set_xlabel("position along the section")
        ax.set_ylabel("offset along the base normal")
        ax.legend(fontsize=7)
    fig.tight_layout()
    from pathlib import Path

    out = Path(__file__).resolve().parents[1] / "docs" / "paper_example3.png"
    fig.savefig(out, dpi=110)
    print("wrote", out)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--size", type=int, default=150, help="texture resolution (paper: 150)")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--points", type=int, default=20000, help="surface samples per mesh for d_H")
    p.add_argument("--quick", action="store_true", help="64² textures, 1 seed, 4000 samples (a smoke run)")
    p.add_argument("--examples", type=int, nargs="+", default=[1, 2, 3])
    args = p.parse_args()
    if args.quick:
        args.size, args.seeds, args.points = 64, 1, 4000
    parts = [f"## The paper's Examples 1-3 (`python benchmarks/paper_examples.py`)\n\n{machine()}; texture "
             f"{args.size}², {args.seeds} seed(s), {args.points} surface samples per mesh for each Hausdorff "
             f"distance. Distances are relative (to the base's size in Example 1, to the patch diameter "
             f"2 × geodesic radius in Examples 2-3).\n"]
    if 1 in args.examples:
        text, _ = example1(args.size, args.seeds, args.points)
        parts.append(f"### Example 1: a flat texture, shape preservation against the handle rate\n\n{text}\n")
    if 2 in args.examples:
        text, _ = example2(args.size, args.points, plot=True)
        parts.append("### Example 2: λ, on the sphere with the gravel map (relief 2%)\n\n"
                     f"![per-iteration energy terms and sections](../docs/paper_example2.png)\n\n{text}\n")
    if 3 in args.examples:
        text, _ = example3(args.size, args.points, plot=True)
        parts.append("### Example 3: distance to the exact displacement mapping (GTT-DM)\n\n"
                     f"![cross-sections](../docs/paper_example3.png)\n\n{text}\n")
    print("\n".join(parts))
    write_section("paper", "\n".join(parts))


if __name__ == "__main__":
    main()
