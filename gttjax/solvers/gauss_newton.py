"""Gauss-Newton for the GTT-MVE energy (§6.3): (GN) steps, Armijo backtracking, rule (43).

Each step solves ``(JᵀJ + 2λ SᵀS) p = -∇J`` (the paper's (GN)) with one of two step solvers:

* :class:`PreconditionedCG` (default): matrix-free conjugate gradients on the block-sparse
  operator, preconditioned by a fixed sparse Cholesky factor of
  ``(I - W)ᵀ(I - W) + 2λ SᵀS`` (``W`` the MVE weights of the source), which is the
  Gauss-Newton matrix of a flat texture; factored once and reused by every step. The CG
  tolerance follows an inexact-Newton forcing sequence ``η_k = min(η_max, sqrt(||g_k||/||g_0||))``
  so that early steps are cheap and late steps accurate.
* :class:`DirectStep`: assemble ``JᵀJ + 2λ SᵀS`` as a sparse matrix and factor it every
  step (sparse Cholesky): the exact reference the iterative path is measured against.

Armijo (42) is used in its standard form ``J(x + αp) ≤ J(x) + β α ∇J·p`` (the paper's
printed inequality has its sign flipped: read literally it accepts any step), with
``β = 1e-4`` and halving of ``α``.

Stopping. Rule (43) as printed, ``||x_k - x_{k-1}|| / ||x_k|| < tol``, depends on where the
mesh sits in space (moving it by 100 units stops it early). Here the step is measured
against the size of the problem, ``ℓ`` = the RMS distance of the initial unknowns from
their centroid, so a rigid motion never changes the result: the solver stops when

* the RMS Gauss-Newton step ``||p|| / sqrt(n) < tol · ℓ`` ("step"; the full step, not the
  accepted ``α p``, which the line search may have cut short far from a minimiser) — and,
  while the fold barrier is active, the energy fell by less than ``sqrt(tol)`` relative in
  that step — or
* the relative energy decrease ``|J_k - J_{k-1}| / J_k < tol`` ("energy"), or
* the gradient ``||∇J|| < tol² · ||∇J_0||`` ("gradient"), or ``J = 0`` ("exact"),

but the first two only count after a step whose linear solve was accurate (CG reached a
forcing term of at most ``accurate_eta``): a short step from a truncated inner solve says
nothing about the minimiser. When one of them is met after an inexact step, the next steps
are solved accurately and the test is made again. A non-finite energy is a failure
("non_finite"), never a convergence.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp

from . import mve_system as mv
from ._compile import CompileTimer, call
from .cholesky import SparseCholesky
from .result import SolveResult


def _dot(a, b) -> float:
    """``Σ a_ij b_ij`` without BLAS: OpenBLAS's threads spin against XLA's on small vectors."""
    return float(np.einsum("ij,ij->", a, b))


def _norm(a) -> float:
    return float(np.sqrt(_dot(a, a)))


def rms_radius(X) -> float:
    """RMS distance of points from their centroid: a length scale of a problem that a rigid
    motion does not change (1 for an empty or degenerate set, so it can divide)."""
    X = np.asarray(X, dtype=np.float64)
    if X.shape[0] == 0:
        return 1.0
    r = float(np.sqrt(np.mean(np.sum((X - X.mean(axis=0)) ** 2, axis=1))))
    return r if r > 0 else 1.0


def coupled_solve(factor, R, n_unknown: int) -> np.ndarray:
    """``M⁻¹`` applied to the first ``n_unknown`` rows of ``R`` (``(rows, 3)``) for a factor of a
    ``3n x 3n`` matrix in :func:`gauss_newton_matrix`'s coordinate-major layout."""
    n = n_unknown
    return factor.solve(np.asarray(R)[:n].T.ravel()).reshape(3, n).T


def gauss_newton_matrix(lin: mv.Linearization, n_unknown: int) -> sp.csc_matrix:
    """``JᵀJ + J_qᵀJ_q + 2λ SᵀS`` as a sparse ``3n x 3n`` matrix (coordinate-major unknowns)."""
    Js = lin.J.to_scipy(n_unknown)
    Jq = lin.Jq.to_scipy(n_unknown)
    d = np.tile(np.asarray(lin.cdiag)[:n_unknown], 3)
    return (Js.T @ Js + Jq.T @ Jq + sp.diags(d)).tocsc()


