"""Sparse linear least squares with Dirichlet data and soft handles (GTT-LAP, GTT-NCC).

Minimises ``J(x) = ½ ||A_u x + A_f X_f - δ||² + λ Σ_h ||x_h - t_h||²`` over the unknowns
``x`` (eq. 31-33 with the Dirichlet columns moved to the right-hand side), through the
normal equations ``(A_uᵀ A_u + 2λ SᵀS) x = A_uᵀ (δ - A_f X_f) + 2λ Sᵀ t``. The matrix is
factored once (:mod:`gttjax.solvers.cholesky`) and serves all three coordinates, every NCC re-aiming (34), and the
MVE Gauss-Newton preconditioner (the same matrix with MVE weights).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .cholesky import SparseCholesky


def handle_counts(handle_rows, n_unknown: int) -> np.ndarray:
    """``diag(SᵀS)``: how often each unknown is a handle."""
    return np.bincount(np.asarray(handle_rows, dtype=np.int64), minlength=n_unknown).astype(np.float64)


class DirichletLeastSquares:
    """Factored normal equations of ``min ½||A_u x - rhs||² + λ||S x - t||²``.

    Parameters
    ----------
    A_unknown : (k, n) sparse
        Residual rows restricted to the unknown columns.
    handle_rows : (m,) int
        Unknown index of each handle (a row of the selection matrix ``S``).
    lam : float
        λ ≥ 0; the handle term is ``λ Σ ||x_h - t_h||²`` (so ``sqrt(2λ)`` rows in the
        stacked residual ``½||[A_u x - rhs; sqrt(2λ)(S x - t)]||²``).
    """

    def __init__(self, A_unknown: sp.spmatrix, handle_rows, lam: float):
        self.A = sp.csr_matrix(A_unknown)
        self.n = self.A.shape[1]
        self.lam = float(lam)
        self.handle_rows = np.asarray(handle_rows, dtype=np.int64)
        self.constraint_diag = 2.0 * self.lam * handle_counts(self.handle_rows, self.n)
        self.normal_matrix = (self.A.T @ self.A + sp.diags(self.constraint_diag)).tocsc()
        self.factor = SparseCholesky(self.normal_matrix)

    def solve(self, rhs, targets) -> np.ndarray:
        """The minimiser ``x`` of shape ``(n, 3)`` for residual right-hand side ``rhs``."""
        b = self.A.T @ np.asarray(rhs)
        if self.handle_rows.size:
            np.add.at(b, self.handle_rows, 2.0 * self.lam * np.asarray(targets))
        return self.factor.solve(b)

    def energy_terms(self, x, rhs, targets) -> tuple[float, float]:
        """``(R, λ g)``: ``½||A_u x - rhs||²`` and ``λ Σ ||x_h - t_h||²``."""
        R = 0.5 * float(np.sum((self.A @ x - rhs) ** 2))
        G = self.lam * float(np.sum((x[self.handle_rows] - targets) ** 2)) if self.handle_rows.size else 0.0
        return R, G
