"""The ``gttjax`` command: ``gttjax demo`` and ``gttjax transfer``."""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
import time
from importlib import resources
from pathlib import Path

import numpy as np

DEMO_CENTER = (0.37, -0.15, 0.30)  # on Spot's flank
DEMO_RADIUS = 0.35

EXAMPLES = {
    "demo": "example:\n  gttjax demo -o out/\n",
    "transfer": (
        "examples:\n"
        "  gttjax transfer bunny.off --texture gravel.png --patch-center 0.0 0.1 0.05 --patch-radius 0.04 -o bunny_gravel.ply\n"
        "  gttjax transfer spot.obj --texture peaks.off --patch-faces faces.txt --method ncc -o spot_peaks.obj --report r.json\n"
    ),
}


class CLIError(Exception):
    """A one-line problem with the command line itself."""


def data_path(name: str) -> Path:
    """Path of a file bundled in ``gttjax/data``."""
    return Path(str(resources.files("gttjax") / "data" / name))


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="gttjax",
        description="Geometric texture transfer (LAP, NCC, MVE descriptors) in JAX.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="run 'gttjax demo -o out/' to texture the bundled Spot mesh with the bundled gravel map",
    )
    sub = p.add_subparsers(dest="command", required=True)

    d = sub.add_parser("demo", help="texture the bundled base mesh with the bundled height map",
                       description="Transfer the bundled gravel height map onto a patch of the bundled "
                                   "Spot mesh with GTT-MVE; write the mesh, a JSON report and (with the "
                                   "viz extra) a PNG render.",
                       epilog=EXAMPLES["demo"], formatter_class=argparse.RawDescriptionHelpFormatter)
    d.add_argument("-o", "--output", default="gttjax-demo", help="output folder (default: gttjax-demo)")
    d.add_argument("--method", choices=("mve", "ncc", "lap"), default="mve")
    d.add_argument("--resolution", type=int, default=128, help="texture resolution (default 128)")
    d.add_argument("--no-render", action="store_true", help="skip the PNG render")
    d.add_argument("--keep-bad-output", action="store_true", help="write outputs even if the quality checks fail")
    d.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")

    t = sub.add_parser("transfer", help="transfer a texture onto a patch of a base mesh",
                       description="Transfer a height map (PNG/JPEG/TIFF/.npy) or a detail mesh "
                                   "(OBJ/PLY/OFF/STL) onto a patch of BASE.",
                       epilog=EXAMPLES["transfer"], formatter_class=argparse.RawDescriptionHelpFormatter)
    t.add_argument("base", help="base mesh (OBJ, PLY, OFF, STL)")
    t.add_argument("--texture", required=True, help="height-map image or .npy, or a detail mesh")
    g = t.add_mutually_exclusive_group(required=True)
    g.add_argument("--patch-center", nargs=3, type=float, metavar=("X", "Y", "Z"),
                   help="centre of a geodesic-disk patch (with --patch-radius)")
    g.add_argument("--patch-faces", help="text file of face ids (whitespace separated) forming the patch")
    t.add_argument("--patch-radius", type=float, help="geodesic radius of the patch (mesh units)")
    t.add_argument("--method", choices=("mve", "ncc", "lap"), default="mve")
    t.add_argument("--rate", type=float, default=20.0, help="percent of patch vertices used as handles (default 20)")
    t.add_argument("--texture-rate", type=float, default=5.0,
                   help="percent of a height map's interior vertices also held at their displacement-mapped "
                        "place (default 5: keeps the relief asked on a base coarse under the "
                        "texture)")
    t.add_argument("--lam", type=float, default=None, help="soft-constraint weight λ (default: 1 MVE, 10 NCC/LAP)")
    t.add_argument("--height", type=float, default=0.05,
                   help="relief (peak to valley) as a fraction of the patch diameter, i.e. of the patch "
                        "boundary's length / pi (default 0.05)")
    t.add_argument("--relief", type=float, default=None, help="relief in mesh units (overrides --height)")
    t.add_argument("--footprint", choices=("disk", "square"), default="disk",
                   help="part of the height map glued to the patch: its inscribed disk (default, for round "
                        "patches) or square (for square patches chosen by faces)")
    t.add_argument("--outline", choices=("patch", "round"), default="patch",
                   help="cut a disk footprint to the footprint's circle with the patch boundary's corners "
                        "(default: no slivers at the corners of a staircase boundary) or to the plain circle")
    t.add_argument("--correspondence", choices=("balanced", "harmonic"), default="balanced",
                   help="map the patch to the disk harmonically and even the map out by area (default: no "
                        "ballooning on a patch far from developable) or harmonically only (the paper's)")
    t.add_argument("--falloff", type=float, default=0.0,
                   help="ramp the relief to zero over this fraction of the footprint's radius at its boundary")
    t.add_argument("--scale-by", choices=("area", "boundary"), default="area",
                   help="size the texture so that it covers the patch's area (default) or so that its outline is "
                        "as long as the patch boundary (the paper's rule; its relief comes out 3-30%% short)")
    t.add_argument("--resolution", type=int, default=None, help="resample the height map to this many pixels")
    t.add_argument("--seed", type=int, default=0, help="seed for the handle choice (default 0)")
    t.add_argument("--max-iterations", type=int, default=200, help="Gauss-Newton / NCC iteration limit (default 200)")
    t.add_argument("--no-fold-guard", action="store_true",
                   help="GTT-MVE: solve the paper's energy alone, without the barrier that keeps faces unfolded")
    t.add_argument("--no-relief-limit", action="store_true",
                   help="keep the relief asked where the texture's faces cross (a concave crease too tight for "
                        "it) instead of cutting it there; the quality check then fails on the crossings")
    t.add_argument("--hold-relief", action="store_true",
                   help="GTT-MVE with a height map: encode the relief divided by the correspondence's stretch where "
                        "it stretches the texture (there the relief otherwise comes out raised with the stretch)")
    t.add_argument("--no-relief-match", action="store_true",
                   help="GTT-MVE with a height map: keep the relief as solved where it comes out more than 10%% "
                        "above or below the one asked, instead of solving again with it divided by its local gain")
    t.add_argument("--flat-encoding", action="store_true",
                   help="GTT-MVE: encode the texture flat, as the paper does, instead of bent onto the base's "
                        "curvature (between the handles it then sags off a curved patch)")
    t.add_argument("--no-seam-relaxation", action="store_true",
                   help="keep the texture's faces next to the seam as solved (no edge flips or tangential smoothing "
                        "of its first two rings)")
    t.add_argument("-o", "--output", required=True, help="output mesh (OBJ, PLY, OFF, STL)")
    t.add_argument("--report", help="write a JSON report here")
    t.add_argument("--render", help="write a PNG render here (viz extra)")
    t.add_argument("--keep-bad-output", action="store_true",
                   help="write the mesh even when the solve did not converge or the output failed its quality "
                        "checks (folds, self-intersections, a blow-up); the exit status is still 3 or 4")
    t.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")
    return p


