"""Output quality on real meshes and real, rough textures (issue 8).

For bundled meshes x textures x methods, runs ``gttjax.pipeline.transfer`` at its defaults
(disk footprint, MVE λ = 1 / NCC, LAP λ = 10, rate 20, relief 5% of the patch diameter
unless stated) and prints its quality figures: folded faces, self-intersecting face pairs,
the smallest angles on both sides of the seam, relief asked vs achieved (``relief_gain``),
iterations and time. Then

* the encoding bent onto the base (default) against the paper's flat one, and a flat texture's
  distance from the patch both ways;
* the correspondence evened out by area (default) against the paper's harmonic one, and a
  flat texture through each;
* the fold guard (default) against the paper's energy alone, and the seam-handle option
  against the default, on the same cases;
* the default MVE solver against ``gn-direct`` (exact steps) at tol 1e-8 on rough textures,
  both from the pipeline's start (the displacement mapping);
* the self-intersection check on 50k faces (median of 5);
* renders of one result, whole and the seam close up, into ``docs/``.

Run: ``pip install ".[bench]" && python benchmarks/quality.py`` (about 22 minutes on 2 cores);
it prints the tables and rewrites the ``quality`` section of ``RESULTS.md``.
"""

from __future__ import annotations

import statistics
import time
import warnings
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import gttjax  # noqa: E402
from gttjax.cli import DEMO_CENTER, DEMO_RADIUS, data_path  # noqa: E402
from gttjax.geometry import geodesic_disk_patch  # noqa: E402
from gttjax.metrics import hausdorff_surfaces, point_to_surface  # noqa: E402
from gttjax.models import solve_mve  # noqa: E402
from gttjax.pipeline import mesh_texture, transfer  # noqa: E402
from gttjax.pipeline.texture import read_heightmap  # noqa: E402
from gttjax.quality import self_intersecting_pairs  # noqa: E402
from gttjax.render import polydata  # noqa: E402

from _common import fmt, machine, solve_steps, table, write_section  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"
RESOLUTION = 96

# (label, mesh file[@subdivisions], patch centre: a point, a vertex id, "top"/"ztop" for the
# vertex of largest y/z, or "inner" for the vertex farthest from the mesh's own boundary;
# geodesic radius as a fraction of the mesh's size, or ("abs", length))
CASES = [
    ("spot (demo patch)", "spot.obj", DEMO_CENTER, ("abs", DEMO_RADIUS)),
    ("spot x4 (subdivided)", "spot.obj@1", DEMO_CENTER, ("abs", DEMO_RADIUS)),
    ("bunny (back)", "bunny.off", 3310, 0.2),
    ("bunny (ear tip)", "bunny.off", "top", 0.25),
    ("teddy (side)", "teddy.obj", 1516, 0.2),
    ("fertility", "fertility.off", "ztop", 0.08),
    ("camelhead", "camelhead.off", "inner", 0.15),
]


def textures():
    from skimage import data as skd

    return {
        "gravel (bundled)": read_heightmap(data_path("gravel_160.png")),
        "terrain (USGS DEM)": np.load(DATA / "jacksboro_dem_256.npy").astype(np.float64),
        "bricks (skimage)": np.asarray(skd.brick(), dtype=np.float64),
    }


def load_case(mesh, centre, radius):
    name, _, level = mesh.partition("@")
    V, F = gttjax.load_mesh(DATA / name)
    if level:
        import igl

        V, F = igl.upsample(V, F, int(level))
    size = float(np.ptp(V, axis=0).max())
    if isinstance(centre, str):
        if centre in ("top", "ztop"):
            centre = int(np.argmax(V[:, 1 if centre == "top" else 2]))
        else:
            (loop,) = gttjax.geometry.boundary_loops(F, len(V))
            far = np.min(np.linalg.norm(V[:, None] - V[loop][None], axis=2), axis=1)
            centre = int(np.argmax(far))
    r = radius[1] if isinstance(radius, tuple) else radius * size
    center = np.asarray(centre, dtype=float) if not isinstance(centre, int) else centre
    return V, F, geodesic_disk_patch(V, F, center, r)


def _guard_start(report):
    """Where the fold guard's solve started, for the table."""
    if not report.get("used"):
        return "—"
    if report.get("start") == "paper's minimiser":
        return "paper's minimiser"
    return f"displacement x {fmt(report['start_relief'])}"


