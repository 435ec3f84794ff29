"""Algorithm 1 end to end: ``transfer(base, patch, texture) -> TransferResult``."""

from __future__ import annotations

import dataclasses
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from .. import _args as A
from .._config import needs_x64
from ..errors import GTTError, PatchError, QualityError, TextureError
from ..geometry.io import load_mesh
from ..geometry.patch import Patch, patch_from_faces, unmerged_note
from ..geometry.validation import validated_mesh
from ..models import (BaseSurface, FoldGuard, branch_points, build_problem, fold_barrier, fold_measures,
                      folded_faces, solve_lap, solve_mve, solve_ncc, source_projected_areas)
from ..quality import correspondence_stretch, relief_gain, self_intersecting_pairs
from ..solvers.gauss_newton import CUT
from ..solvers.result import SolveResult
from .boundary import (
    best_start_offset,
    distribute_by_length,
    flip_boundary_ears,
    loop_edge_lengths,
    loop_normal,
    rigid_fit,
    split_loop_edges,
)
from .constraints import choose_patch_vertices, match_in_disk, tangent_frames
from .correspondence import disk_correspondence
from .parameterization import balanced_disk_map, boundary_angles, harmonic_disk_map
from .relax import relax_seam as relax_texture_seam
from .seam_band import refine_seam_band
from .stitch import stitch
from .texture import Texture, heightmap_texture, load_texture, mesh_texture, texture_scale

METHODS = ("mve", "ncc", "lap")
DEFAULT_LAMBDA = {"mve": 1.0, "ncc": 10.0, "lap": 10.0}
# limit_relief: how many times the relief around crossing faces is halved (down to 1/16), and
# how far the cut tapers off around them, in units of the largest offset asked.
RELIEF_LIMIT_ROUNDS = 4
RELIEF_LIMIT_TAPER = 1.0
# match_relief: a relief gain (slope of achieved against asked offsets) above RELIEF_MATCH or
# below its inverse is matched by dividing the encoded relief by its local gain (the factor
# within [1 / RELIEF_MATCH_MAX, RELIEF_MATCH_MAX]), at most RELIEF_MATCH_ROUNDS times.
RELIEF_MATCH = 1.1
RELIEF_MATCH_MAX = 2.0
RELIEF_MATCH_ROUNDS = 2
# A fold-guarded solve held by texture handles that the barrier blocks crawls: every step cut
# to a few hundredths (measured on a teddy disk across its crease: 200 steps, 195 cut to
# 1/128-1/512, the energy 0.3% lower per step). It stops after this many such steps in a row
# (moves, largest step) and goes on without the texture handles.
GUARD_CRAWL = (25, 1 / 64)


@dataclass
class TransferResult:
    """The textured mesh ``M_T`` and a report.

    Attributes
    ----------
    mesh : trimesh.Trimesh
        The output mesh (``process=False``: vertex and face order as built).
    solve : SolveResult
        The solver's result (texture vertices, iterations, energies, timings).
    report : dict
        JSON-serialisable summary: method, sizes, parameters, iterations, energies,
        convergence, timings per stage (seconds).
    base_index : (n,) int64
        For each output vertex, its id in the (refined) base mesh, or -1 for texture vertices.
    correspondence : Correspondence
        The disk-map correspondence: for each texture vertex, its output id, the base patch
        face it maps to with barycentric coordinates, and the base point and unit normal
        there (what the quality figures and the displacement-mapping reference use).
    problem : GTTProblem
        The low-level problem that was solved (texture placed on the patch, Dirichlet
        boundary, handles), for re-solving with other solvers or settings. Its faces are
        the texture's as solved, before the seam relaxation's edge flips: the output's
        texture faces are the last ``len(problem.faces)`` rows of ``mesh.faces`` (in output
        vertex ids). Where ``limit_relief`` cut the relief, it is the problem with the relief
        as cut.
    relief_factor : (n_S,) float
        For each texture vertex (in the order of ``correspondence.output_ids``), the factor
        ``limit_relief`` cut its relief to: 1 where it was not cut.
    """

    mesh: object
    solve: SolveResult
    report: dict = field(default_factory=dict)
    base_index: np.ndarray | None = None
    problem: object = None
    correspondence: object = None
    relief_factor: np.ndarray | None = None

    @property
    def quality(self) -> dict:
        """The quality figures of the output (``report["quality"]``)."""
        return self.report["quality"]

    def raise_if_bad(self) -> "TransferResult":
        """Raise :class:`~gttjax.errors.QualityError` when the solve did not converge or the
        output failed a quality check (folds, self-intersections, slivers, a blow-up)."""
        if not self.report["converged"]:
            raise QualityError(f"the {self.report['method']} solve did not converge ({self.report['reason']})")
        if not self.quality["ok"]:
            raise QualityError("the output failed its quality checks: " + "; ".join(self.quality["problems"]))
        return self

    @property
    def vertices(self) -> np.ndarray:
        return np.asarray(self.mesh.vertices)

    @property
    def faces(self) -> np.ndarray:
        return np.asarray(self.mesh.faces)


def _as_base(base):
    """The base as validated arrays and whether it is closed (one pass over its half-edges)."""
    if isinstance(base, (str, bytes)) or hasattr(base, "__fspath__"):
        V, F = load_mesh(base, validate=False)
    elif hasattr(base, "vertices") and hasattr(base, "faces"):
        V, F = np.asarray(base.vertices), np.asarray(base.faces)
    else:
        V, F = base
    V, F, boundary_edges = validated_mesh(V, F)
    return V, F, boundary_edges == 0


def _as_texture(texture, options) -> Texture:
    if isinstance(texture, Texture):
        return texture
    if isinstance(texture, (str, bytes)) or hasattr(texture, "__fspath__"):
        return load_texture(texture, **options)
    if isinstance(texture, np.ndarray) and texture.ndim == 2:
        return heightmap_texture(texture, **options)
    if isinstance(texture, tuple) and len(texture) == 2:
        return mesh_texture(*texture)
    raise TextureError("texture must be a Texture, a file path, a 2D height array or a (V, F) pair")


def _as_patch(V, F, patch) -> Patch:
    """The patch of ``(V, F)`` that ``patch`` names: face ids, or a :class:`Patch` — which holds
    ids into the mesh it was made on, so it is checked against ``F`` (rebuilt from its face
    ids: the same vertices, local faces and boundary, or a :class:`PatchError`)."""
    if not isinstance(patch, Patch):
        try:
            return patch_from_faces(F, patch)
        except PatchError as e:
            note = unmerged_note(V, F, patch)
            if note:
                raise PatchError(f"{e}{note}") from e
            raise
    given = [np.asarray(a) for a in (patch.face_ids, patch.vertex_ids, patch.faces, patch.boundary)]
    try:
        own = patch_from_faces(F, given[0])
    except PatchError as e:
        raise PatchError(f"the patch does not fit this base: its face ids, on this base's faces, give no patch "
                         f"({e}); was it made on another mesh?") from e
    same = [np.array_equal(a, b) for a, b in zip(given[:3], (own.face_ids, own.vertex_ids, own.faces))]
    same.append(given[3].shape == own.boundary.shape and np.array_equal(np.sort(given[3]), np.sort(own.boundary)))
    if not all(same):
        what = [name for name, ok in zip(("face ids", "vertex ids", "faces", "boundary"), same) if not ok]
        raise PatchError(f"the patch does not fit this base: its {', '.join(what)} differ from those this base's "
                         "faces give for its face ids. A Patch holds ids into the mesh it was made on: make it "
                         "on this base (the same file loaded in another format, an STL say, can number its "
                         "vertices differently)")
    return patch