def _say(quiet):
    start = time.perf_counter()

    def say(msg):
        if not quiet:
            print(f"[{time.perf_counter() - start:6.2f}s] {msg}", file=sys.stderr, flush=True)

    return say


def _check_outputs(outputs, inputs):
    """Refuse, before any work, output paths that cannot be written or would clobber something.

    ``outputs`` is a list of ``(option, path, allowed suffixes or None)``; ``inputs`` the input
    files. Outputs must differ from each other and from every input, must not be folders, and
    must lie in an existing, writable folder.
    """
    import os

    ins = {Path(p).resolve(): p for p in inputs if p}
    seen: dict[Path, str] = {}
    for option, path, suffixes in outputs:
        if not path:
            continue
        p = Path(path)
        r = p.resolve()
        if r in ins:
            raise CLIError(f"{option} {path} is the input file {ins[r]}; refusing to overwrite an input")
        if r in seen:
            raise CLIError(f"{option} and {seen[r]} name the same file {path}; give each output its own name")
        seen[r] = option
        if p.is_dir():
            raise CLIError(f"{option} {path} is a folder; give a file name")
        if suffixes and p.suffix.lower() not in suffixes:
            raise CLIError(f"{option} {path}: unsupported file type {p.suffix or '(none)'!r}; use one of "
                           f"{', '.join(suffixes)}")
        folder = r.parent
        if not folder.is_dir():
            raise CLIError(f"{option} {path}: the folder {folder} does not exist")
        if not os.access(folder, os.W_OK | os.X_OK) or (p.exists() and not os.access(p, os.W_OK)):
            raise CLIError(f"{option} {path}: not writable (permission denied)")


def _check_demo_folder(folder):
    import os

    out = Path(folder)
    if out.exists() and not out.is_dir():
        raise CLIError(f"-o {folder} is an existing file; the demo writes a folder (give a new or existing folder)")
    probe = out
    while not probe.exists():
        probe = probe.parent
    if not os.access(probe.resolve(), os.W_OK | os.X_OK):
        raise CLIError(f"-o {folder}: cannot create or write in {probe.resolve()} (permission denied)")


