"""Shared helpers of the benchmark scripts: problems, medians, RESULTS.md sections."""

from __future__ import annotations

import os
import platform
import re
import statistics
import time
from pathlib import Path

import jax
import numpy as np

# gttjax leaves JAX's configuration alone; its benchmarks compute in float64.
jax.config.update("jax_enable_x64", True)

RESULTS = Path(__file__).with_name("RESULTS.md")


def machine() -> str:
    from gttjax.solvers.cholesky import resolve_backend

    return (f"{os.cpu_count()} CPU cores, {platform.machine()}, Python {platform.python_version()}, "
            f"factorisation backend {resolve_backend()}")


def gravel_heights(n: int, amplitude: float = 0.02) -> np.ndarray:
    """The bundled gravel photograph as an n x n height map (a rough texture: pixel-scale
    relief), zero mean, largest |height| ``amplitude`` (units of the texture's side)."""
    from gttjax.pipeline.texture import _resample, read_heightmap

    h = _resample(read_heightmap(Path(__file__).resolve().parents[1] / "gttjax" / "data" / "gravel_160.png"), n)
    h = h - h.mean()
    return amplitude * h / np.abs(h).max()


def cylinder(n: int, seed: int = 0, rough: bool = False):
    """The benchmark problem: an n x n height map on a quarter cylinder, 20% handles, λ = 1;
    smooth random bumps, or (``rough``) the bundled gravel (:func:`gravel_heights`)."""
    from gttjax.examples import cylinder_problem
    from gttjax.models import build_problem

    P = cylinder_problem(n, rate=20.0, seed=seed, heights=gravel_heights(n) if rough else None)
    prob = build_problem(P.V_source, P.F_source, P.fixed_ids, P.fixed_positions, P.handle_ids,
                         P.handle_targets, lam=1.0)
    return P, prob


def host_seconds(before, after, names) -> float:
    """Seconds the host functions ``names`` spent between two ``host_call.host_time()`` readings
    (host calls run on XLA's threads, where cProfile does not look)."""
    return sum(after.get(n, (0, 0.0))[1] - before.get(n, (0, 0.0))[1] for n in names)


def median_time(fn, repeats: int = 3):
    """Median wall time of ``fn()`` over ``repeats`` runs, and the last result."""
    times, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


def texture_view(result):
    """Where a transfer's texture sits, for a camera: its faces (output vertex ids, the mesh's
    last ``len(problem.faces)`` rows), their centre, the mean base normal under it (unit), and
    the texture's extent (largest side of its bounding box)."""
    VT, FT = result.vertices, result.faces
    tex = FT[len(FT) - len(result.problem.faces):]
    points = VT[tex].reshape(-1, 3)
    normal = result.correspondence.base_normals.mean(axis=0)
    return tex, points.mean(axis=0), normal / np.linalg.norm(normal), np.ptp(points, axis=0).max()


def oblique_camera(centre, normal, extent):
    """A pyvista camera position looking at a texture (``texture_view``'s centre, mean base
    normal and extent) from above and to the side, y up."""
    side = np.cross(normal, [0.0, 0.0, 1.0])
    eye = centre + 2.2 * extent * (0.6 * normal + 0.8 * side / np.linalg.norm(side))
    return [tuple(eye), tuple(centre), (0, 1, 0)]


def table(header, rows) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def write_section(name: str, body: str) -> None:
    """Replace the section ``name`` of RESULTS.md (between markers), keeping the others."""
    start, end = f"<!-- {name}:start -->", f"<!-- {name}:end -->"
    text = RESULTS.read_text() if RESULTS.exists() else "# Benchmark results\n\nEach section is written by the script it names; rerun it to refresh.\n"
    block = f"{start}\n{body.rstrip()}\n{end}"
    if start in text:
        text = re.sub(re.escape(start) + ".*?" + re.escape(end), lambda m: block, text, flags=re.S)
    else:
        text = text.rstrip() + "\n\n" + block + "\n"
    RESULTS.write_text(text)


def fmt(x, digits=3):
    if isinstance(x, str):
        return x
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "-"
    return f"{x:.{digits}g}"


def solve_steps(report) -> str:
    """``"S in N (C cut)"``: the Gauss-Newton steps of all of a transfer's solves
    (``report["solves"]``), how many solves, and how many steps the line search cut below
    ``gauss_newton.CUT`` (the fold barrier blocking them)."""
    solves = report["solves"]
    return (f"{sum(s['iterations'] for s in solves)} in {len(solves)} "
            f"({sum(s['cut_steps'] for s in solves)} cut)")