@needs_x64
def transfer(base, patch, texture, *, method: str = "mve", rate: float = 20.0, lam: float | None = None,
             seed: int = 0, start="auto", height: float = 0.05, relief: float | None = None,
             resolution: int | None = None, footprint: str = "disk", outline: str = "patch", falloff: float = 0.0,
             scale_by: str = "area", seam_handles: bool = False, texture_rate: float = 5.0,
             fold_guard: bool = True, limit_relief: bool = True, hold_relief: bool = False, match_relief: bool = True,
             relax_seam: bool = True, bend: bool = True, correspondence: str = "balanced", solver: str = "gn",
             jacobian: str = "full", init="auto", tol: float = 1e-4, max_iterations: int = 200,
             progress=None) -> TransferResult:
    """Transfer a geometric texture onto a patch of a base mesh (Algorithm 1).

    Parameters
    ----------
    base : path, trimesh.Trimesh or (V, F)
        The base mesh ``M_I`` (any genus, with or without boundary).
    patch : Patch or (k,) int array of face ids
        The patch ``P``; see :func:`gttjax.geometry.geodesic_disk_patch` to make one. A
        :class:`~gttjax.geometry.Patch` holds ids into the mesh it was made on: it must be
        made on this base (checked; a mesh loaded from another format may number its
        vertices differently).
    texture : Texture, path, 2D height array, or (V, F) detail mesh
        The geometric texture ``M_S``.
    method : ``"mve"`` | ``"ncc"`` | ``"lap"``
        GTT-MVE (26), GTT-NCC (25) or GTT-LAP (24).
    rate : float
        ``r``: percent of patch vertices used as handles, ``m = floor(n_P r / 100)``.
    texture_rate : float
        A height map only, not in the paper, 5 by default (0: the patch's handles alone, as
        in the paper): percent of the texture's interior vertices (off its first ring, drawn
        with ``seed``) also held as handles, each at its own displacement-mapped place (eq. 1
        through the correspondence). Handles on the patch alone are few where the base is
        coarse under a fine texture (16 handles for 3961 texture vertices on Fertility's top
        at 96²), and between them the relief drifts above the one asked. There
        ``texture_rate=5`` (209 handles) brings the relief gain from 1.15 to 1.02 with the
        terrain and from 1.11 to 1.06 with gravel, and the largest distance from the base
        from 1.27-1.48 to 1.12-1.14 x the relief asked; on the demo patch the gain stays at
        0.99-1.00 and the distance falls from 1.10-1.19 to 1.05-1.06; the ear tip, whose
        excess relief is mostly the texture's stretch, moves less (gravel 1.25 to 1.22)
        (``benchmarks/relief_resolution.py``). The more handles, the nearer the result to the
        displacement mapping; where that crosses itself (a crease), the relief limit lets go
        of the texture handles before it cuts any relief
        (``report["relief_limit"]["crossings_before_dropping_texture_handles"]``).
    lam : float, optional
        λ (default 1 for MVE, 10 for NCC and LAP, §6.4).
    seed : int
        Seeds the choice of handles (and of the start vertex when ``start="random"``).
    start : ``"auto"`` | ``"random"`` | int
        Start-vertex correspondence: base vertex id on the patch boundary that the texture's
        first boundary vertex is glued to (for a height map: the point of its footprint's
        outline in the image's ``+x`` direction, so ``start`` turns the texture on the
        patch); ``"auto"`` picks the cyclic offset whose rigid fit of the (scaled) texture
        boundary onto the patch boundary is best (deterministic) — for a disk footprint every
        offset fits alike, and ``"auto"`` glues angle 0 to the patch boundary's first vertex;
        ``"random"`` draws it with ``seed`` as the paper does.
    height, relief, resolution, footprint, falloff
        Passed to :func:`~gttjax.pipeline.texture.heightmap_texture` for image textures:
        the relief as a fraction of the patch diameter (boundary length / π) or in mesh
        units, resampling, the part of the map glued to the patch (``"disk"`` by default),
        and a ramp of the relief to zero at the boundary.
    outline : ``"patch"`` | ``"round"``
        Height maps on a disk footprint, not in the paper: the outline the texture is cut to.
        ``"patch"`` (default): the footprint's circle with the patch boundary's corners — the
        corners of the boundary laid flat by a conformal map (LSCM), set on the circle
        (:func:`~gttjax.geometry.footprint.cornered_circle`; notches at most 6% of the
        radius deep). A boundary of whole faces is a staircase, with corners down to 70-90°;
        glued along the plain circle, the texture's first ring is squeezed into slivers at
        them (``benchmarks/quality.py``: smallest seam angles 4-9° on several cases); cut to
        the same corners it is not. Where that outline cannot be graded to the pixel grid it
        is blended towards the circle; ``report["outline"]`` says which was used (``"patch"``,
        ``"round"``, ``"square"`` for a square footprint, ``None`` for a detail mesh).
        ``"round"``: the plain circle (also used with ``falloff > 0``, whose ramp is measured
        from it).
    scale_by : ``"area"`` | ``"boundary"``
        How large the texture is made on the patch. ``"area"`` (default, not the paper's
        rule): its footprint (a detail mesh's: the area inside its boundary, projected on the
        boundary's plane) covers the patch's surface area. ``"boundary"``: its outline is as
        long as the patch boundary, the paper's ``|b_P| / |b_S|`` (measured in the texture's
        plane). GTT-MVE keeps the texture's detail up to a local similarity, so a texture
        made larger than the area it covers shrinks in the solve and its relief with it; a
        boundary of mesh edges zigzags and is longer than a smooth outline around the same
        area (16 % on a disk of a planar grid), and by the boundary rule the relief came out
        3-30 % short on the bundled cases (``benchmarks/quality.py``).
    fold_guard : bool
        GTT-MVE only (not in the paper): when the minimiser of the paper's energy (26) folds a
        texture face against the base normal or makes crossing face pairs, solve again with a
        barrier that keeps every face's area projected on the base normal above zero
        (:class:`gttjax.models.FoldGuard`), from the paper's minimiser, with the faces it takes
        below half the barrier's threshold given the guard's finite penalty instead (the barrier
        cannot start on a folded face); where that leaves a face folded or a vertex whose ring
        winds twice round it (:func:`gttjax.models.branch_points`), from the largest unfolded
        fraction of the displacement mapping, under the barrier alone; later solves hold every
        face by the barrier itself. ``report["fold_guard"]`` says whether it was used, what the
        unguarded solve gave and which start served (``"start"``, ``"restart_soft_faces"``,
        ``"restart_folds"``, ``"restart_branch_points"``). If the
        guarded solve stops unconverged (out of steps, stalled, or
        crawling: ``GUARD_CRAWL`` steps in a row cut to 1/64 or less by the line search)
        while texture handles (``texture_rate``) hold the displacement mapping, which folds in a
        crease and which the barrier then blocks, it is solved again without them from where it
        stopped (``report["relief_limit"]["texture_handles_dropped"]``: ``"fold guard
        stalled"``; ``"crossings"`` when the relief limit dropped them). On by default;
        ``False`` solves the paper's energy alone.
    hold_relief : bool
        GTT-MVE with a height map, not in the paper, off by default: GTT-MVE keeps the
        texture's detail up to a local similarity, so where the correspondence stretches the
        texture over the base its relief can grow with it. ``True`` encodes the relief divided
        by the local stretch (the linear scale of the correspondence, at the patch's
        resolution, where it exceeds 1; squeezed regions are left alone: raised there, the
        relief's slopes would steepen and fold). It helps where the stretch is what raises the
        relief (``benchmarks/relief_diagnosis.py``: the bunny's ear tip, faces spread over up
        to 2.5 x their area, relief gain 1.25 -> 1.03-1.08; the other cases of
        ``benchmarks/quality.py`` move by at most 0.03) and over-corrects where it is not (two
        small teddy patches, one-off runs: 1.03 -> 0.87, 0.88 -> 0.75); at outlying distorted
        faces of the disk map it cuts hard (0.21 x at a few vertices of subdivided Spot).
        ``report["hold_relief"]`` says how far it cut.
    match_relief : bool
        GTT-MVE with a height map, not in the paper, on by default: after the solve, measure the
        relief achieved (each texture vertex's offset from the base along its normal, as the
        quality figures do) against the one asked; while its slope, ``relief_gain``, is above
        ``RELIEF_MATCH`` (1.1) or below its inverse, encode the relief divided by its local gain
        (the slope over the texture vertices on each patch vertex's faces and its one ring,
        interpolated through the correspondence; lowered only where above 1, raised only where
        below, by at most ``RELIEF_MATCH_MAX`` = 2 in all) and solve again from the result, at
        most ``RELIEF_MATCH_ROUNDS`` = 2 times. Unlike ``hold_relief``'s prediction from the
        correspondence's stretch, this measures what the solve made of it. On the bunny's ear
        tip (``benchmarks/quality.py``, 96²) the gain goes from 1.22 to 1.02 with gravel and
        from 1.20 to 1.00 with bricks; a solve whose gain is within 1.1 is left as it was. A
        raise (relief squeezed where the correspondence compresses the texture) is undone if
        its solve does not converge or folds faces (against the base normal) or crosses pairs
        of the texture that the solve before it did not. Only a converged solve's relief is
        matched. ``report["match_relief"]`` says what it did: the gain before and after each
        round (``gain_rounds``), the vertices whose relief it changed, the smallest and largest
        factor, ``raise_undone`` (why a raise was not kept, or None) and ``skipped`` (why it
        did not act on a gain outside the band, or None); ``report["solves"]`` lists its
        solves as ``"relief matched"``.
    limit_relief : bool
        Not in the paper: where the output's texture faces cross each other or the base —
        relief deeper than a concave crease leaves room for, so that the offsets of its two
        sides run into each other (``benchmarks/random_patches.py``: a teddy's lobes, a camel's
        neck folds) — halve the relief around the crossing faces (tapered to none at the largest
        offset asked from them) and solve again from where the solve ended, at most
        ``RELIEF_LIMIT_ROUNDS`` (4) times. ``report["relief_limit"]`` gives the rounds, the
        crossing pairs and the solve's iterations before each (``report["iterations"]`` and
        ``report["energy"]`` are the last solve's), the vertices whose relief was limited and
        the smallest factor (``result.relief_factor`` per vertex); the quality figures compare
        the relief with the one asked. A cut that removed none of the crossings ends the
        cutting where every pair left crosses even with the texture laid flat on the base (no
        relief cut can remove those: ``flat_crossings``, ``stopped`` say so, and so does the
        gate's complaint). On by default;
        ``False`` keeps the relief asked and the quality gate flags the crossings.
    bend : bool
        GTT-MVE only (not in the paper): encode the texture bent onto the base — the heights
        ``b`` of its encoding (eq. 12) also carry the base's curvature under each texture
        vertex (:class:`gttjax.models.BaseSurface`), so a flat texture decodes to the curved
        patch and the handles only hold its position. ``False`` encodes the texture as it is,
        flat, as the paper does: between the handles it then spans the patch like a membrane
        and stays off a strongly curved base (``benchmarks/quality.py``: a flat texture's
        median distance from the patch 0.04-1.07% of its diameter flat, 0.03-0.72% bent, the
        largest on the bunny's ear tip). On by default.
    correspondence : ``"balanced"`` | ``"harmonic"``
        How texture points find their place on the patch (the handles' targets, the
        displacement start, the bent encoding and the quality figures all go through it). Both
        map the patch and the texture to the unit disk with the same boundary angles (§5.2).
        ``"harmonic"``: the paper's cotangent-harmonic map of the patch. ``"balanced"``
        (default, not in the paper): that map evened out towards an isometry by SLIM
        (:func:`~gttjax.pipeline.parameterization.balanced_disk_map`), so the texture covers
        the patch by area. On a patch far from developable the harmonic map squeezes the
        texture (the bunny's ear tip: faces spread over 0.3-4.7 x their own area, against
        0.7-2.5 x balanced) and a flat texture balloons off the base there (up to 16% of the
        patch size off it, 4% balanced; ``benchmarks/quality.py``). Where the harmonic map is
        not injective, or SLIM's result is not, or the harmonic map is within 30% of an
        isometry's distortion energy already (there it gained nothing measurable: 4 of the 7
        patches of ``benchmarks/quality.py``), the harmonic map is kept;
        ``report["correspondence"]`` says which was used.
    relax_seam : bool
        Not in the paper: after the solve, flip the edges of nearly coplanar face pairs and move
        the texture vertices of the two rings inside the glued boundary along the texture's
        surface, each only where that widens the smallest angle of their faces
        (:func:`gttjax.pipeline.relax.relax_seam`): the corners and spacing of the patch
        boundary squeeze the texture's first rings into slivers. ``report["seam_relaxation"]``
        counts the vertices moved and the edges flipped. On by default.
    seam_handles : bool
        Height maps only: also hold the texture's first ring of vertices inside the seam at
        their displacement-mapped positions (eq. 1 through the disk-map correspondence), with
        the same λ. Not in the paper and off by default: it raises the seam's smallest angle
        of a flat texture on Spot from 4° to 14°, but on rough textures on curved patches it
        gave more folds than it removed (``benchmarks/quality.py`` compares both).
    init : ``"auto"`` | ``"displacement"`` | str | array
        MVE's initial guess. ``"displacement"``: the exact displacement mapping (eq. 1) of the
        height map through the disk-map correspondence, ``p(u) + ε n(u)`` (for a detail mesh,
        ``ε`` is its offset from its boundary's plane), a start near the texture's intended
        shape; with the fold guard the solve starts from the largest fraction of it that folds
        nothing. ``"auto"`` (default) takes it for height maps, and for detail meshes when the
        fold guard is on (``"linearized"`` otherwise); any guess of
        :func:`gttjax.models.initial_guess`, which the fold guard does not take (it needs the
        displacement start).
        From the displacement start Gauss-Newton reached lower energies on the rough cases of
        ``benchmarks/quality.py`` (bricks on fertility: J = 0.21 against 1.56 from
        ``"linearized"``), with fewer folds.
    solver, jacobian, tol, max_iterations
        Passed to :func:`gttjax.models.solve_mve` (``tol`` also to NCC's re-aiming). The
        iteration limit is 200: with the fold guard, rough textures on coarse bases take more
        Gauss-Newton steps (bricks on fertility's 82-vertex patch at 96²: 111).
    progress : callable, optional
        Called with a short message at each stage.

    Returns
    -------
    TransferResult
        ``report["solves"]`` lists every solve the transfer made, in order — the paper's
        energy, the fold guard's, the relief matched, the one without texture handles and each
        relief cut, those that ran — with its ``stage``, ``iterations``, ``reason``, ``cut_steps`` (moves the line
        search cut below :data:`gttjax.solvers.gauss_newton.CUT` of the Gauss-Newton step: the
        fold barrier blocking the steps), ``careful_steps`` (the careful steps among its moves:
        :mod:`gttjax.solvers.gauss_newton`), ``cg_iterations``, ``preconditioner_refreshes`` and
        ``seconds``.
    """
    from ..jacobians.blocks import JACOBIANS
    from ..models import MVE_SOLVERS

    if progress is not None and not callable(progress):
        raise A.ArgumentError(f"progress must be callable or None, got {type(progress).__name__}")
    say = progress or (lambda msg: None)
    method = A.choice("method", method, METHODS)
    rate = A.real("rate", rate, low=0.0, high=100.0, low_open=True, high_open=True)
    lam = DEFAULT_LAMBDA[method] if lam is None else A.real("lam", lam, low=0.0)
    seed = A.integer("seed", seed, low=0)
    if not (start in ("auto", "random") or (not isinstance(start, (bool, np.bool_))
                                             and isinstance(start, (int, np.integer)))):
        raise A.ArgumentError(f"start must be 'auto', 'random' or a base vertex id, got {start!r}")
    scale_by = A.choice("scale_by", scale_by, ("area", "boundary"))
    A.real("height", height, low=0.0)
    A.real("relief", relief, low=0.0, none=True)
    A.integer("resolution", resolution, low=3, none=True)
    A.real("falloff", falloff, low=0.0, high=1.0)
    A.choice("footprint", footprint, ("disk", "square"))
    A.choice("outline", outline, ("patch", "round"))
    if not isinstance(seam_handles, (bool, np.bool_)):
        raise A.ArgumentError(f"seam_handles must be True or False, got {seam_handles!r}")
    if not isinstance(fold_guard, (bool, np.bool_)):
        raise A.ArgumentError(f"fold_guard must be True or False, got {fold_guard!r}")
    if not isinstance(hold_relief, (bool, np.bool_)):
        raise A.ArgumentError(f"hold_relief must be True or False, got {hold_relief!r}")
    if not isinstance(match_relief, (bool, np.bool_)):
        raise A.ArgumentError(f"match_relief must be True or False, got {match_relief!r}")
    if not isinstance(limit_relief, (bool, np.bool_)):
        raise A.ArgumentError(f"limit_relief must be True or False, got {limit_relief!r}")
    texture_rate = A.real("texture_rate", texture_rate, low=0.0, high=100.0)
    if not isinstance(relax_seam, (bool, np.bool_)):
        raise A.ArgumentError(f"relax_seam must be True or False, got {relax_seam!r}")
    if not isinstance(bend, (bool, np.bool_)):
        raise A.ArgumentError(f"bend must be True or False, got {bend!r}")
    A.choice("correspondence", correspondence, ("balanced", "harmonic"))
    A.choice("solver", solver, MVE_SOLVERS)
    A.choice("jacobian", jacobian, JACOBIANS)
    tol = A.real("tol", tol, low=0.0, low_open=True)
    max_iterations = A.integer("max_iterations", max_iterations, low=1)
    times = {}
    t0 = time.perf_counter()

    say("patch")
    V_I, F_I, was_watertight = _as_base(base)
    V_base, F_base = V_I, F_I
    P = _as_patch(V_I, F_I, patch)
    tex = _as_texture(texture, dict(height=height, relief=relief, resolution=resolution, footprint=footprint,
                                    falloff=falloff))
    times["patch"] = time.perf_counter() - t0

    say("boundary")
    t = time.perf_counter()
    b_P = P.vertex_ids[P.boundary]
    in_patch = np.zeros(F_I.shape[0], dtype=bool)
    in_patch[P.face_ids] = True
    import igl

    patch_area = float(igl.doublearea(V_I, F_I[P.face_ids]).sum() / 2)
    if tex.kind == "heightmap":
        # One texture boundary vertex per patch boundary vertex, spaced as they are: the
        # base is not split, and the seam's faces are the base's own.
        lengths = loop_edge_lengths(V_I, b_P)
        scale = tex.scale_on(patch_area, lengths.sum(), scale_by)
        if start == "auto" and tex.footprint == "disk":
            # Every offset fits a circle equally well: a best fit would pick by round-off
            # (and change with a translation of the input). The first boundary vertex it is.
            offset = 0
        else:
            round_outline = tex.outline(np.arange(b_P.size) / b_P.size, scale)
            offset = _start_offset(start, seed, b_P, round_outline, V_I[b_P])
        glued = np.roll(b_P, -offset)
        lengths = np.roll(lengths, -offset)
        fractions = np.concatenate([[0.0], np.cumsum(lengths)[:-1]]) / lengths.sum()
        fitted = None
        if outline == "patch" and tex.footprint == "disk" and falloff == 0:
            fitted = _patch_shaped(tex, V_I[P.vertex_ids], P.faces, np.roll(P.boundary, -offset), fractions,
                                   patch_area, lengths.sum(), scale_by)
        if fitted is None:
            V_S, F_S, b_S = tex.fitted(fractions, scale, lengths.sum() / np.pi)
            outline_used = "round" if tex.footprint == "disk" else "square"
        else:
            (V_S, F_S, b_S), scale = fitted
            outline_used = "patch"
        heights = V_S[:, 2].copy()  # ε of eq. (27), mesh units
        planar = np.column_stack([V_S[:, :2], np.zeros(len(V_S))])
        theta = 2 * np.pi * fractions
        b_P_ref = b_P
    else:
        V_S, F_S, b_S = tex.V, tex.F, tex.boundary
        n_extra = b_S.size - b_P.size
        if n_extra > 0:
            counts = distribute_by_length(loop_edge_lengths(V_I, b_P), n_extra)
            V_I, F_I, b_P_ref, origin, _, _ = refine_seam_band(V_I, F_I, b_P, counts, in_patch)
            in_patch = in_patch[origin]
        else:
            b_P_ref = b_P
            if n_extra < 0:
                counts = distribute_by_length(loop_edge_lengths(V_S, b_S), -n_extra)
                V_S, F_S, b_S, _ = split_loop_edges(V_S, F_S, b_S, counts)
        # The scale is planar: the area inside the boundary, or the boundary's length, in its
        # own best-fit plane, so that relief along the boundary does not shrink the texture.
        scale = texture_scale(scale_by, patch_area, loop_edge_lengths(V_I, b_P_ref).sum(),
                              _planar_loop_area(V_S[b_S]), _planar_loop_length(V_S[b_S]))
        V_S = V_S * scale
        offset = _start_offset(start, seed, b_P_ref, V_S[b_S], V_I[b_P_ref])
        glued = np.roll(b_P_ref, -offset)  # texture boundary b_S[i] <-> base vertex glued[i]
        heights = None
        theta = None
        outline_used = None
    # A face with all three corners on the seam is fixed by the seam alone: no solve can move
    # it (a detail mesh's after its boundary is split; a height map's at a corner of its
    # outline: measured on the teddy's crease, once the patch lost a spike of two faces, such a
    # face at the new corner folded, the texture seam 3.68°; flipped away, 14.2°).
    F_S = flip_boundary_ears(F_S, b_S, planar if tex.kind == "heightmap" else V_S)
    R, tr = rigid_fit(V_S[b_S], V_I[glued])
    V_S = V_S @ R.T + tr  # place the texture on the patch (a rigid motion: MVE is unaffected)
    times["boundary"] = time.perf_counter() - t

    say("constraints")
    t = time.perf_counter()
    if theta is None:
        theta = boundary_angles(V_S, b_S)
        # A detail mesh that is a height field over its boundary's plane (no face overhangs)
        # is mapped from its projection on that plane, as a height map is: the cotangent
        # weights of tall, steep detail are negative and its 3D harmonic map folds (measured:
        # 33 faces of three_peaks).
        # Its offsets from that plane are also the displacement start's and the guard's.
        up = loop_normal(V_S[b_S])
        offsets = (V_S - V_S[b_S].mean(axis=0)) @ up
        cross = np.cross(V_S[F_S[:, 1]] - V_S[F_S[:, 0]], V_S[F_S[:, 2]] - V_S[F_S[:, 0]])
        planar = V_S - np.outer(offsets, up)
        if np.all(cross @ up > 1e-2 * np.linalg.norm(cross, axis=1)):
            tex_uv = harmonic_disk_map(planar, F_S, b_S, theta)
        else:
            tex_uv = harmonic_disk_map(V_S, F_S, b_S, theta)
    else:
        # A height map's disk map comes from its plane, not from its relief: the cotangent
        # weights of a rough surface are distorted (even negative) and would drag the handles.
        tex_uv = harmonic_disk_map(planar, F_S, b_S, theta)
    angle_of = dict(zip(glued.tolist(), theta.tolist()))
    patch_bnd_angles = np.array([angle_of[v] for v in b_P])
    patch_uv = harmonic_disk_map(V_I[P.vertex_ids], P.faces, P.boundary, patch_bnd_angles)
    correspondence_used = "harmonic"
    if correspondence == "balanced":
        balanced = balanced_disk_map(V_I[P.vertex_ids], P.faces, P.boundary, patch_uv)
        if balanced is not None:
            patch_uv, correspondence_used = balanced, "balanced"
    chosen = choose_patch_vertices(P.interior, P.n_vertices, rate, seed)
    tex_interior = np.setdiff1d(np.arange(V_S.shape[0]), b_S)
    matched = match_in_disk(patch_uv[chosen], tex_uv, tex_interior)
    # No handle on the texture's first ring: the boundary holds it already, and a handle there
    # pins a vertex between the base's seam and the relief, which the seam relaxation may not
    # move (measured: a 1.2° face at a camelhead seam corner, with a handle as its apex). A
    # height map's handle there moves to the nearest texture vertex off the ring and holds it
    # at its own displacement-mapped place (eq. 1 through the correspondence; the patch
    # vertex's place would pull it where it is not: measured, the final energy of bricks on a
    # teddy patch 2.4x higher); a detail mesh's is dropped.
    first_ring = np.unique(F_S[np.isin(F_S, b_S).any(axis=1)])
    on_ring = np.isin(matched, first_ring)
    moved = np.zeros(0, dtype=np.int64)
    if on_ring.any() and not on_ring.all():
        if tex.kind == "heightmap":
            moved = match_in_disk(patch_uv[chosen[on_ring]], tex_uv, np.setdiff1d(tex_interior, first_ring))
        matched, chosen = matched[~on_ring], chosen[~on_ring]
    matched, first = np.unique(matched, return_index=True)
    chosen = chosen[first]
    base_normals = igl.per_vertex_normals(V_I, F_I, igl.PER_VERTEX_NORMALS_WEIGHTING_TYPE_AREA)
    corr = disk_correspondence(tex_uv, patch_uv, P, V_I, base_normals)
    p_k = V_I[P.vertex_ids[chosen]]
    n_k = base_normals[P.vertex_ids[chosen]]
    ring = moved
    if tex.kind == "heightmap" and seam_handles:
        # The texture's first ring inside the seam, held at its displacement-mapped place
        # (eq. 1 on the disk-map correspondence): the seam then continues the base's
        # tangent plane instead of creasing where no random handle happens to fall.
        ring = np.concatenate([ring, np.setdiff1d(first_ring, b_S)])
    # Texture vertices held at their displacement-mapped place: the first ring's moved handles
    # and seam handles, and the texture handles (texture_rate; the seed's next draw, so the
    # patch handles' own draw is unchanged). Where the relief limit acts, the texture handles
    # go first, before any cut: they hold the displacement mapping, which is what crosses in a
    # crease (measured on the teddy's crease, 64² gravel: kept through the cuts, the limit cut
    # 1429 of 2604 vertices and the relief gain fell to 0.77, flagged).
    texture_handles = np.zeros(0, dtype=np.int64)
    if texture_rate > 0 and tex.kind == "heightmap":
        pool = np.setdiff1d(tex_interior, first_ring)
        texture_handles = choose_patch_vertices(pool, pool.size, texture_rate, seed + 1)
    own_ring = np.setdiff1d(ring, matched)
    ring = np.setdiff1d(np.concatenate([ring, texture_handles]), matched)
    patch_matched = matched
    matched = np.concatenate([patch_matched, ring])

    def handle_targets(V_S, heights, ring=ring):
        if heights is not None:
            return np.vstack([p_k + heights[patch_matched, None] * n_k, corr.displaced(heights)[ring]])
        return _detail_targets(V_S, F_S, b_S, tex_uv, matched, p_k, n_k, V_I, P, patch_uv, chosen, base_normals)

    targets = handle_targets(V_S, heights)
    times["constraints"] = time.perf_counter() - t

    say(f"solve ({method})")
    t = time.perf_counter()
    surface = BaseSurface(corr.base_points, corr.base_normals) if bend and method == "mve" else None
    if heights is not None:
        offsets, up = heights, R @ np.array([0.0, 0.0, 1.0])
    # The relief encoded, per texture vertex, as a factor of the one asked: GTT-MVE keeps detail
    # up to a local similarity, so where the correspondence stretches the texture its relief
    # grows with it; there the encoding carries it divided by the stretch.
    mve_height_map = heights is not None and method == "mve"  # hold_relief and match_relief act on these
    encoded = np.ones(V_S.shape[0])
    if hold_relief and mve_height_map:
        encoded = 1.0 / np.maximum(_local_scale(planar, F_S, tex_uv, V_I[P.vertex_ids], P, patch_uv, corr), 1.0)
    held = encoded  # hold_relief's share (match_relief's comes on top)

    def source(weights):
        """The texture as encoded, its relief cut to ``weights`` x the one asked."""
        return V_S - ((1 - weights * encoded) * offsets)[:, None] * up

    F_S_solved = F_S  # the faces solved on (the seam's relaxation, after each solve, flips some)

    def rebuilt(V_source, targets, guard=None):
        # The problem on the texture as encoded, with the handles held now, and a guard.
        return dataclasses.replace(build_problem(V_source, F_S_solved, b_S, V_I[glued], matched, targets, lam,
                                                 base_surface=surface), guard=guard)

    problem = rebuilt(source(np.ones(V_S.shape[0])), targets)
    guard_report = {"enabled": False, "start_relief": None}
    # (A detail mesh's offsets come from its boundary's plane, above: its tangential detail is
    # left to the solve.)
    if isinstance(init, str) and init == "auto":
        init = "displacement" if heights is not None or (method == "mve" and fold_guard) else "linearized"
    guarded = None
    if isinstance(init, str) and init == "displacement":
        init = corr.displaced(offsets)[problem.layout.unknown_ids]
        if method == "mve" and fold_guard:
            guarded, guarded_init, guard_report = _guarded(problem, corr, offsets, F_S, up)
    options = dict(solver=solver, jacobian=jacobian, tol=tol, max_iterations=max_iterations, progress=progress)

    solves = []

    def held_by_texture_handles(problem):
        # A fold-guarded solve with texture handles on: it can go on without them.
        return problem.guard is not None and own_ring.size < ring.size

    def solve(problem, init, stage):
        if method == "mve":
            crawl = GUARD_CRAWL if held_by_texture_handles(problem) else None
            out = solve_mve(problem, init=init, crawl=crawl, **options)
        elif method == "ncc":
            out = solve_ncc(problem, tol=tol, max_iterations=max_iterations, progress=progress)
        else:
            out = solve_lap(problem)
        alpha = out.history.get("alpha", [])
        solves.append({"stage": stage, "iterations": int(out.iterations), "reason": out.reason,
                       "cut_steps": int(sum(a < CUT for a in alpha)),
                       "careful_steps": int(sum(out.history.get("careful", []))),
                       "cg_iterations": int(sum(out.history.get("cg_iterations", []))),
                       "preconditioner_refreshes": int(out.history.get("preconditioner_refreshes", 0)),
                       "seconds": float(out.timings["total"])})
        return out

    result = solve(problem, init, "paper's energy" if guarded is not None else "solve")
    if guarded is not None:
        # The paper's energy first: where its minimiser folds nothing and crosses nothing
        # the guard would change nothing but the path (it costs steps even where it ends
        # inactive). Otherwise solve again with the guard, from its own unfolded start.
        folds, crossings = _folds_and_crossings(guarded, result.vertices, F_S)
        guard_report.update(used=bool(folds or crossings), unguarded_folds=folds,
                            unguarded_crossings=crossings, unguarded_iterations=int(result.iterations))
        if folds or crossings:
            say(f"fold guard: the paper's energy folds {folds} faces and crosses {crossings} pairs; "
                "solving again with the guard from its minimiser")
            restart, softened = _softened_at(guarded, result.vertices)
            result = solve(restart, result.vertices, "fold guard")
            left = int(folded_faces(guarded, result.vertices).size)
            # A face on the finite penalty can pass through edge-on where the barrier would
            # not let it, and leave its ring wound twice round a vertex with every face the
            # right way up (no fold, but the two sheets cross: models.branch_points).
            branched = 0 if left else int(branch_points(guarded, result.vertices).size)
            guard_report.update(restart_soft_faces=softened, restart_folds=left, restart_branch_points=branched,
                                restart_converged=bool(result.converged), start="paper's minimiser")
            # From here on (the relief's match and cuts, the texture handles let go) every face is
            # held by the barrier itself, under which no face can pass through edge-on: after a
            # restart that left every guarded face unfolded (unconverged too: the stall handling
            # below goes on from it), or from the displacement start.
            problem = guarded
            if left or branched or not np.all(np.isfinite(result.vertices)):
                # The finite penalty left faces folded, or a ring wound twice: solve the barrier
                # from its own unfolded start, the displacement mapping cut to fit.
                say(f"fold guard: from the paper's minimiser it left {left} faces folded and {branched} vertices "
                    "wound twice; solving again from the displacement mapping")
                guard_report["start"] = "displacement"
                result = solve(problem, guarded_init, "fold guard, from the displacement")
    match_report = {"enabled": bool(match_relief and mve_height_map), "applied": False,
                    "gain_before": None, "gain_rounds": [], "vertices": 0, "smallest_factor": 1.0,
                    "largest_factor": 1.0, "raise_undone": None, "skipped": None}
    if match_report["enabled"]:
        # The relief as measured on the solved texture (offsets from the base along its normal,
        # as the quality figures measure it) against the one asked: while its slope is outside
        # [1 / RELIEF_MATCH, RELIEF_MATCH], encode the relief divided by its local gain and
        # solve again from there (at most RELIEF_MATCH_ROUNDS times).
        matched_by = np.ones(V_S.shape[0])
        checked = None  # the folds and crossings of the solve in hand, where a raise measured them
        for _ in range(RELIEF_MATCH_ROUNDS + 1):
            achieved = corr.offsets_of(problem.full_vertices(result.vertices))
            gain = relief_gain(heights, achieved)
            match_report["gain_rounds"].append(gain)
            lower, higher = gain > RELIEF_MATCH, gain < 1.0 / RELIEF_MATCH  # (NaN, a flat map: neither)
            if not (lower or higher) or len(match_report["gain_rounds"]) > RELIEF_MATCH_ROUNDS:
                break
            if not result.converged:
                # (a guarded solve that stalled on the barrier: its relief is not the solve's answer)
                match_report["skipped"] = f"the solve before it did not converge ({result.reason})"
                break
            local = np.clip(_local_gain(heights, achieved, corr, P), *((1.0, np.inf) if lower else (0.0, 1.0)))
            factor = np.clip(matched_by / np.maximum(local, 1e-300), 1.0 / RELIEF_MATCH_MAX, RELIEF_MATCH_MAX)
            say(f"relief gain {gain:.2f}: encoding the relief divided by its local gain and solving again")
            encoded = held * factor
            previous = (problem, result)
            problem = rebuilt(source(np.ones(V_S.shape[0])), targets, problem.guard)
            result = solve(problem, result.vertices, "relief matched")
            if higher:
                # More relief can fold or cross where less did not: a raise is checked (the
                # quality figures' tests, on the texture alone) and undone if it did.
                before = checked or _texture_folds_and_crossings(previous[0].full_vertices(previous[1].vertices),
                                                                 F_S, corr)
                after = _texture_folds_and_crossings(problem.full_vertices(result.vertices), F_S, corr)
                why = (f"it did not converge ({result.reason})" if not result.converged else
                       f"it folded {after[0]} faces and crossed {after[1]} pairs (before: {before[0]} and {before[1]})"
                       if after[0] > before[0] or after[1] > before[1] else None)
                if why is not None:
                    match_report["raise_undone"] = why
                    say(f"relief matching: the raise {why}; undone")
                    problem, result = previous
                    encoded = held * matched_by
                    break
            checked = after if higher else None
            matched_by = factor
        match_report.update(applied=bool(np.any(matched_by != 1)), gain_before=match_report["gain_rounds"][0],
                            vertices=int(np.sum(matched_by != 1)), smallest_factor=float(matched_by.min()),
                            largest_factor=float(matched_by.max()))
    times["solve"] = time.perf_counter() - t
    times["stitch"] = 0.0

    weights = np.ones(V_S.shape[0])
    limit_report = {"enabled": bool(limit_relief), "rounds": 0, "crossings": [], "iterations": [],
                    "limited_vertices": 0, "smallest_factor": 1.0, "crossings_before_dropping_texture_handles": 0,
                    "texture_handles_dropped": None, "flat_crossings": None, "stopped": None}
    while True:
        say("stitch")
        t = time.perf_counter()
        V_tex = problem.full_vertices(result.vertices)
        seam_report = {"enabled": bool(relax_seam), "moved_vertices": 0, "flipped_edges": 0}
        F_S = F_S_solved
        if relax_seam:
            V_tex, F_S, seam_report["moved_vertices"], seam_report["flipped_edges"] = relax_texture_seam(
                V_tex, F_S, b_S, corr.base_normals, fixed=matched)
        patch_faces = np.flatnonzero(in_patch)
        V_T, F_T, base_index, texture_index = stitch(V_I, F_I, patch_faces, P.vertex_ids[P.interior], F_S, b_S,
                                                     glued, V_tex)
        texture_faces = np.arange(F_T.shape[0] - F_S.shape[0], F_T.shape[0])
        crossing = self_intersecting_pairs(V_T, F_T, texture_faces)
        times["stitch"] += time.perf_counter() - t
        # A fold-guarded solve that ran out of steps (or stalled) with the texture handles on:
        # they hold the displacement mapping, which folds in a crease, and the barrier blocks
        # every step towards them (measured on a teddy disk of radius 0.2 x its size across the
        # crease, 64² gravel: 200 steps, 197 of them cut, relief gain 0.21 and a folded face;
        # without them, from where it stopped, 66 steps and two relief cuts: no fold, no
        # crossing, gain 0.77; benchmarks/render_relief_limit.py, on the patch as smoothed
        # before spikes of two faces were removed).
        stalled = held_by_texture_handles(problem) and not result.converged
        if not stalled and (not limit_relief or crossing.shape[0] == 0
                            or limit_report["rounds"] == RELIEF_LIMIT_ROUNDS):
            break
        if not stalled and limit_report["rounds"] and crossing.shape[0] >= limit_report["crossings"][-1]:
            # The last cut removed none of the crossings. Where the texture crosses itself even
            # laid flat on the base (its surface closer to itself than the texture's faces can
            # follow, as in a camel's mouth slit), no relief cut can remove those, and each
            # further cut costs a solve that the quality gate then flags anyway
            # (benchmarks/random_patches.py --seed 9, camelhead 1289: 4 such pairs; four cuts
            # took 264 steps and 504 s and left 202 of 625 crossing pairs). So the cutting stops
            # when every pair left is one of those; others a further cut can still remove (seed
            # 9's teddy 1076: 6 pairs left by the third cut, 3 crossing laid flat; the fourth
            # cut left none).
            flat = _flat_crossing_pairs(corr, F_S)
            limit_report["flat_crossings"] = int(flat.shape[0])
            if flat.shape[0] and _crossings_left_are_flat(crossing, texture_faces[0], flat):
                limit_report["stopped"] = (f"the last cut left {crossing.shape[0]} crossing pairs of "
                                           f"{limit_report['crossings'][-1]}, and laid flat on the base the "
                                           f"texture crosses itself at {limit_report['flat_crossings']}")
                say(f"relief limit: {limit_report['stopped']}; not cutting further")
                break
        t = time.perf_counter()
        if own_ring.size < ring.size:
            # First let go of the texture handles, which hold the displacement mapping (what
            # crosses in a crease), and solve again with the relief as asked.
            matched, ring = np.concatenate([patch_matched, own_ring]), own_ring
            limit_report["crossings_before_dropping_texture_handles"] = int(crossing.shape[0])
            limit_report["texture_handles_dropped"] = "fold guard stalled" if stalled else "crossings"
            say(f"fold guard stopped unconverged ({result.reason}); solving again without the texture handles"
                if stalled else
                f"relief limit: {crossing.shape[0]} crossing face pairs; solving again without the texture handles")
        else:
            # Relief deeper than the room the base leaves it (a concave crease whose sides'
            # offsets meet): halve it around the crossing faces and solve again from where this
            # solve ended.
            crossed = crossing.ravel()
            crossed = crossed[crossed >= texture_faces[0]] - texture_faces[0]
            cut = _limited_relief(weights, planar, F_S[crossed], offsets)
            if np.array_equal(cut, weights):  # no relief there to cut (a flat texture crossing)
                break
            weights = cut
            limit_report["rounds"] += 1
            limit_report["crossings"].append(int(crossing.shape[0]))
            limit_report["iterations"].append(int(result.iterations))
            say(f"relief limit: {crossing.shape[0]} crossing face pairs; halving the relief around them "
                f"(round {limit_report['rounds']} of {RELIEF_LIMIT_ROUNDS})")
        V_S_limited = source(weights)
        problem = rebuilt(V_S_limited, handle_targets(V_S_limited, None if heights is None else weights * heights, ring),
                          problem.guard)
        result = solve(problem, result.vertices,
                       f"relief cut {limit_report['rounds']}" if limit_report["rounds"] else "without texture handles")
        times["solve"] += time.perf_counter() - t
    limit_report.update(limited_vertices=int(np.sum(weights < 1)), smallest_factor=float(weights.min()),
                        remaining_crossings=int(crossing.shape[0]))
    t = time.perf_counter()
    import trimesh

    mesh = trimesh.Trimesh(V_T, F_T, process=False)
    _check_output(F_T, V_T.shape[0], texture_index, was_watertight)
    located = dataclasses.replace(corr, output_ids=np.asarray(texture_index, dtype=np.int64), offsets=heights)
    times["stitch"] += time.perf_counter() - t

    say("quality")
    t = time.perf_counter()
    quality = _assess(V_T, F_T, texture_faces, texture_index, located, offsets, b_S,
                      loop_edge_lengths(V_I, b_P_ref).sum() / np.pi, problem, result, V_base, F_base, P,
                      correspondence_stretch(planar, F_S, corr.base_points), crossing, weights,
                      limit_report["flat_crossings"])
    times["quality"] = time.perf_counter() - t
    times["total"] = time.perf_counter() - t0
    report = {
        "method": method,
        "solver": result.method,
        "lambda": lam,
        "rate": rate,
        "seed": seed,
        "start_offset": offset,
        "texture_kind": tex.kind,
        "texture_vertices": int(V_S.shape[0]),
        "patch_vertices": int(P.n_vertices),
        "patch_boundary": int(b_P.size),
        "refined_boundary": int(b_S.size),
        "handles": int(matched.size),
        "texture_rate": float(texture_rate if tex.kind == "heightmap" else 0.0),
        "scale": float(scale),
        "scale_by": scale_by,
        "outline": outline_used,
        "correspondence": correspondence_used,
        "bent_encoding": surface is not None,
        "output_vertices": int(V_T.shape[0]),
        "output_faces": int(F_T.shape[0]),
        # _check_output verified the stitched edges; the base's others are the input's own.
        "watertight": bool(was_watertight),
        "iterations": int(result.iterations),
        "converged": bool(result.converged),
        "reason": result.reason,
        "energy": [float(e) for e in result.history["energy"]],
        "reconstruction": [float(e) for e in result.history["reconstruction"]],
        "constraint": [float(e) for e in result.history["constraint"]],
        "cg_iterations": [int(k) for k in result.history.get("cg_iterations", [])],
        "preconditioner_refreshes": int(result.history.get("preconditioner_refreshes", 0)),
        "solver_timings": {k: float(v) for k, v in result.timings.items()},
        "timings": {k: float(v) for k, v in times.items()},
        "quality": quality,
        "fold_guard": guard_report,
        "relief_limit": limit_report,
        "hold_relief": {"enabled": bool(hold_relief and mve_height_map),
                        "vertices": int(np.sum(held < 1)), "smallest_factor": float(held.min())},
        "match_relief": match_report,
        "seam_relaxation": seam_report,
        "solves": solves,
    }
    out = TransferResult(mesh=mesh, solve=result, report=report, base_index=base_index, problem=problem,
                         correspondence=located, relief_factor=weights)
    if not quality["ok"]:
        warnings.warn("gttjax.transfer: the output failed its quality checks: " + "; ".join(quality["problems"]),
                      QualityWarning, stacklevel=2)
    return out