def _write_outputs(result, mesh_path, report_path, render_path, say):
    """Write the mesh, the report and the render: all of them, or (on any error) none."""
    from .geometry.io import mesh_bytes, write_all_or_nothing

    files = {Path(mesh_path): mesh_bytes(mesh_path, result.vertices, result.faces)}
    if report_path:
        files[Path(report_path)] = (json.dumps(result.report, indent=2) + "\n").encode()
    if render_path:
        if importlib.util.find_spec("pyvista") is None:
            say("pyvista not installed: skipping the render (pip install 'gttjax[viz]')")
        else:
            from .render import focus_camera, render_png

            tex = np.flatnonzero(result.base_index < 0)
            V = result.vertices
            centre = V[tex].mean(axis=0)
            normal = centre - V.mean(axis=0)
            camera = focus_camera(V, centre, normal, 2.2 * np.ptp(V[tex], axis=0).max() + 1e-12)
            files[Path(render_path)] = render_png(V, result.faces, highlight=tex, camera=camera)
    write_all_or_nothing(files)
    for path in files:
        say(f"wrote {path}")


class BadResult(Exception):
    """The solve did not converge (exit 3) or the output failed its quality checks (exit 4)."""

    def __init__(self, message, status):
        super().__init__(message)
        self.status = status


def _run_transfer(base, patch, texture, method, args, say):
    import warnings

    from .pipeline import transfer
    from .pipeline.transfer import QualityWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", QualityWarning)  # the CLI says it itself, below
        result = transfer(base, patch, texture, method=method, rate=getattr(args, "rate", 20.0),
                          lam=getattr(args, "lam", None), seed=getattr(args, "seed", 0),
                          height=getattr(args, "height", 0.05), relief=getattr(args, "relief", None),
                          footprint=getattr(args, "footprint", "disk"), outline=getattr(args, "outline", "patch"),
                          falloff=getattr(args, "falloff", 0.0),
                          scale_by=getattr(args, "scale_by", "area"), resolution=args.resolution,
                          max_iterations=getattr(args, "max_iterations", 200),
                          fold_guard=not getattr(args, "no_fold_guard", False),
                          limit_relief=not getattr(args, "no_relief_limit", False),
                          hold_relief=getattr(args, "hold_relief", False),
                          match_relief=not getattr(args, "no_relief_match", False),
                          texture_rate=getattr(args, "texture_rate", 5.0),
                          bend=not getattr(args, "flat_encoding", False),
                          correspondence=getattr(args, "correspondence", "balanced"),
                          relax_seam=not getattr(args, "no_seam_relaxation", False), progress=say)
    r = result.report
    q = r["quality"]
    say(f"{r['method']}: {r['texture_vertices']} texture vertices, {r['iterations']} iterations, "
        f"J = {r['energy'][-1]:.4e}, converged: {r['converged']} ({r['reason']})")
    if q.get("finite", False):
        say(f"quality: {q['flipped_faces']} folded faces, {q['self_intersections']} self-intersections, seam angle "
            f">= {q['seam_min_angle']:.1f} deg, relief asked {q['relief_requested']:.4g} (peak to valley), achieved "
            f"{q['relief_gain']:.2f} x (slope of achieved against asked offsets)")
        if q.get("relief_limited_vertices"):
            say(f"relief cut at {q['relief_limited_vertices']} of {r['texture_vertices']} texture vertices, where "
                f"faces crossed (down to {r['relief_limit']['smallest_factor']:.3g} x; --no-relief-limit keeps it)")
    problem = None
    if not r["converged"]:
        problem = BadResult(f"the {method} solve did not converge ({r['reason']})", 3)
    elif not q["ok"]:
        problem = BadResult("the output failed its quality checks: " + "; ".join(q["problems"]), 4)
    return result, problem


def _finish(result, problem, args, write):
    """Write the outputs unless the result is bad (then only with --keep-bad-output)."""
    if problem is not None and not args.keep_bad_output:
        raise BadResult(f"{problem}; no output written (--keep-bad-output writes it anyway)", problem.status)
    write()
    if problem is not None:
        raise BadResult(f"{problem}; the output was written because of --keep-bad-output", problem.status)
    return 0


