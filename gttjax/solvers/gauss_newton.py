"""Gauss-Newton for the GTT-MVE energy (§6.3): (GN) steps, Armijo backtracking, rule (43).

Each step solves ``(JᵀJ + 2λ SᵀS) p = -∇J`` (the paper's (GN)) with one of two step solvers:

* :class:`PreconditionedCG` (default): matrix-free conjugate gradients on the block-sparse
  operator, preconditioned by a fixed sparse Cholesky factor of
  ``(I - W)ᵀ(I - W) + 2λ SᵀS`` (``W`` the MVE weights of the source), which is the
  Gauss-Newton matrix of a flat texture; factored once and reused by every step. The CG
  tolerance follows an inexact-Newton forcing sequence ``η_k = min(η_max, sqrt(||g_k||/||g_0||))``
  so that early steps are cheap and late steps accurate.
* :class:`DirectStep`: assemble ``JᵀJ + 2λ SᵀS`` as a sparse matrix and factor it every
  step (CHOLMOD): the exact reference the iterative path is measured against.

Armijo (42) is used in its standard form ``J(x + αp) ≤ J(x) + β α ∇J·p`` (the paper's
printed inequality has its sign flipped: read literally it accepts any step), with
``β = 1e-4`` and halving of ``α``. The stopping rule (43) stops when
``||x_k - x_{k-1}|| / ||x_k|| < tol`` or ``|J_k - J_{k-1}| / J_k < tol``; we also stop when
``J`` is exactly zero.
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


def gauss_newton_matrix(J, cdiag, n_unknown: int) -> sp.csc_matrix:
    """``JᵀJ + 2λ SᵀS`` as a sparse ``3n x 3n`` matrix (coordinate-major unknowns)."""
    Js = J.to_scipy(n_unknown)
    d = np.tile(np.asarray(cdiag)[:n_unknown], 3)
    return (Js.T @ Js + sp.diags(d)).tocsc()


@dataclass
class PreconditionedCG:
    """CG on the normal equations with a fixed scalar preconditioner ``M⁻¹ ⊗ I₃``.

    ``precondition`` maps an ``(n, 3)`` array to ``M⁻¹`` applied column-wise; rows past ``n``
    (padding) pass through unchanged.
    """

    precondition: object
    n_unknown: int
    eta_max: float = 0.1
    eta_min: float = 1e-10
    max_iterations: int = 200

    def __post_init__(self):
        self._g0 = None

    def tolerance(self, gnorm: float) -> float:
        if self._g0 is None:
            self._g0 = gnorm
        return float(np.clip(np.sqrt(gnorm / self._g0), self.eta_min, self.eta_max))

    def _apply_preconditioner(self, r):
        z = r.copy()
        z[: self.n_unknown] = self.precondition(r[: self.n_unknown])
        return z

    def fallback(self, g) -> np.ndarray:
        """``-M⁻¹ g``: a descent direction whatever the Jacobian model."""
        return -self._apply_preconditioner(np.asarray(g))

    def __call__(self, J, Jt, cdiag, g) -> tuple[np.ndarray, int]:
        b = -np.asarray(g)
        bnorm = _norm(b)
        if bnorm == 0:
            return np.zeros_like(b), 0
        tol = self.tolerance(bnorm) * bnorm
        x = np.zeros_like(b)
        r = b.copy()
        z = self._apply_preconditioner(r)
        p = z.copy()
        rz = _dot(r, z)
        for it in range(1, self.max_iterations + 1):
            Ap = np.asarray(call(mv.normal_matvec_jit, J, Jt, cdiag, jnp.asarray(p)))
            alpha = rz / _dot(p, Ap)
            x += alpha * p
            r -= alpha * Ap
            if _norm(r) <= tol:
                return x, it
            z = self._apply_preconditioner(r)
            rz_new = _dot(r, z)
            p = z + (rz_new / rz) * p
            rz = rz_new
        return x, self.max_iterations


@dataclass
class DirectStep:
    """Exact (GN) step by a sparse Cholesky factorisation of ``JᵀJ + 2λ SᵀS`` each step."""

    n_unknown: int

    def fallback(self, g) -> np.ndarray:
        return -np.asarray(g)

    def __call__(self, J, Jt, cdiag, g) -> tuple[np.ndarray, int]:
        n = self.n_unknown
        rhs = -np.asarray(g)[:n].T.ravel()
        step = SparseCholesky(gauss_newton_matrix(J, cdiag, n)).solve(rhs).reshape(3, n).T
        out = np.zeros_like(np.asarray(g))
        out[:n] = step
        return out, 0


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
    hist = {"energy": [], "reconstruction": [], "constraint": [], "step": [], "alpha": [], "cg_iterations": []}
    with CompileTimer() as ct:
        cdiag = call(mv.constraint_diagonal_jit, x, system)
        R, G = (float(v) for v in call(mv.energy_terms_jit, x, system))
        E = R + G
        hist["energy"].append(E), hist["reconstruction"].append(R), hist["constraint"].append(G)
        converged, reason, it = False, "max_iterations", 0
        if E == 0.0:
            converged, reason = True, "exact"
        for it in range(1, max_iterations + 1):
            if converged:
                it -= 1
                break
            J, Jt, g, _, _ = call(mv.linearize_jit, x, system, jacobian=jacobian, assembly=assembly)
            p, cg_its = step_solver(J, Jt, cdiag, g)
            g_np = np.asarray(g)
            slope = _dot(g_np, p)
            if not slope < 0:
                # An approximate Jacobian model can point uphill; fall back to the
                # preconditioned gradient, which descends for any SPD preconditioner.
                p = step_solver.fallback(g_np)
                slope = _dot(g_np, p)
                hist["fallbacks"] = hist.get("fallbacks", 0) + 1
                if not slope < 0:
                    reason = "stationary"
                    converged = True
                    break
            p = jnp.asarray(p)
            alpha = 1.0
            for _ in range(max_backtracks):
                R_new, G_new = (float(v) for v in call(mv.axpy_energy_jit, x, p, jnp.asarray(alpha), system))
                if R_new + G_new <= E + armijo * alpha * slope:
                    break
                alpha *= 0.5
            else:
                reason = "line_search"
                break
            x_new = x + alpha * p
            E_new = R_new + G_new
            x_np = np.asarray(x_new)
            rel_step = alpha * _norm(np.asarray(p)) / _norm(x_np)
            rel_energy = abs(E - E_new) / E_new if E_new > 0 else 0.0
            x, E = x_new, E_new
            for key, val in (("energy", E), ("reconstruction", R_new), ("constraint", G_new),
                             ("step", rel_step), ("alpha", alpha), ("cg_iterations", cg_its)):
                hist[key].append(val)
            if progress is not None:
                progress(f"Gauss-Newton {it}: J = {E:.6e}, step {rel_step:.2e}, CG {cg_its}, alpha {alpha:g}")
            if E == 0.0:
                converged, reason = True, "exact"
            elif rel_step < tol:
                converged, reason = True, "step"
            elif rel_energy < tol:
                converged, reason = True, "energy"
            if converged:
                break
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