class QualityWarning(UserWarning):
    """A transfer produced an output that failed a quality check (see ``report["quality"]``)."""


def _assess(V_T, F_T, texture_faces, texture_index, corr, asked, b_S, patch_diameter, problem, result,
            V_base, F_base, patch, area_stretch, crossings, relief_limit, flat_crossings=None) -> dict:
    """The quality figures of a stitched output (see :func:`gttjax.quality.assess_transfer`);
    ``crossings`` are the crossing pairs of ``texture_faces`` (the pipeline tests them once)."""
    from ..quality import assess_transfer, triangle_angles

    b_P = patch.vertex_ids[patch.boundary]
    in_patch_base = np.zeros(F_base.shape[0], dtype=bool)
    in_patch_base[patch.face_ids] = True

    on_seam = np.zeros(V_base.shape[0], dtype=bool)
    on_seam[b_P] = True
    kept_seam = np.flatnonzero(~in_patch_base & on_seam[F_base].any(axis=1))
    base_min = float(triangle_angles(V_base, F_base[kept_seam]).min()) if kept_seam.size else 180.0
    handles = problem.layout.unknown_ids[problem.handle_rows] if problem.handle_rows.size else None
    return assess_transfer(
        V_T, F_T, texture_faces, texture_index[b_S], corr.base_points, corr.base_normals, corr.output_ids,
        asked, patch_diameter,
        handle_positions=None if handles is None else V_T[texture_index[handles]],
        handle_targets=problem.handle_targets, base_seam_min_angle=base_min, energy=result.energy,
        base_size=float(np.linalg.norm(np.ptp(V_base, axis=0))), area_stretch=area_stretch, crossings=crossings,
        relief_limit=relief_limit, flat_crossings=flat_crossings,
    )