def _demo(args) -> int:
    import gttjax
    from .geometry.patch import geodesic_disk_patch

    say = _say(args.quiet)
    out = Path(args.output)
    _check_demo_folder(out)
    if out.is_dir():
        _check_outputs([("-o", out / "spot_gravel.ply", None), ("-o", out / "report.json", None),
                        ("-o", out / "demo.png", None)], [])
    say("loading the bundled Spot mesh and gravel height map")
    V, F = gttjax.load_mesh(data_path("spot.obj"))
    patch = geodesic_disk_patch(V, F, np.array(DEMO_CENTER), DEMO_RADIUS)
    from .pipeline.texture import read_heightmap

    heights = read_heightmap(data_path("gravel_160.png"))
    args.height, args.relief, args.footprint, args.falloff = 0.025, None, "disk", 0.0
    result, problem = _run_transfer((V, F), patch, heights, args.method, args, say)
    render = None if args.no_render else out / "demo.png"

    def write():
        out.mkdir(parents=True, exist_ok=True)
        _write_outputs(result, out / "spot_gravel.ply", out / "report.json", render, say)

    return _finish(result, problem, args, write)


def _transfer(args) -> int:
    import gttjax
    from .geometry.patch import geodesic_disk_patch, patch_from_faces

    say = _say(args.quiet)
    from .geometry.io import MESH_SUFFIXES

    _check_outputs([("-o/--output", args.output, MESH_SUFFIXES), ("--report", args.report, None),
                    ("--render", args.render, (".png",))], [args.base, args.texture, args.patch_faces])
    if args.patch_center is not None and args.patch_radius is None:
        raise CLIError("--patch-center needs --patch-radius")
    V, F = gttjax.load_mesh(args.base)
    if args.patch_center is not None:
        patch = geodesic_disk_patch(V, F, np.array(args.patch_center), args.patch_radius)
    else:
        patch = patch_from_faces(F, read_face_ids(args.patch_faces))
    say(f"patch: {patch.n_vertices} vertices, {patch.boundary.size} on its boundary")
    result, problem = _run_transfer((V, F), patch, args.texture, args.method, args, say)
    return _finish(result, problem, args, lambda: _write_outputs(result, args.output, args.report, args.render, say))


def read_face_ids(path) -> np.ndarray:
    """The face ids of a ``--patch-faces`` file: integers separated by any whitespace, over any
    number of lines (``#`` starts a comment)."""
    try:
        text = Path(path).read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise CLIError(f"cannot read patch face ids from {path}: {exc}") from exc
    tokens = " ".join(line.split("#", 1)[0] for line in text.splitlines()).split()
    ids = np.empty(len(tokens), dtype=np.int64)
    for k, token in enumerate(tokens):
        try:
            ids[k] = int(token)
        except (ValueError, OverflowError):
            raise CLIError(f"{path}: value {k + 1}, {token!r}, is not a face id (a whole number)") from None
    if ids.size == 0:
        raise CLIError(f"{path} holds no face ids")
    return ids


CACHE_ENV = "GTTJAX_COMPILATION_CACHE"


def compilation_cache_dir(environ=None, jax_dir=None) -> str | None:
    """The folder the command line keeps compiled XLA programs in, or ``None`` for none.

    ``GTTJAX_COMPILATION_CACHE`` names it (``0``, ``off`` or empty: no cache); else
    ``$XDG_CACHE_HOME/gttjax/xla`` (``~/.cache/gttjax/xla``). When JAX already has a cache
    folder (``jax_dir``: ``JAX_COMPILATION_CACHE_DIR`` or the caller's configuration), that
    one is left alone (``None``).
    """
    environ = os.environ if environ is None else environ
    if jax_dir:
        return None
    value = environ.get(CACHE_ENV)
    if value is not None:
        return None if value.strip().lower() in ("", "0", "off", "false", "no") else value
    root = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(root, "gttjax", "xla")


def _enable_compilation_cache(jax) -> None:
    """Keep compiled programs between runs (a later ``gttjax`` process loads them instead of
    compiling; see ``benchmarks/pipeline.py``), the Gauss-Newton step among them (its
    preconditioner is a host call that JAX can cache: :mod:`gttjax.solvers.host_call`). A
    folder that cannot be made means no cache, not an error."""
    folder = compilation_cache_dir(jax_dir=jax.config.jax_compilation_cache_dir)
    if folder is None:
        return
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError:
        return
    jax.config.update("jax_compilation_cache_dir", folder)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.1)


def main(argv=None) -> int:
    import jax

    from .errors import GTTError

    args = _parser().parse_args(argv)
    # The library leaves JAX's configuration to its caller; the command line is the caller.
    jax.config.update("jax_enable_x64", True)
    _enable_compilation_cache(jax)
    try:
        return _demo(args) if args.command == "demo" else _transfer(args)
    except BadResult as exc:
        print(f"gttjax: error: {exc}", file=sys.stderr)
        return exc.status
    except (GTTError, CLIError, ValueError) as exc:
        print(f"gttjax: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # e.g. a disk that filled up while writing: nothing was written
        print(f"gttjax: error: {exc.strerror or exc} ({exc.filename or 'output'}); no output written",
              file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