@dataclass
class PreconditionedCG:
    """CG on the normal equations, preconditioned by a sparse factor, refreshed when it is poor.

    The preconditioner starts as the fixed scalar factor ``M⁻¹ ⊗ I₃`` (``precondition`` maps an
    ``(n, 3)`` array to ``M⁻¹`` applied column-wise; padding rows pass through). It is
    excellent for smooth textures and poor for rough ones, whose Gauss-Newton matrix is far
    from a flat texture's: when a step needs more than ``refresh_after`` CG iterations, the
    next step factors the Gauss-Newton matrix ``JᵀJ + 2λSᵀS`` at the current iterate (3n x 3n,
    coordinates coupled) and uses that factor from then on — the first step after a refresh is
    exact, later ones need few iterations while ``J`` changes little, and a step that again
    needs many refreshes it again.

    The relative tolerance of each solve is the forcing term
    ``η_k = min(η_max, sqrt(||g_k|| / ||g_0||))``. Once :attr:`accurate` is set (the
    Gauss-Newton driver sets it to confirm a stop) steps are solved to ``accurate_rtol``: CG
    with the current factor (at most ``2 * refresh_after`` iterations), or, if CG cannot get
    there, an exact solve with a fresh factor of the Gauss-Newton matrix.
    """

    precondition: object
    n_unknown: int
    eta_max: float = 0.1
    eta_min: float = 1e-10
    max_iterations: int = 200
    accurate: bool = False
    refresh_after: int = 30
    accurate_rtol: float = 1e-8
    backend: str | None = "auto"

    def __post_init__(self):
        self._g0 = None
        self._gn = None  # factor of the Gauss-Newton matrix at some iterate, once refreshed
        self._refresh = False
        self.refreshes = 0

    def tolerance(self, gnorm: float) -> float:
        if self._g0 is None:
            self._g0 = gnorm
        return float(np.clip(np.sqrt(gnorm / self._g0), self.eta_min, self.eta_max))

    def _apply_preconditioner(self, r):
        z = r.copy()
        n = self.n_unknown
        if self._gn is not None:
            z[:n] = coupled_solve(self._gn, r, n)
        else:
            z[:n] = self.precondition(r[:n])
        return z

    def fallback(self, g) -> np.ndarray:
        """``-M⁻¹ g``: a descent direction whatever the Jacobian model."""
        return -self._apply_preconditioner(np.asarray(g))

    def _exact(self, lin, g):
        """Factor the Gauss-Newton matrix here, keep the factor, and solve exactly with it."""
        self._gn = SparseCholesky(gauss_newton_matrix(lin, self.n_unknown), backend=self.backend)
        self._refresh = False
        self.refreshes += 1
        return -self._apply_preconditioner(np.asarray(g)), 0, 0.0

    def __call__(self, lin: mv.Linearization, g) -> tuple[np.ndarray, int, float]:
        """The step, the CG iterations, and the relative residual reached (inf if CG broke down)."""
        b = -np.asarray(g)
        bnorm = _norm(b)
        if bnorm == 0:
            return np.zeros_like(b), 0, 0.0
        if self._refresh:
            return self._exact(lin, g)
        eta = self.accurate_rtol if self.accurate else self.tolerance(bnorm)
        # An accurate (confirming) step tries CG first — on smooth textures the flat factor
        # gets there in a few dozen iterations, far cheaper than factoring the 3n x 3n matrix
        # (SuperLU: 7 s at 23k unknowns) — and factors only if CG cannot.
        cap = 2 * self.refresh_after if self.accurate else self.max_iterations
        x, its, rel = self._cg(lin, b, bnorm, eta * bnorm, cap)
        if its > self.refresh_after:
            self._refresh = True
        if self.accurate and not rel <= self.accurate_rtol:
            return self._exact(lin, g)
        return x, its, rel

    def _cg(self, lin, b, bnorm, tol, max_iterations):
        x = np.zeros_like(b)
        r = b.copy()
        z = self._apply_preconditioner(r)
        p = z.copy()
        rz = _dot(r, z)
        rnorm = bnorm
        for it in range(1, max_iterations + 1):
            Ap = np.asarray(call(mv.normal_matvec_jit, lin, jnp.asarray(p)))
            pAp = _dot(p, Ap)
            if not pAp > 0:  # breakdown: the model is not positive definite along p
                return x, it, float("inf")
            alpha = rz / pAp
            x += alpha * p
            r -= alpha * Ap
            rnorm = _norm(r)
            if rnorm <= tol:
                return x, it, rnorm / bnorm
            z = self._apply_preconditioner(r)
            rz_new = _dot(r, z)
            p = z + (rz_new / rz) * p
            rz = rz_new
        return x, max_iterations, rnorm / bnorm


@dataclass
class DirectStep:
    """Exact (GN) step by a sparse Cholesky factorisation of ``JᵀJ + 2λ SᵀS`` each step."""

    n_unknown: int
    accurate: bool = True

    def fallback(self, g) -> np.ndarray:
        return -np.asarray(g)

    def __call__(self, lin: mv.Linearization, g) -> tuple[np.ndarray, int, float]:
        n = self.n_unknown
        out = np.zeros_like(np.asarray(g))
        out[:n] = -coupled_solve(SparseCholesky(gauss_newton_matrix(lin, n)), g, n)
        return out, 0, 0.0