def _guarded(problem, corr, heights, F_S, up):
    """Put the fold guard on an MVE problem and find an unfolded start for it.

    Faces are measured against their area laid flat on the patch by the disk map (``t = 0``
    below), so the map's own distortion near the seam does not count against the guard's
    threshold; the few faces that fold even laid flat (measured: 0-33 per patch, next to the
    seam, where a texture face spans several coarse base faces) are measured against their
    source area and get the guard's finite penalty instead of its barrier.

    The start is the displacement mapping ``p + t ε n`` with the largest ``t`` in ``[0, 1]``
    (bisection) at which every barrier-guarded face keeps half the threshold: on a base whose
    curvature radius is below the relief somewhere, the full displacement folds there (offset
    lines cross), and the barrier needs an unfolded start, with a margin (Gauss-Newton crawls
    on a barrier it starts against).
    """
    ref = corr.base_normals[F_S].sum(axis=1)
    source = fold_barrier(dataclasses.replace(problem, guard=FoldGuard(ref, up)))
    source_area, mask = source_projected_areas(problem, up)
    ids = problem.layout.unknown_ids

    def start(t):
        return (corr.base_points + (t * heights)[:, None] * corr.base_normals)[ids]

    def measure(t, barrier):
        return fold_measures(problem, start(t), barrier)

    # d against the source's areas, times the source area: the flat placement's own areas.
    flat_area = measure(0.0, source) * source_area
    soft = mask & (flat_area <= 0)
    areas = np.where(soft, source_area, np.where(mask, flat_area, 0.0))
    guard = FoldGuard(ref, up, soft=soft, areas=areas)
    guarded = dataclasses.replace(problem, guard=guard)
    barrier = fold_barrier(guarded)
    hard = mask & ~soft

    def ok(t):
        return not np.any(hard & (measure(t, barrier) < 0.5 * guard.threshold))

    if ok(1.0):
        lo = 1.0
    else:
        lo, hi = 0.0, 1.0
        for _ in range(6):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return guarded, start(lo), {"enabled": True, "start_relief": lo, "soft_faces": int(soft.sum())}


