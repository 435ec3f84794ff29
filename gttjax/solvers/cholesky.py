"""Sparse Cholesky factorisation (CHOLMOD, supernodal, from cvxopt's wheels).

Preprocessing-side helper: factor a SciPy SPD matrix once, then solve many right-hand
sides. cvxopt bundles SuiteSparse with OpenBLAS; on 2 cores it factors the 2-ring normal
matrix of a 300x300 grid (90k unknowns) in about 0.6 s.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..errors import GTTError


class SparseCholesky:
    """``A = P Lᵀ L Pᵀ`` of a symmetric positive definite SciPy matrix."""

    def __init__(self, A: sp.spmatrix):
        from cvxopt import cholmod, spmatrix

        A = sp.coo_matrix(A)
        if A.shape[0] != A.shape[1]:
            raise ValueError(f"Cholesky needs a square matrix, got {A.shape}")
        self.n = A.shape[0]
        lower = A.row >= A.col
        self._cholmod = cholmod
        self._A = spmatrix(A.data[lower], A.row[lower].astype(int), A.col[lower].astype(int), A.shape)
        opts = cholmod.options
        saved = dict(opts)
        opts["supernodal"] = 2
        try:
            self._factor = cholmod.symbolic(self._A, uplo="L")
            cholmod.numeric(self._A, self._factor)
        except ArithmeticError as exc:
            raise GTTError(f"sparse Cholesky failed: the matrix is not positive definite ({exc})") from exc
        finally:
            opts.clear()
            opts.update(saved)

    def solve(self, B) -> np.ndarray:
        """``A⁻¹ B`` for ``B`` of shape ``(n,)`` or ``(n, k)``."""
        from cvxopt import matrix

        B = np.asarray(B, dtype=np.float64)
        out = matrix(np.ascontiguousarray(B.reshape(self.n, -1)))
        self._cholmod.solve(self._factor, out)
        return np.asarray(out).reshape(B.shape)