def gauss_newton(
    system: mv.MVESystem,
    x0,
    step_solver,
    *,
    jacobian: str = "full",
    assembly: str = "analytic",
    tol: float = 1e-4,
    max_iterations: int = 50,
    armijo: float = 1e-4,
    max_backtracks: int = 30,
    accurate_eta: float = 1e-6,
    n_unknown: int | None = None,
    method: str = "mve/gauss-newton",
    setup_seconds: float = 0.0,
    progress=None,
) -> SolveResult:
    """Minimise the MVE energy from ``x0`` (padded unknowns) with Gauss-Newton.

    Returns a :class:`SolveResult` whose ``vertices`` are the first ``n_unknown`` rows.
    """
    start = time.perf_counter()
    n_unknown = x0.shape[0] if n_unknown is None else n_unknown
    x = jnp.asarray(x0)
    length = rms_radius(np.asarray(x0)[:n_unknown])
    hist = {"energy": [], "reconstruction": [], "constraint": [], "barrier": [], "step": [], "alpha": [],
            "cg_iterations": [], "gradient": []}
    with CompileTimer() as ct:
        R, G, B = (float(v) for v in call(mv.energy_terms_jit, x, system))
        E = R + G + B
        hist["energy"].append(E), hist["reconstruction"].append(R), hist["constraint"].append(G)
        hist["barrier"].append(B)
        converged, reason, it = False, "max_iterations", 0
        g0 = None
        if not np.isfinite(E):
            reason = "non_finite"
            max_iterations = 0
        elif E == 0.0:
            converged, reason = True, "exact"
        for it in range(1, max_iterations + 1):
            if converged:
                break
            lin, g, _ = call(mv.linearize_jit, x, system, jacobian=jacobian, assembly=assembly)
            g_np = np.asarray(g)
            gnorm = _norm(g_np)
            hist["gradient"].append(gnorm)
            g0 = gnorm if g0 is None else g0
            if not np.isfinite(gnorm):
                reason = "non_finite"
                break
            if gnorm <= tol * tol * g0:
                converged, reason = True, "gradient"
                break
            p, cg_its, cg_residual = step_solver(lin, g)
            slope = _dot(g_np, p)
            if not slope < 0:
                # An approximate Jacobian model can point uphill; fall back to the
                # preconditioned gradient, which descends for any SPD preconditioner.
                p = step_solver.fallback(g_np)
                slope = _dot(g_np, p)
                cg_residual = float("inf")
                hist["fallbacks"] = hist.get("fallbacks", 0) + 1
                if not slope < 0:
                    reason = "stationary"
                    converged = True
                    break
            p = jnp.asarray(p)
            alpha = 1.0
            for _ in range(max_backtracks):
                # (The energy's own compiled function at the trial point: one program fewer
                # to compile per size bucket than a fused x + αp.)
                x_new = x + alpha * p
                R_new, G_new, B_new = (float(v) for v in call(mv.energy_terms_jit, x_new, system))
                # A step that folds a guarded face has B = inf and is never accepted.
                if R_new + G_new + B_new <= E + armijo * alpha * slope:
                    break
                alpha *= 0.5
            else:
                reason = "line_search"
                break
            E_new = R_new + G_new + B_new
            if not np.isfinite(E_new):
                reason = "non_finite"
                break
            # The step test reads the full (GN) step, not the accepted α p: a step cut short by
            # the line search (a barrier in the way, a poor model) says nothing about the minimiser.
            rel_step = _norm(np.asarray(p)[:n_unknown]) / np.sqrt(max(n_unknown, 1)) / length
            rel_energy = abs(E - E_new) / E_new if E_new > 0 else 0.0
            x, E = x_new, E_new
            for key, val in (("energy", E), ("reconstruction", R_new), ("constraint", G_new), ("barrier", B_new),
                             ("step", rel_step), ("alpha", alpha), ("cg_iterations", cg_its)):
                hist[key].append(val)
            if progress is not None:
                progress(f"Gauss-Newton {it}: J = {E:.6e}, step {rel_step:.2e}, CG {cg_its}, alpha {alpha:g}")
            accurate = cg_residual <= accurate_eta
            if E == 0.0:
                converged, reason = True, "exact"
            elif (rel_step < tol and (B_new == 0 or rel_energy < np.sqrt(tol))) or rel_energy < tol:
                # (With the fold barrier active, a short step while the energy still falls fast is
                # not a minimiser: Gauss-Newton on a barrier term takes short steps that each cut
                # the energy a lot.)
                if accurate:
                    converged, reason = True, "step" if rel_step < tol else "energy"
                else:
                    # Confirm with accurately solved steps before stopping.
                    step_solver.accurate = True
            if converged:
                break
    hist["preconditioner_refreshes"] = int(getattr(step_solver, "refreshes", 0))
    elapsed = time.perf_counter() - start
    return SolveResult(
        vertices=np.asarray(x)[:n_unknown],
        method=method,
        converged=converged,
        reason=reason,
        iterations=len(hist["step"]),
        history=hist,
        timings={"setup": setup_seconds, "compile": ct.seconds, "solve": elapsed - ct.seconds,
                 "total": setup_seconds + elapsed},
    )