def _softened_at(guarded, x):
    """``guarded`` with the faces that ``x`` (the paper's minimiser) takes below half the
    guard's threshold, folded ones included, given the guard's finite penalty instead of its
    barrier, so that the guarded solve can start at ``x``; and how many faces that softens.

    From the paper's minimiser the guarded solve only has to pull those faces back (measured on
    Fertility 1.15M with 128² gravel: 11 steps to an energy 0.6% above the paper's, against 24
    steps to 2.4% above it from the displacement mapping cut to fit under the barrier). The
    penalty is finite: where it leaves a face folded, :func:`transfer` solves again from the
    displacement mapping."""
    barrier = fold_barrier(guarded)
    m = guarded.faces.shape[0]
    close = np.asarray(barrier.mask)[:m] & (fold_measures(guarded, x, barrier) < 0.5 * guarded.guard.threshold)
    soft = close if guarded.guard.soft is None else guarded.guard.soft | close
    softened = int(np.sum(close & ~np.asarray(barrier.soft)[:m]))
    return dataclasses.replace(guarded, guard=dataclasses.replace(guarded.guard, soft=soft)), softened


def _local_scale(planar, F_S, tex_uv, V_patch, patch, patch_uv, corr):
    """Each texture vertex's linear scale on the base under the correspondence, at the patch's
    resolution: the square root of the patch faces' area on the base over their area in the
    disk, against the texture's own area over its disk area, interpolated to the texture's
    vertices through the correspondence (smooth at the base's scale, not the texture's)."""
    import igl

    area_uv = igl.doublearea(np.column_stack([patch_uv, np.zeros(len(patch_uv))]), patch.faces)
    density = igl.doublearea(V_patch, patch.faces) / np.maximum(area_uv, 1e-300)
    tex_uv3 = np.column_stack([tex_uv, np.zeros(len(tex_uv))])
    own = igl.doublearea(planar, F_S).sum() / igl.doublearea(tex_uv3, F_S).sum()
    n = len(V_patch)
    weight = np.bincount(patch.faces.ravel(), np.repeat(area_uv, 3), minlength=n)
    at_vertex = np.bincount(patch.faces.ravel(), np.repeat(area_uv * density, 3), minlength=n)
    at_vertex = at_vertex / np.maximum(weight, 1e-300) / own
    local = np.searchsorted(patch.face_ids, corr.base_faces)
    return np.sqrt(np.einsum("nk,nk->n", corr.barycentric, at_vertex[patch.faces[local]]))


