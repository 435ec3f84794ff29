"""The variational GTT models (24)-(26) on a source mesh, and the inverse problems (5), (9), (15).

Every model here is posed on a *source* mesh ``(V_S, F_S)`` (the geometric texture) with

* Dirichlet vertices ``fixed_ids`` pinned at ``fixed_positions`` (the patch boundary);
* handles ``handle_ids`` (unknown vertices) softly pulled to ``handle_targets`` with weight λ;
* descriptors computed from ``V_S`` itself (so they are frozen during the solve).

All three energies are written as one stacked residual (SPEC):

``J(V) = ½ Σ_{i unknown} ||ρ_i(V)||² + λ Σ_h ||v_h - v̄_h||²``

with ``ρ_i = (L_w V - δ_L)_i`` (GTT-LAP, eq. 24), ``ρ_i = (N_w V - δ^{(k)})_i`` (GTT-NCC,
eq. 25, re-aimed by (34)), or ``ρ_i = v_i - F_i(V; w, b)`` (GTT-MVE, eq. 26 = (36)). Only
unknown (non-Dirichlet) vertices carry a residual term. With no handles (or ``λ = 0``) these
are the inverse problems (5), (9), (15) with Dirichlet boundary: :func:`decode_lap`,
:func:`decode_ncc`, :func:`decode_mve`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from ._args import index_array, real
from ._arrays import device_array
from ._config import needs_x64
from .descriptors import (
    bent_mve_heights,
    check_mve_encoding,
    check_weights,
    cotangent_row_sums,
    edge_normal_cosines,
    laplacian_weights,
    mve_encoding,
    mve_normals,
    ncc_weights,
    vertex_normals,
    weight_matrix,
)
from .errors import ArgumentError, PatchError
from .geometry.dirichlet import DirichletLayout, dirichlet_layout, pad_to_bucket
from .geometry.validation import validate_mesh
from .solvers import mve_system as mv
from .solvers._compile import CompileTimer, call
from .solvers import gauss_newton
from .solvers.gauss_newton import rms_radius
from .solvers.linear import DirichletLeastSquares
from .solvers.result import SolveResult

MVE_SOLVERS = gauss_newton.SOLVERS
INITIAL_GUESSES = ("linearized", "source", "ncc", "minimal")

_laplacian_weights_jit = jax.jit(laplacian_weights, static_argnames="kind")
_cotangent_row_sums_jit = jax.jit(cotangent_row_sums)
_ncc_weights_jit = jax.jit(ncc_weights)
_vertex_normals_jit = jax.jit(vertex_normals)
def _mve_encoding_with_checks(V, rings):
    """``(w, b)`` and what :func:`check_mve_encoding` needs, in one compiled call."""
    w, b = mve_encoding(V, rings)
    normals = mve_normals(V, rings)
    return w, b, normals, edge_normal_cosines(V, rings, normals)


_mve_encoding_jit = jax.jit(_mve_encoding_with_checks)


@dataclass(frozen=True, eq=False)
class FoldGuard:
    """Ask GTT-MVE to keep every face of the texture unfolded (the barrier of
    :class:`gttjax.solvers.mve_system.FoldBarrier`; not in the paper).

    Attributes
    ----------
    normals : (n_faces, 3) float
        A reference direction per source face (the base's normal where the face lands): a
        face is folded when its normal turns against it.
    source_normal : (3,) float
        The source texture's own up direction (the height map's ``+z``, placed): faces are
        measured against their area projected on it, and faces that already overhang in the
        source (projected area under 1% of their area) are not guarded.
    threshold : float
        The barrier acts on faces whose projected area falls below this fraction of the
        source's (0.2: a height map laid on a smooth patch keeps 0.5-1.5).
    weight : float
        Barrier weight, times the mean source edge length (so it scales with the mesh).
    soft : (n_faces,) bool, optional
        Faces that get a finite penalty instead of the barrier (those folded at the start:
        a barrier cannot start from a folded face).
    areas : (n_faces,) float, optional
        Reference areas (twice the area, projected) that ``threshold`` is a fraction of,
        instead of the source's own projected areas; faces with ``areas <= 0`` are not
        guarded. The pipeline passes the texture's areas laid flat on the patch, so that
        the disk map's own distortion does not count against the threshold.
    """

    normals: np.ndarray
    source_normal: np.ndarray
    threshold: float = 0.2
    weight: float = 1.0
    soft: np.ndarray | None = None
    areas: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class BaseSurface:
    """The base surface under each source vertex, to bend the MVE encoding onto it.

    Without it the MVE encoding is the source's own (eq. 11-12): a flat texture encodes a
    plane, and only the handles bend it onto a curved patch, as a membrane pinned at a few
    points (``benchmarks/render_bend.py``: a flat texture on the bunny's ear tip, through the
    harmonic correspondence, lies a median 1.74% of the patch diameter off the base, 1.08%
    bent). With it the heights ``b`` also
    carry the base's curvature
    (:func:`gttjax.descriptors.bent_mve_heights`), and the handles only have to hold the
    position.

    Attributes
    ----------
    points : (n_source, 3) float
        The base point under each source vertex (the pipeline's disk-map correspondence).
    normals : (n_source, 3) float
        The base's unit normal there, smooth across faces (interpolated vertex normals).
    """

    points: np.ndarray
    normals: np.ndarray


@dataclass(frozen=True, eq=False)
class GTTProblem:
    """A source mesh with Dirichlet data and handles, laid out for the solvers."""

    layout: DirichletLayout
    source: np.ndarray
    faces: np.ndarray
    fixed_positions: np.ndarray
    handle_rows: np.ndarray
    handle_targets: np.ndarray
    lam: float
    guard: FoldGuard | None = None
    base_surface: BaseSurface | None = None

    @property
    def n_unknown(self) -> int:
        return self.layout.n_unknown

    def source_local(self) -> jnp.ndarray:
        """Source vertices in the local index space (padded), for the descriptors."""
        return self.to_local(self.source)

    def to_local(self, X) -> jnp.ndarray:
        """Per-vertex rows ``X`` (mesh order) in the local index space (padded)."""
        L = self.layout
        X = np.asarray(X)
        return device_array(np.concatenate([L.pad_unknowns(X[L.unknown_ids]), L.pad_fixed(X[L.fixed_ids])]))

    def target_local(self, x_padded) -> jnp.ndarray:
        """Local vertices with unknowns ``x`` and the Dirichlet *target* positions."""
        return device_array(np.concatenate([np.asarray(x_padded), self.layout.pad_fixed(self.fixed_positions)]))

    def split_columns(self, A):
        """``(A_u, A_f)``: unknown and fixed columns of a local weight matrix."""
        L = self.layout
        A = A.tocsc()
        return A[:, : L.n_unknown], A[:, L.n_rows : L.n_rows + L.fixed_ids.size]

    def full_vertices(self, x_unknown) -> np.ndarray:
        """Mesh-order ``(n_vertices, 3)``: solved unknowns and Dirichlet positions."""
        return self.layout.assemble(x_unknown, self.fixed_positions)


@needs_x64
def build_problem(
    V_source, F_source, fixed_ids, fixed_positions=None, handle_ids=(), handle_targets=None, lam: float = 1.0,
    base_surface: BaseSurface | None = None,
) -> GTTProblem:
    """Validate a source mesh and lay out its Dirichlet problem.

    Parameters
    ----------
    V_source : (n, 3) float
        Source (texture) vertices; descriptors are computed from them.
    F_source : (m, 3) int
        Its faces, consistently oriented.
    fixed_ids : (k,) int
        Dirichlet vertices (typically the boundary loop).
    fixed_positions : (k, 3) float, optional
        Their target positions (default: where they are in ``V_source``).
    handle_ids : (h,) int
        Handle vertices (mesh ids, none of them fixed); repeats are allowed and add up.
    handle_targets : (h, 3) float
        Handle targets ``v̄``.
    lam : float
        λ ≥ 0, the handle weight (term ``λ Σ ||v_h - v̄_h||²``).
    base_surface : BaseSurface, optional
        The base under each source vertex: GTT-MVE then bends its encoding onto it (see
        :class:`BaseSurface`; LAP and NCC ignore it).
    """
    V, F = validate_mesh(V_source, F_source)
    layout = dirichlet_layout(F, V.shape[0], fixed_ids)
    fixed = V[layout.fixed_ids] if fixed_positions is None else np.asarray(fixed_positions, dtype=np.float64)
    if fixed.shape != (layout.fixed_ids.size, 3) or not np.isfinite(fixed).all():
        raise PatchError(f"fixed_positions must be a finite ({layout.fixed_ids.size}, 3) array")
    handle_ids = index_array("handle_ids", handle_ids, V.shape[0], what="vertex ids", error=PatchError)
    targets = np.zeros((0, 3)) if handle_targets is None else np.asarray(handle_targets, dtype=np.float64)
    if targets.shape != (handle_ids.size, 3) or not np.isfinite(targets).all():
        raise PatchError(f"handle_targets must be a finite ({handle_ids.size}, 3) array")
    lam = real("lam (λ)", lam, low=0.0)
    _check_scale("handle_targets", targets, V, fixed)
    local = layout.to_local[handle_ids] if handle_ids.size else handle_ids
    if np.any(local >= layout.n_rows):
        bad = handle_ids[local >= layout.n_rows]
        raise PatchError(f"handles {bad[:5].tolist()} are Dirichlet vertices; a handle must be free")
    if base_surface is not None:
        base_surface = _checked_base_surface(base_surface, V, fixed)
    return GTTProblem(layout, V, F, fixed, local, targets, float(lam), base_surface=base_surface)


def _checked_base_surface(surface, V, fixed) -> BaseSurface:
    points = np.asarray(surface.points, dtype=np.float64)
    normals = np.asarray(surface.normals, dtype=np.float64)
    for name, X in (("points", points), ("normals", normals)):
        if X.shape != V.shape or not np.isfinite(X).all():
            raise ArgumentError(f"base_surface.{name} must be a finite {V.shape} array, one row per source vertex")
    lengths = np.linalg.norm(normals, axis=1)
    if not np.all(np.abs(lengths - 1.0) < 1e-6):
        raise ArgumentError(f"base_surface.normals must be unit vectors (lengths {lengths.min():.3g}-"
                            f"{lengths.max():.3g})")
    _check_scale("base_surface.points", points, V, fixed)
    return BaseSurface(points, normals)


# Positions farther than this many problem sizes from the problem are refused: the energies
# (squared distances) would overflow float64 or lose every significant digit of the texture.
MAX_SCALE = 1e6


def _problem_scale(V, fixed):
    pts = np.concatenate([V, fixed])
    return pts.mean(axis=0), max(float(np.ptp(pts, axis=0).max()), np.finfo(float).tiny)


def _check_scale(name, X, V, fixed):
    if X.size == 0:
        return
    centre, size = _problem_scale(V, fixed)
    far = float(np.abs(X - centre).max())
    if far > MAX_SCALE * size:
        raise ArgumentError(f"{name} reach {far:.3g} from the problem's centre, {far / size:.3g} times its size "
                            f"({size:.3g}); positions beyond {MAX_SCALE:g} sizes are refused (a unit mix-up?)")


def _linear_model(problem: GTTProblem, weights, method: str, row_scale=None):
    """Shared LAP/NCC set-up: weight matrix, factored normal equations, source descriptors.
    ``row_scale`` multiplies the rows of the weight matrix (the paper's unnormalised LAP)."""
    topo = problem.layout.topology
    check_weights(weights, topo, method)
    A = weight_matrix(topo, weights)
    if row_scale is not None:
        import scipy.sparse as sp

        A = (sp.diags(np.asarray(row_scale)[: A.shape[0]]) @ A).tocsr()
    A_u, A_f = problem.split_columns(A)
    delta = A @ np.asarray(problem.source_local())
    fixed_part = A_f @ problem.fixed_positions
    lls = DirichletLeastSquares(A_u, problem.handle_rows, problem.lam)
    return lls, delta, fixed_part


def _linear_result(x, method, converged, reason, hist, setup, compile_s, start):
    total = time.perf_counter() - start
    return SolveResult(
        vertices=x, method=method, converged=converged, reason=reason,
        iterations=max(len(hist["energy"]) - 1, 1), history=hist,
        timings={"setup": setup, "compile": compile_s, "solve": total - setup - compile_s, "total": total},
    )


def solve_lap(problem: GTTProblem, weights: str = "cotangent", scaling: str = "normalised") -> SolveResult:
    """GTT-LAP (24), (31)-(32): one factorisation, three coordinate solves.

    ``weights`` = ``"cotangent"`` or ``"uniform"`` (eq. 2), computed on the source.
    ``scaling``: ``"normalised"`` (default) uses rows with a unit diagonal (``L_w`` of
    :mod:`gttjax.descriptors.laplacian`); ``"paper"`` (cotangent weights only) the unnormalised
    cotangent Laplacian, each row times ``Σ_j ½(cot α_ij + cot β_ij)``, which weighs R(V)
    against λ g(V) by the square of that sum (about 12 on a regular grid).
    """
    if scaling not in ("normalised", "paper"):
        raise ArgumentError(f"scaling must be 'normalised' or 'paper', got {scaling!r}")
    if scaling == "paper" and weights != "cotangent":
        raise ArgumentError("scaling='paper' needs cotangent weights")
    start = time.perf_counter()
    with CompileTimer() as ct:
        rings = problem.layout.topology.rings
        w = call(_laplacian_weights_jit, problem.source_local(), rings, kind=weights)
        scale = None if scaling == "normalised" else call(_cotangent_row_sums_jit, problem.source_local(), rings)
        lls, delta, fixed_part = _linear_model(problem, w, "Laplacian", row_scale=scale)
    setup = time.perf_counter() - start - ct.seconds
    rhs = delta - fixed_part
    x = lls.solve(rhs, problem.handle_targets)
    R, G = lls.energy_terms(x, rhs, problem.handle_targets)
    hist = {"energy": [R + G], "reconstruction": [R], "constraint": [G]}
    ok = bool(np.isfinite(x).all() and np.isfinite(R + G))
    name = f"lap-{weights}" + ("-paper" if scaling == "paper" else "")
    return _linear_result(x, f"{name}/cholesky", ok, "exact" if ok else "non_finite", hist, setup,
                          ct.seconds, start)


def solve_ncc(problem: GTTProblem, *, reaim: bool = True, tol: float = 1e-4, max_iterations: int = 50,
              relaxation: float = 0.5, progress=None) -> SolveResult:
    """GTT-NCC (25), (33)-(34): solve, re-aim ``δ_i = (δ_N,i · n_i^S) n_i(V)``, repeat until (43).

    The normal matrix does not change between re-aimings, so it is factored once. With
    ``reaim=False`` it is the single linear solve of (33) (and of the inverse problem (9)).
    ``relaxation`` ω in (0, 1] blends each re-aimed ``δ`` with the previous one,
    ``δ ← (1 - ω) δ + ω δ_new`` (ω = 1 is (34) as printed). On rough textures the current
    normals jitter and the plain iteration (34) oscillates: with ω = 0.5 (default) it
    settled on 10 of the 12 rough real cases tried (8 with ω = 1), at equal or lower energy.
    The step test is made on ``step / ω``, the step the plain iteration would take.
    ``progress`` is called with a line per re-aiming.
    """
    if int(max_iterations) < 1:
        raise ValueError(f"max_iterations must be at least 1, got {max_iterations}")
    if not 0 < relaxation <= 1:
        raise ValueError(f"relaxation must lie in (0, 1], got {relaxation}")
    start = time.perf_counter()
    topo = problem.layout.topology
    with CompileTimer() as ct:
        src = problem.source_local()
        w = call(_ncc_weights_jit, src, topo.rings)
        lls, delta, fixed_part = _linear_model(problem, w, "NCC mean-value")
        n_src = np.asarray(call(_vertex_normals_jit, src, topo.rings))[: problem.n_unknown]
        setup = time.perf_counter() - start - ct.so_far()
        signed = np.sum(delta * n_src, axis=1, keepdims=True)
        hist = {"energy": [], "reconstruction": [], "constraint": [], "step": []}
        d, x_prev, E_prev = delta, None, None
        length = rms_radius(problem.source[problem.layout.unknown_ids])
        converged, reason = False, "max_iterations"
        for _ in range(max_iterations):
            rhs = d - fixed_part
            x = lls.solve(rhs, problem.handle_targets)
            R, G = lls.energy_terms(x, rhs, problem.handle_targets)
            E = R + G
            hist["energy"].append(E), hist["reconstruction"].append(R), hist["constraint"].append(G)
            if not reaim:
                converged, reason = True, "exact"
                break
            if x_prev is not None:
                # Step against the problem's size (RMS radius), not ||x||: translation-invariant.
                step = float(np.sqrt(np.mean(np.sum((x - x_prev) ** 2, axis=1)))) / length
                hist["step"].append(step)
                if step / relaxation < tol:
                    converged, reason = True, "step"
                    break
                if E > 0 and abs(E - E_prev) / E < tol:
                    converged, reason = True, "energy"
                    break
            if progress is not None:
                progress(f"NCC re-aiming {len(hist['energy'])}: J = {E:.6e}"
                         + (f", step {hist['step'][-1]:.2e}" if hist["step"] else ""))
            x_prev, E_prev = x, E
            normals = call(_vertex_normals_jit, problem.target_local(problem.layout.pad_unknowns(x)), topo.rings)
            d = (1 - relaxation) * d + relaxation * signed * np.asarray(normals)[: problem.n_unknown]
    if not converged:
        last = hist["step"][-1] if hist["step"] else float("nan")
        reason = (f"max_iterations: the re-aiming (34) did not settle in {max_iterations} iterations (last step "
                  f"{last:.2g} of the patch size); the current normals of a rough texture keep turning: use "
                  "method 'mve', a smaller relief, or a smaller relaxation")
    return _linear_result(x, "ncc/cholesky", converged, reason, hist, setup, ct.seconds, start)


@dataclass(frozen=True, eq=False)
class MVEModel:
    """The frozen MVE encoding of a problem's source and the factored preconditioner."""

    problem: GTTProblem
    system: mv.MVESystem
    lls: DirichletLeastSquares
    linearized_rhs: np.ndarray


def mve_model(problem: GTTProblem) -> MVEModel:
    """Encode the source (eq. 11-12), check it, and factor ``(I - W)ᵀ(I - W) + 2λ SᵀS``."""
    L = problem.layout
    topo = L.topology
    src = problem.source_local()
    w, b, normals, cosines = call(_mve_encoding_jit, src, topo.rings)
    check_mve_encoding(src, topo, w, b, normals, cosines)
    if problem.base_surface is not None:
        surface = problem.base_surface
        b = bent_mve_heights(b, topo.rings, src, problem.to_local(surface.points), problem.to_local(surface.normals))
    A = weight_matrix(topo, w)
    A_u, A_f = problem.split_columns(A)
    lls = DirichletLeastSquares(A_u, problem.handle_rows, problem.lam)
    # Handles by row where each unknown is a handle at most once (the pipeline's): the handle
    # term is elementwise and a solve's shapes depend on the texture alone, so a sweep over
    # rates, seeds or patches compiles once (with a handle bucket of its own, each new count
    # compiled the whole Gauss-Newton anew: 3-5 s apiece on a 24² texture).
    by_row = np.unique(problem.handle_rows).size == problem.handle_rows.size
    if by_row:
        rows = np.arange(L.n_rows)
        handle_mask = np.zeros(L.n_rows, dtype=bool)
        handle_mask[problem.handle_rows] = True
        targets = np.zeros((L.n_rows, 3))
        targets[problem.handle_rows] = problem.handle_targets
    else:
        rows, handle_mask = pad_to_bucket(problem.handle_rows)
        targets, _ = pad_to_bucket(problem.handle_targets)
    system = mv.MVESystem(
        rings=topo.rings,
        reverse_slot=device_array(L.reverse_slot),
        w=w,
        b=b,
        fixed=device_array(L.pad_fixed(problem.fixed_positions)),
        handle_rows=device_array(rows),
        handle_targets=device_array(targets),
        handle_mask=device_array(handle_mask),
        lam=device_array(problem.lam, dtype=np.float64),
        barrier=fold_barrier(problem),
        handles_by_row=by_row,
    )
    rhs = A @ np.asarray(src) - A_f @ problem.fixed_positions
    return MVEModel(problem, system, lls, rhs)


def fold_barrier(problem: GTTProblem) -> mv.FoldBarrier:
    """The padded :class:`~gttjax.solvers.mve_system.FoldBarrier` of ``problem.guard``
    (one that guards nothing when the problem has no guard: weight 0, every face unmasked,
    but the same shapes as a guarded one, so that the paper's solve and a guarded re-solve of
    the same texture run one compiled Gauss-Newton step)."""
    guard = problem.guard
    F, V = problem.faces, problem.source
    face_rows = problem.layout.face_bucket
    if guard is None:
        faces, mask = pad_to_bucket(problem.layout.to_local[F], bucket=face_rows)
        zeros = np.zeros(faces.shape[0], dtype=bool)
        return mv.FoldBarrier(device_array(faces), device_array(np.zeros(faces.shape)),
                              device_array(np.ones(faces.shape[0])), device_array(zeros), device_array(zeros),
                              device_array(0.0, dtype=np.float64), device_array(0.1, dtype=np.float64))
    normals = np.asarray(guard.normals, dtype=np.float64)
    up = np.asarray(guard.source_normal, dtype=np.float64)
    if normals.shape != F.shape or not np.isfinite(normals).all():
        raise ArgumentError(f"guard.normals must be a finite ({F.shape[0]}, 3) array, one per face")
    if up.shape != (3,) or not np.isfinite(up).all() or not np.linalg.norm(up) > 0:
        raise ArgumentError("guard.source_normal must be a finite non-zero 3-vector")
    threshold = real("guard.threshold", guard.threshold, low=0.0, high=1.0, low_open=True)
    weight = real("guard.weight", guard.weight, low=0.0)
    lengths = np.linalg.norm(normals, axis=1, keepdims=True)
    if not (lengths > 0).all():
        raise ArgumentError("guard.normals has zero rows")
    normals = normals / lengths
    projected, guarded = source_projected_areas(problem, up)
    if guard.areas is not None:
        areas = np.asarray(guard.areas, dtype=np.float64)
        if areas.shape != (F.shape[0],) or not np.isfinite(areas).all():
            raise ArgumentError(f"guard.areas must be a finite ({F.shape[0]},) array, one per face")
        guarded, projected = areas > 0, areas
    edge = float(np.mean(np.linalg.norm(V[F] - V[np.roll(F, 1, axis=1)], axis=2)))
    faces, mask = pad_to_bucket(problem.layout.to_local[F], bucket=face_rows)
    mask &= np.concatenate([guarded, np.zeros(mask.size - guarded.size, dtype=bool)])
    soft = np.zeros(F.shape[0], dtype=bool) if guard.soft is None else np.asarray(guard.soft, dtype=bool)
    if soft.shape != (F.shape[0],):
        raise ArgumentError(f"guard.soft must be a ({F.shape[0]},) bool array, one per face")
    soft, _ = pad_to_bucket(soft, bucket=face_rows)
    inv_area, _ = pad_to_bucket(np.where(guarded, 1.0 / np.where(guarded, projected, 1.0), 0.0), bucket=face_rows)
    normals, _ = pad_to_bucket(normals, bucket=face_rows)
    return mv.FoldBarrier(device_array(faces), device_array(normals), device_array(inv_area), device_array(mask),
                          device_array(soft), device_array(weight * edge, dtype=np.float64),
                          device_array(threshold, dtype=np.float64))


def source_projected_areas(problem: GTTProblem, up) -> tuple[np.ndarray, np.ndarray]:
    """Twice each source face's area projected on the direction ``up`` (the fold guard's default
    reference areas), and which faces are guarded: those not overhanging in the source
    (projected area at least 1% of the area)."""
    F, V = problem.faces, problem.source
    up = np.asarray(up, dtype=np.float64)
    cross = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    projected = cross @ (up / np.linalg.norm(up))
    return projected, projected > 1e-2 * np.linalg.norm(cross, axis=1)


def fold_measures(problem: GTTProblem, x_unknown, barrier: mv.FoldBarrier) -> np.ndarray:
    """``d_f`` (:func:`~gttjax.solvers.mve_system.fold_measure`) of every source face at unknowns
    ``x`` (the fixed vertices at their targets), against ``barrier``."""
    X = problem.target_local(problem.layout.pad_unknowns(x_unknown))
    return np.asarray(call(mv.fold_measure_jit, X, barrier))[: problem.faces.shape[0]]


def folded_faces(problem: GTTProblem, x_unknown, soft: bool = False) -> np.ndarray:
    """Source faces that are folded at unknowns ``x`` against ``problem.guard``'s normals: the
    faces the barrier guards whose projected area is ``<= 0`` (with ``soft``, the softly
    guarded ones too)."""
    barrier = fold_barrier(problem)
    m = problem.faces.shape[0]
    d = fold_measures(problem, x_unknown, barrier)
    guarded = np.asarray(barrier.mask)[:m] & (soft | ~np.asarray(barrier.soft)[:m])
    return np.flatnonzero(guarded & (d <= 0))


def branch_points(problem: GTTProblem, x_unknown) -> np.ndarray:
    """Unknown vertices (mesh ids) at unknowns ``x`` around which the surface covers the base
    twice or more: their one ring, projected along the mean of its faces' guard normals, winds
    round them two or more times (the corner angles there sum to 4π or more).

    The fold barrier keeps every guarded face's orientation, not the surface one-to-one over
    the base: a ring of faces all the right way up can still wind twice round its vertex, and
    the faces on its two sheets then cross. With every face of a ring held by the barrier
    itself that cannot arise (the winding is an integer and changes only when a face of the
    ring turns edge-on), but a face on the guard's finite penalty (``guard.soft``) can pass
    through edge-on and leave one (bricks at 192² on the bunny's back,
    ``benchmarks/texture_resolution.py``: its crossing pairs, which four relief cuts left, lay
    round two such vertices). Only vertices whose faces are all guarded count."""
    barrier = fold_barrier(problem)
    m = problem.faces.shape[0]
    F = problem.faces
    n_vertices = problem.source.shape[0]
    X = problem.full_vertices(x_unknown)
    normals = np.asarray(barrier.normals)[:m]
    guarded = np.asarray(barrier.mask)[:m]
    up = np.zeros((n_vertices, 3))
    for k in range(3):
        np.add.at(up, F[:, k], normals)
    up /= np.maximum(np.linalg.norm(up, axis=1, keepdims=True), np.finfo(np.float64).tiny)
    angles = np.zeros(n_vertices)
    for k in range(3):
        o, a, b = F[:, k], F[:, (k + 1) % 3], F[:, (k + 2) % 3]
        n = up[o]
        u, w = X[a] - X[o], X[b] - X[o]
        u = u - np.einsum("ij,ij->i", u, n)[:, None] * n
        w = w - np.einsum("ij,ij->i", w, n)[:, None] * n
        angles += np.bincount(o, np.arctan2(np.einsum("ij,ij->i", np.cross(u, w), n), np.einsum("ij,ij->i", u, w)),
                              minlength=n_vertices)
    all_guarded = np.ones(n_vertices, dtype=bool)
    all_guarded[F[~guarded].ravel()] = False
    unknown = np.zeros(n_vertices, dtype=bool)
    unknown[problem.layout.unknown_ids] = True
    return np.flatnonzero(unknown & all_guarded & (angles > 3 * np.pi))


def initial_guess(model: MVEModel, init) -> np.ndarray:
    """Unknown positions ``(n, 3)`` to start Gauss-Newton from.

    ``"linearized"``: the LAP-type solve ``min ||(I - W)x - (I - W)V_S||² + 2λ||Sx - t||²`` with
    the MVE weights ``W`` (reuses the preconditioner's factor: nearly free);
    ``"source"``: ``V_S`` where it is; ``"ncc"``: the GTT-NCC solution; ``"minimal"``: the
    cotangent-Laplacian minimal-surface fit to the boundary and handles; or an array.
    """
    problem = model.problem
    if isinstance(init, str):
        if init == "linearized":
            return model.lls.solve(model.linearized_rhs, problem.handle_targets)
        if init == "source":
            return problem.source[problem.layout.unknown_ids]
        if init == "ncc":
            return solve_ncc(problem).vertices
        if init == "minimal":
            return _minimal_surface(problem)
        raise ValueError(f"unknown initial guess {init!r}; use one of {INITIAL_GUESSES} or an array")
    x0 = np.asarray(init, dtype=np.float64)
    if x0.shape != (problem.n_unknown, 3) or not np.isfinite(x0).all():
        raise ValueError(f"an initial guess must be a finite ({problem.n_unknown}, 3) array")
    _check_scale("the initial guess", x0, problem.source, problem.fixed_positions)
    return x0


def _minimal_surface(problem: GTTProblem) -> np.ndarray:
    topo = problem.layout.topology
    w = call(_laplacian_weights_jit, problem.source_local(), topo.rings, kind="cotangent")
    A_u, A_f = problem.split_columns(weight_matrix(topo, w))
    lls = DirichletLeastSquares(A_u, problem.handle_rows, problem.lam)
    return lls.solve(-(A_f @ problem.fixed_positions), problem.handle_targets)


def solve_mve(
    problem: GTTProblem,
    *,
    init="linearized",
    solver: str = "gn",
    jacobian: str = "full",
    assembly: str = "analytic",
    tol: float = 1e-4,
    max_iterations: int = 50,
    progress=None,
    crawl: tuple[int, float] | None = None,
) -> SolveResult:
    """GTT-MVE (26)/(36) by Gauss-Newton.

    Parameters
    ----------
    problem : GTTProblem
    init : str or (n, 3) array
        Initial guess, see :func:`initial_guess`.
    solver : str
        ``"gn"`` (the library's Gauss-Newton: optimistix parts, inexact preconditioned CG
        steps), ``"gn-direct"`` (the same with exact sparse-Cholesky steps: the reference) or
        ``"optimistix-lm"`` (``optimistix.LevenbergMarquardt`` on the same CG), see
        :mod:`gttjax.solvers.gauss_newton`.
    jacobian : str
        ``"full"`` (the exact Jacobian, with the normals' derivative), ``"frozen"``
        (Prop. 6.1) or ``"block-diagonal"`` (§6.3).
    assembly : str
        ``"analytic"`` (closed forms) or ``"autodiff"`` (vmapped ``jacrev`` of the ring kernel).
    tol : float
        Tolerance of the stopping rule (43) (the paper uses 1e-4).
    progress : callable, optional
        Called with a one-line message after each Gauss-Newton iteration.
    crawl : (int, float), optional
        ``(moves, alpha)``: stop unconverged (reason ``"crawling"``) after ``moves`` moves in
        a row whose steps the line search cut to ``alpha`` or less.
    """
    if crawl is not None:
        moves, alpha = crawl
        if int(moves) < 1 or not 0 < float(alpha) < 1:
            raise ArgumentError(f"crawl must be (moves >= 1, 0 < alpha < 1), got {crawl!r}")
        crawl = (int(moves), float(alpha))
    start = time.perf_counter()
    with CompileTimer() as ct:
        model = mve_model(problem)
        x0 = problem.layout.pad_unknowns(initial_guess(model, init))
        if problem.guard is not None:
            folded = folded_faces(problem, x0[: problem.n_unknown])
            if folded.size:
                raise ArgumentError(f"the initial guess folds {folded.size} of the faces the fold guard keeps "
                                    f"unfolded (e.g. faces {folded[:5].tolist()}): the barrier needs an unfolded "
                                    "start; pass another init or drop the guard")
    setup = time.perf_counter() - start - ct.seconds
    if solver not in MVE_SOLVERS:
        raise ValueError(f"unknown MVE solver {solver!r}; use one of {MVE_SOLVERS}")
    result = gauss_newton.solve(model, x0, solver=solver, jacobian=jacobian, assembly=assembly, tol=tol,
                                max_iterations=max_iterations, setup_seconds=setup, progress=progress,
                                crawl=crawl)
    result.timings["compile"] += ct.seconds
    result.timings["total"] = time.perf_counter() - start
    return result


def _decode_problem(V_source, F_source, fixed_ids, fixed_positions):
    return build_problem(V_source, F_source, fixed_ids, fixed_positions, lam=0.0)


def decode_lap(V_source, F_source, fixed_ids, fixed_positions=None, weights="cotangent") -> SolveResult:
    """Inverse problem (5): recover the interior from LAP coordinates, boundary fixed."""
    return solve_lap(_decode_problem(V_source, F_source, fixed_ids, fixed_positions), weights)


def decode_ncc(V_source, F_source, fixed_ids, fixed_positions=None) -> SolveResult:
    """Inverse problem (9): recover the interior from NCC coordinates (one solve, no re-aiming)."""
    return solve_ncc(_decode_problem(V_source, F_source, fixed_ids, fixed_positions), reaim=False)


def decode_mve(V_source, F_source, fixed_ids, fixed_positions=None, *, init="minimal", tol=1e-10, **kw) -> SolveResult:
    """Inverse problem (15): recover the interior from the MVE encoding by Gauss-Newton."""
    problem = _decode_problem(V_source, F_source, fixed_ids, fixed_positions)
    return solve_mve(problem, init=init, tol=tol, **kw)