def run(V, F, patch, texture, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t = time.perf_counter()
        result = transfer((V, F), patch, texture, **kw)
        return result, time.perf_counter() - t


def spread(q):
    """The correspondence's area stretch, 5th-95th percentile."""
    lo, hi = q["area_stretch"]
    return f"{lo:.2f}-{hi:.2f}"


def row(label, tname, method, result, seconds):
    r, q = result.report, result.report["quality"]
    return [label, tname, method, r["patch_vertices"], r["texture_vertices"], q["flipped_faces"],
            q["self_intersections"], fmt(q["seam_min_angle"]), fmt(q["texture_seam_min_angle"]),
            fmt(q["relief_requested"]), fmt(q["relief_gain"]),
            fmt(q["max_distance_from_base"] / q["relief_requested"]), spread(q), r["iterations"],
            solve_steps(r), r["reason"].split(":")[0],
            "yes" if q["ok"] else "no", fmt(seconds)]


HEADER = ["case", "texture", "method", "patch verts", "texture verts", "folds", "self-int.",
          "seam angle base side (°)", "seam angle texture side (°)", "relief asked", "relief gain",
          "distance / asked", "area stretch", "its", "GN steps in solves (cut)", "stop", "ok", "time (s)"]


def main():
    tex = textures()
    rows, seam_rows, guard_rows, scale_rows, kept, kept_time = [], [], [], [], {}, {}
    bend_rows, flat_rows, outline_rows, corr_rows = [], [], [], []
    for label, mesh, centre, radius in CASES:
        V, F, patch = load_case(mesh, centre, radius)
        # A flat texture: how far the result lies from the patch (the reproduction of the
        # base), bent onto the base (default) and encoded flat (the paper).
        flat_row = [label]
        for kw in (dict(), dict(bend=False), dict(correspondence="harmonic")):
            flat, _ = run(V, F, patch, np.zeros((RESOLUTION, RESOLUTION)), resolution=RESOLUTION, **kw)
            diameter = np.ptp(V[patch.vertex_ids], axis=0).max()
            tV, tF = texture_part(flat)
            off = np.abs(point_to_surface(tV, V[patch.vertex_ids], patch.faces))
            flat_row += [fmt(np.median(off) / diameter * 100),
                         fmt(hausdorff_surfaces(V[patch.vertex_ids], patch.faces, tV, tF, n_points=4000)
                             / diameter * 100)]
        flat_rows.append(flat_row)
        print(flat_row, flush=True)
        for tname, h in tex.items():
            methods = ("mve", "ncc", "lap") if label.startswith("spot (demo") else ("mve",)
            for method in methods:
                result, sec = run(V, F, patch, h, method=method, resolution=RESOLUTION)
                rows.append(row(label, tname, method, result, sec))
                print(" | ".join(str(c) for c in rows[-1]), flush=True)
                if method == "mve":
                    kept[(label, tname)] = (V, F, patch, result)
                    kept_time[(label, tname)] = sec
            unbent, sec_flat = run(V, F, patch, h, resolution=RESOLUTION, bend=False)
            a, b = kept[(label, tname)][3].report, unbent.report
            bend_rows.append([label, tname, fmt(a["quality"]["relief_gain"]), fmt(b["quality"]["relief_gain"]),
                              fmt(a["quality"]["max_distance_from_base"] / a["quality"]["relief_requested"]),
                              fmt(b["quality"]["max_distance_from_base"] / b["quality"]["relief_requested"]),
                              a["quality"]["flipped_faces"], b["quality"]["flipped_faces"],
                              a["quality"]["self_intersections"], b["quality"]["self_intersections"],
                              a["iterations"], b["iterations"], fmt(kept_time[(label, tname)]), fmt(sec_flat)])
            rounded, sec_round = run(V, F, patch, h, resolution=RESOLUTION, outline="round")
            a, b = kept[(label, tname)][3].report, rounded.report
            outline_rows.append([label, tname, a["outline"], fmt(a["quality"]["texture_seam_min_angle"]),
                                 fmt(b["quality"]["texture_seam_min_angle"]), fmt(a["quality"]["relief_gain"]),
                                 fmt(b["quality"]["relief_gain"]), a["quality"]["flipped_faces"],
                                 b["quality"]["flipped_faces"], a["quality"]["self_intersections"],
                                 b["quality"]["self_intersections"], a["texture_vertices"], b["texture_vertices"],
                                 a["iterations"], b["iterations"], fmt(kept_time[(label, tname)]), fmt(sec_round)])
            harmonic, sec_h = run(V, F, patch, h, resolution=RESOLUTION, correspondence="harmonic")
            a, b = kept[(label, tname)][3].report, harmonic.report
            qa, qb = a["quality"], b["quality"]
            corr_rows.append([label, tname, a["correspondence"], spread(qa), spread(qb),
                              fmt(qa["max_distance_from_base"] / qa["relief_requested"]),
                              fmt(qb["max_distance_from_base"] / qb["relief_requested"]),
                              fmt(qa["relief_gain"]), fmt(qb["relief_gain"]), fmt(qa["texture_seam_min_angle"]),
                              fmt(qb["texture_seam_min_angle"]), qa["flipped_faces"], qb["flipped_faces"],
                              qa["self_intersections"], qb["self_intersections"], "yes" if qa["ok"] else "no",
                              "yes" if qb["ok"] else "no", a["iterations"], b["iterations"],
                              fmt(kept_time[(label, tname)]), fmt(sec_h)])
            # (match_relief=False: the sizing's own relief; matching would raise a short one.)
            by_boundary, _ = run(V, F, patch, h, resolution=RESOLUTION, scale_by="boundary", match_relief=False)
            a, b = kept[(label, tname)][3].report["quality"], by_boundary.report["quality"]
            scale_rows.append([label, tname, fmt(a["relief_gain"]), fmt(b["relief_gain"]), a["flipped_faces"],
                               b["flipped_faces"], a["self_intersections"], b["self_intersections"],
                               fmt(a["texture_seam_min_angle"]), fmt(b["texture_seam_min_angle"])])
            if label.startswith(("bunny", "teddy", "spot (demo")):
                with_seam, _ = run(V, F, patch, h, resolution=RESOLUTION, seam_handles=True)
                unguarded, sec_u = run(V, F, patch, h, resolution=RESOLUTION, fold_guard=False,
                                       limit_relief=False)
                a, b = kept[(label, tname)][3].report["quality"], with_seam.report["quality"]
                seam_rows.append([label, tname, a["flipped_faces"], b["flipped_faces"], a["self_intersections"],
                                  b["self_intersections"], fmt(a["texture_seam_min_angle"]),
                                  fmt(b["texture_seam_min_angle"])])
                u, g = unguarded.report, kept[(label, tname)][3].report
                guard_rows.append([label, tname, u["quality"]["flipped_faces"], g["quality"]["flipped_faces"],
                                   u["quality"]["self_intersections"], g["quality"]["self_intersections"],
                                   fmt(u["quality"]["relief_gain"]), fmt(g["quality"]["relief_gain"]),
                                   u["iterations"], g["iterations"], _guard_start(g["fold_guard"]),
                                   fmt(sec_u), fmt(kept_time[(label, tname)])])
        if label.startswith("spot (demo"):
            detail, sec = run(V, F, patch, mesh_texture(*gttjax.load_mesh(DATA / "three_peaks.off")))
            rows.append(row(label, "three_peaks (3D detail)", "mve", detail, sec))
            print(" | ".join(str(c) for c in rows[-1]), flush=True)

    # Default (preconditioned CG, inexact Newton) vs exact steps, tol 1e-8, rough textures.
    solver_rows = []
    for label, tname in (("spot (demo patch)", "gravel (bundled)"), ("spot (demo patch)", "terrain (USGS DEM)"),
                         ("bunny (back)", "gravel (bundled)")):
        result = kept[(label, tname)][3]
        problem = result.problem
        # A start under the barrier: the displacement mapping scaled by the fold guard's start_relief
        # (the guard's own start where its restart from the paper's minimiser leaves a fold).
        t = result.report["fold_guard"].get("start_relief") or 1.0
        start = result.correspondence.displaced(t * result.correspondence.offsets)[problem.layout.unknown_ids]
        default = solve_mve(problem, tol=1e-8, init=start, max_iterations=200)
        direct = solve_mve(problem, tol=1e-8, init=start, solver="gn-direct", max_iterations=200)
        rel = (default.energy - direct.energy) / direct.energy  # negative: the default went lower
        solver_rows.append([label, tname, fmt(default.energy, 10), fmt(direct.energy, 10), fmt(rel, 2),
                            default.iterations, direct.iterations, default.reason, direct.reason])
        print(solver_rows[-1], flush=True)

    # The self-intersection check on 50k faces (a bent 160x160 grid; the test suite checks it).
    x, y = np.meshgrid(np.linspace(0, 1, 160), np.linspace(0, 1, 160))
    V = np.column_stack([x.ravel(), y.ravel(), 0.1 * np.sin(6 * x.ravel())])
    F = gttjax.heightmap_mesh(np.zeros((160, 160)))[1]
    times = []
    for _ in range(5):
        t = time.perf_counter()
        self_intersecting_pairs(V, F)
        times.append(time.perf_counter() - t)
    si_time = statistics.median(times)
    print(f"self-intersection check, {F.shape[0]} faces: median {si_time:.2f} s", flush=True)

    render_notes = render(*kept[("spot (demo patch)", "gravel (bundled)")])

    text = (
        f"## Output quality (`python benchmarks/quality.py`)\n\n{machine()}. Height maps resampled to "
        f"{RESOLUTION}² (longer side), relief 5% of the patch diameter (boundary length / π), defaults "
        "otherwise; detail mesh at its own resolution. *Seam angle base side*: smallest angle of the base "
        "faces along the seam (the base is not split for height maps, so this is the base's own). *Relief "
        "gain*: least-squares slope of achieved against requested offsets from the base (1 = the asked "
        "relief). *Distance / asked*: the largest distance of a texture vertex from the base along the base "
        "normal, over the relief asked (about 1 when the relief sits on the base). *Area stretch*: each texture "
        "face's area on the base through the correspondence over its own, 5th-95th percentile (1-1 on a "
        "developable patch). *its*: the last solve's Gauss-Newton steps; *GN steps in solves (cut)*: those of "
        "all the transfer's solves (`report[\"solves\"]`: the paper's energy, the fold guard's, the relief "
        "limit's), and how many of them the line search cut below 1/8 (`gauss_newton.CUT`: the fold barrier "
        "blocking the steps). *ok*: the quality gate's verdict (`report[\"quality\"][\"ok\"]`). One run per "
        "row.\n\n"
        + table(HEADER, rows)
        + "\n\n### The fold guard (default) against the paper's energy alone (`fold_guard=False, limit_relief=False`), MVE\n\n"
        + "The default solves the paper's energy first and uses the guard only when that folds or crosses. *guard's start*: where the guarded solve started (`report[\"fold_guard\"][\"start\"]`): the paper's minimiser, its close-to-folding faces on the finite penalty, or, where that left a fold, the displacement mapping times the fraction given (— : the guard was not needed). *its guarded* counts the guarded solve's iterations, *time guarded* is the whole default transfer (both solves).\n\n"
        + table(["case", "texture", "folds unguarded", "folds guarded", "self-int. unguarded", "self-int. guarded",
                 "relief gain unguarded", "relief gain guarded", "its unguarded", "its guarded", "guard's start",
                 "time unguarded (s)", "time guarded (s)"], guard_rows)
        + "\n\n### The encoding bent onto the base (default) against the flat one (`bend=False`, the paper's), MVE\n\n"
        + "*distance / asked*: the largest distance of a texture vertex from the base along the base normal, "
          "over the relief asked for (about 1 when the relief sits on the base; a texture that sags off the "
          "base between the handles adds its sag).\n\n"
        + table(["case", "texture", "relief gain bent", "relief gain flat", "distance / asked bent",
                 "distance / asked flat", "folds bent", "folds flat", "self-int. bent", "self-int. flat",
                 "its bent", "its flat", "time bent (s)", "time flat (s)"], bend_rows)
        + f"\n\nA flat texture ({RESOLUTION}² of zeros) transferred at the defaults, in % of the patch's "
          "diameter: the median distance of its vertices from the patch, and the symmetric Hausdorff distance "
          "between the result and the patch (4000 sample points a side; on a coarse base it is set by the "
          "base's facets and corners, which a fine smooth texture does not copy).\n\n"
        + table(["case", "median bent (default)", "median flat encoding", "median harmonic map",
                 "Hausdorff bent", "Hausdorff flat", "Hausdorff harmonic map"],
                [[r[0], r[1], r[3], r[5], r[2], r[4], r[6]] for r in flat_rows])
        + "\n\n### The correspondence evened out by area (`correspondence=\"balanced\"`, default) against the "
          "paper's harmonic disk map (`correspondence=\"harmonic\"`), MVE\n\n"
          "*used*: `balanced`, or `harmonic` where the harmonic map was kept (within 30% of an isometry's "
          "distortion energy already, or not injective). A flat texture through each: the table above (*harmonic map* columns).\n\n"
        + table(["case", "texture", "used", "area stretch balanced", "area stretch harmonic",
                 "distance / asked balanced", "distance / asked harmonic", "relief gain balanced",
                 "relief gain harmonic", "texture seam angle balanced", "texture seam angle harmonic",
                 "folds balanced", "folds harmonic", "self-int. balanced",
                 "self-int. harmonic", "ok balanced", "ok harmonic", "its balanced", "its harmonic",
                 "time balanced (s)", "time harmonic (s)"], corr_rows)
        + "\n\n### The texture cut to the patch boundary's corners (`outline=\"patch\"`, default) against the "
          "plain circle (`outline=\"round\"`), MVE\n\n"
          "*outline used*: `patch`, or `round` where the default fell back to the circle (a boundary finer than "
          "two pixels per edge). *texture seam angle*: the smallest angle of the texture faces along the seam.\n\n"
        + table(["case", "texture", "outline used", "texture seam angle patch", "texture seam angle round",
                 "relief gain patch", "relief gain round", "folds patch", "folds round", "self-int. patch",
                 "self-int. round", "texture verts patch", "texture verts round", "its patch", "its round",
                 "time patch (s)", "time round (s)"], outline_rows)
        + "\n\n### Texture sized by the patch's area (default) against the paper's boundary-length rule "
          "(`scale_by=\"boundary\"`, with `match_relief=False`: the relief that sizing gives), MVE\n\n"
        + table(["case", "texture", "relief gain area", "relief gain boundary", "folds area", "folds boundary",
                 "self-int. area", "self-int. boundary", "texture seam angle area", "texture seam angle boundary"],
                scale_rows)
        + "\n\n### Seam handles (`seam_handles=True`) against the default, MVE\n\n"
        + table(["case", "texture", "folds default", "folds seam handles", "self-int. default",
                 "self-int. seam handles", "texture seam angle default", "texture seam angle seam handles"],
                seam_rows)
        + "\n\n### Default MVE solver vs exact steps (`gn-direct`), tol 1e-8\n\n"
        + table(["case", "texture", "J default", "J gn-direct", "(J default - J gn-direct) / J gn-direct", "its default",
                 "its gn-direct", "stop default", "stop gn-direct"], solver_rows)
        + f"\n\nSelf-intersection check on a 50,562-face grid: median {si_time:.2f} s of 5.\n\n"
        + render_notes
    )
    print(text)
    write_section("quality", text)


def texture_part(result):
    """The texture's faces of a result, as their own ``(V, F)``."""
    # The output's last len(problem.faces) faces are the texture's, including any with all three
    # corners on the seam (a sharp corner of the outline), which have no texture vertex.
    faces = result.faces[len(result.faces) - len(result.problem.faces):]
    used, inv = np.unique(faces, return_inverse=True)
    return result.vertices[used], inv.reshape(-1, 3)


def render(V, F, patch, result):
    """The spot/gravel result whole and at the seam, into docs/ (needs pyvista)."""
    try:
        import pyvista as pv
    except ImportError:
        return "Renders skipped (pyvista missing).\n"
    pv.OFF_SCREEN = True
    VT, FT = result.vertices, result.faces
    tex_faces = np.arange(len(FT) - len(result.problem.faces), len(FT))
    mesh = polydata(VT, FT)
    colour = np.zeros(len(FT))
    colour[tex_faces] = 1
    mesh.cell_data["texture"] = colour
    seam = result.correspondence.output_ids[result.problem.layout.fixed_ids]
    centre = VT[FT[tex_faces]].reshape(-1, 3).mean(axis=0)
    normal = centre - V.mean(axis=0)
    normal /= np.linalg.norm(normal)
    extent = np.ptp(VT[FT[tex_faces]].reshape(-1, 3), axis=0).max()
    up = (0, 0, 1) if abs(normal[2]) < 0.9 else (0, 1, 0)
    shots = {"quality_spot_gravel.png": (centre, 1.8 * extent), "quality_spot_gravel_seam.png": (VT[seam[0]], 0.35 * extent)}
    for name, (focus, dist) in shots.items():
        plotter = pv.Plotter(off_screen=True, window_size=[900, 700])
        plotter.set_background("white")
        plotter.add_mesh(mesh, scalars="texture", cmap=["#d0d0d0", "#e3a857"], show_scalar_bar=False,
                         show_edges=name.endswith("seam.png"), edge_color="#555555", line_width=0.5)
        plotter.camera_position = [tuple(focus + dist * normal), tuple(focus), up]
        plotter.screenshot(str(ROOT / "docs" / name))
        plotter.close()
    return ("Renders: `docs/quality_spot_gravel.png` (the result) and `docs/quality_spot_gravel_seam.png` "
            "(the seam close up, edges drawn).\n")


if __name__ == "__main__":
    main()