def _local_gain(asked, achieved, corr, patch) -> np.ndarray:
    """Each texture vertex's relief gain at the patch's resolution: the least-squares slope of
    ``achieved`` against ``asked`` offsets over the texture vertices on the faces around each
    patch vertex and its one ring (weighted by their barycentric coordinates), interpolated
    back to the texture vertices through the correspondence. 1 where the relief asked there
    varies too little to measure a slope (under a tenth of its variance over the texture)."""
    import scipy.sparse as sp

    local = np.searchsorted(patch.face_ids, corr.base_faces)
    corners = patch.faces[local]
    w = corr.barycentric
    n = patch.n_vertices

    def gather(values):
        return np.bincount(corners.ravel(), (w * values[:, None]).ravel(), minlength=n)

    sums = np.column_stack([gather(v) for v in (np.ones_like(asked), asked, achieved, asked * asked, asked * achieved)])
    # Each patch vertex's sums and its one ring's (every edge once, in both directions).
    edges = np.unique(np.sort(patch.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1), axis=0)
    ring = sp.coo_matrix((np.ones(2 * len(edges)), (edges.ravel(), edges[:, ::-1].ravel())), shape=(n, n)).tocsr()
    sums = sums + ring @ sums
    s1, sa, so, saa, sao = sums.T
    var = saa - sa * sa / np.maximum(s1, 1e-300)
    cov = sao - sa * so / np.maximum(s1, 1e-300)
    enough = var > 0.1 * np.var(asked) * s1
    gain = np.where(enough, cov / np.where(enough, var, 1.0), 1.0)
    return np.einsum("nk,nk->n", w, gain[corners])


def _limited_relief(weights, planar, crossed_faces, offsets, factor=0.5):
    """``weights`` with the relief halved at the vertices of ``crossed_faces`` (texture faces),
    the cut tapering off (a cosine) to none at ``RELIEF_LIMIT_TAPER`` x the largest offset from
    them, measured in the texture's plane."""
    from scipy.spatial import cKDTree

    radius = RELIEF_LIMIT_TAPER * float(np.abs(offsets).max())
    if radius <= 0:
        return weights
    d, _ = cKDTree(planar[np.unique(crossed_faces)]).query(planar, distance_upper_bound=radius)
    bump = np.where(np.isfinite(d), 0.5 * (1 + np.cos(np.pi * np.minimum(d / radius, 1.0))), 0.0)
    return weights * (1 - (1 - factor) * bump)


def _flat_crossing_pairs(corr, F_S) -> np.ndarray:
    """Crossing pairs ``(k, 2)`` of texture faces (rows of ``F_S``) laid flat on the base: each
    vertex at its place on the patch."""
    return np.asarray(self_intersecting_pairs(corr.base_points, F_S), dtype=np.int64).reshape(-1, 2)


def _crossings_left_are_flat(crossing, first_texture_face: int, flat) -> bool:
    """Whether every crossing pair of the output (``crossing``: rows of its faces, the texture's
    from ``first_texture_face`` on) is a pair of texture faces that crosses laid flat too
    (``flat``: rows of ``F_S``), which no cut of the relief can remove."""
    pairs = np.sort(np.asarray(crossing, dtype=np.int64).reshape(-1, 2), axis=1) - first_texture_face
    if pairs.size == 0:
        return True
    if pairs.min() < 0:  # a pair with a base face: the relief can lift off it
        return False
    flat = {tuple(p) for p in np.sort(np.asarray(flat, dtype=np.int64).reshape(-1, 2), axis=1)}
    return all(tuple(p) in flat for p in pairs)


def _texture_folds_and_crossings(V_tex, F_S, corr) -> tuple[int, int]:
    """Faces of the texture alone folded against the base normals at their corners' places (the
    quality figures' test), and its crossing pairs."""
    from ..quality import flipped_faces

    folds = flipped_faces(V_tex, F_S, corr.base_normals[F_S].sum(axis=1)).size
    return int(folds), int(self_intersecting_pairs(V_tex, F_S).shape[0])


def _folds_and_crossings(guarded, x, F_S) -> tuple[int, int]:
    """Faces of the texture alone folded against the guard's normals, and its crossing pairs."""
    folds = int(folded_faces(guarded, x, soft=True).size)
    crossings = int(self_intersecting_pairs(guarded.full_vertices(x), F_S).shape[0])
    return folds, crossings


def _patch_shaped(tex, V_patch, F_patch, loop, fractions, patch_area, boundary_length, scale_by):
    """The height map cut to a round outline with the patch boundary's corners (the corners
    of its :func:`developed_outline`, on the footprint's circle: :func:`cornered_circle`), and
    the texture's scale.

    Where that outline is not star-shaped or the footprint rings cannot grade from it (a deep,
    narrow notch of the patch boundary), it is blended half-way (then three quarters) towards
    the plain circle; ``None`` if that fails too, or if the boundary's edges are shorter than
    two pixels on average (corners the map cannot resolve, and the rings then coarsen towards
    the pixel grid: a flat texture on a finely meshed cylinder lay 14x farther off the patch),
    and the round outline is used.
    """
    from ..geometry.footprint import (cornered_circle, developed_outline, footprint_perimeter, footprint_radius,
                                      outline_points, star_shaped)

    shape = tex.heights.shape
    if len(loop) > 0.5 * footprint_perimeter(shape, "disk") * (max(shape) - 1):
        return None
    flat = developed_outline(V_patch, F_patch, loop)
    if flat is None:
        return None
    R = footprint_radius(shape, "disk")
    cornered = R * cornered_circle(flat, fractions)
    circle = outline_points(fractions, R, "disk")
    for t in (0.0, 0.5, 0.75):
        outline = (1 - t) * cornered + t * circle
        if not star_shaped(outline):
            continue
        scale = tex.scale_on(patch_area, boundary_length, scale_by, outline=outline)
        try:
            return tex.fitted(fractions, scale, boundary_length / np.pi, outline=outline), scale
        except TextureError:
            continue
    return None


def _start_offset(start, seed, loop, source_points, target_points) -> int:
    """Cyclic offset of the texture boundary along the patch boundary ``loop``."""
    if start == "auto":
        return best_start_offset(source_points, target_points)
    if start == "random":
        return int(np.random.default_rng(seed).integers(loop.size))
    hits = np.flatnonzero(loop == int(start))
    if hits.size == 0:
        raise PatchError(f"start vertex {start} is not on the patch boundary")
    return int(hits[0])


def _planar_loop(P):
    """A closed polyline projected on its best-fit plane, and that plane's normal."""
    n = loop_normal(P)
    return P - np.outer((P - P.mean(axis=0)) @ n, n), n


def _planar_loop_length(P) -> float:
    """Length of a closed polyline projected on its best-fit plane."""
    Q, _ = _planar_loop(P)
    return float(np.linalg.norm(np.roll(Q, -1, axis=0) - Q, axis=1).sum())


def _planar_loop_area(P) -> float:
    """Area enclosed by a closed polyline projected on its best-fit plane."""
    Q, n = _planar_loop(P)
    Q = Q - Q.mean(axis=0)
    return float(abs(0.5 * np.cross(Q, np.roll(Q, -1, axis=0)).sum(axis=0) @ n))


def _detail_targets(V_S, F_S, b_S, tex_uv, matched, p_k, n_k, V_I, P, patch_uv, chosen, base_normals):
    """Handles of a 3D detail mesh by eq. (30): ``v̄_j = p_k + d_x t_k + d_y b_k + d_z ñ_k``.

    ``d_j`` is the displacement of texture vertex ``j`` from its parametric base position on
    the plane of the texture's boundary (the disk map scaled to the boundary's length), in
    that plane's frame ``(t_S, b_S, n_S)`` with ``t_S`` along the disk map's ``u`` axis;
    ``(t_k, b_k, ñ_k)`` is the same frame on the patch, from the patch's disk map.
    """
    c = V_S[b_S].mean(axis=0)
    n_S = loop_normal(V_S[b_S])
    radius = loop_edge_lengths(V_S, b_S).sum() / (2 * np.pi)
    grad = tangent_frames(V_S, F_S, tex_uv, np.broadcast_to(n_S, V_S.shape).copy())[0].mean(axis=0)
    t_S = grad - (grad @ n_S) * n_S
    t_S /= np.linalg.norm(t_S)
    b_Sf = np.cross(n_S, t_S)
    base_pos = c + radius * (tex_uv[matched, :1] * t_S + tex_uv[matched, 1:] * b_Sf)
    off = V_S[matched] - base_pos
    off_c = V_S[matched] - c
    d = np.stack([off @ t_S, off @ b_Sf, off_c @ n_S], axis=1)
    t_all, b_all = tangent_frames(V_I[P.vertex_ids], P.faces, patch_uv, base_normals[P.vertex_ids])
    return p_k + d[:, :1] * t_all[chosen] + d[:, 1:2] * b_all[chosen] + d[:, 2:] * n_k


def _check_output(F, n_vertices, touched, was_watertight) -> None:
    """The stitched mesh must be conforming; anything else is a bug, not bad input.

    Only edges at ``touched`` vertices (the texture's, seam included) can have changed, and
    every face around such an edge touches one of them: the edge checks run on those faces
    alone, so the cost follows the texture, not the base.
    """
    from ..geometry.validation import _check_edges

    used = np.zeros(n_vertices, dtype=bool)
    used[F.ravel()] = True
    if not used.all():
        raise GTTError(f"internal error: stitched mesh has {int((~used).sum())} unreferenced vertices")
    at = np.zeros(n_vertices, dtype=bool)
    at[touched] = True
    local = F[at[F].any(axis=1)]
    edges = _check_edges(local, n_vertices)
    if was_watertight:
        mine = at[edges.keys // n_vertices] | at[edges.keys % n_vertices]  # an edge at a touched vertex
        if np.any(edges.counts[mine] != 2):
            raise GTTError("internal error: the base was watertight but the stitched mesh is not")
