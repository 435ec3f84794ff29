"""Sparse factorisation of the GN preconditioner matrix: CHOLMOD (cvxopt, ours) vs peers.

The matrix is ``(I - W)ᵀ(I - W) + 2λ SᵀS`` of an n x n quarter-cylinder texture (MVE weights,
20% handles, λ = 1): a 2-ring stencil, the one our Gauss-Newton factors once per problem.

    python benchmarks/factorization.py [--sizes 100 200 300] [--repeats 3]

Peers: cholespy (CHOLMOD with the reference BLAS of its wheel; skipped when not installed)
and SciPy's SuperLU (``splu``, symmetric-mode ordering).
"""

from __future__ import annotations

import argparse

import numpy as np
import scipy.sparse.linalg as spla

from _common import cylinder, fmt, machine, median_time, table, write_section
from gttjax.models import mve_model
from gttjax.solvers.cholesky import SparseCholesky


def _cholespy(M):
    import cholespy

    C = M.tocoo()
    return cholespy.CholeskySolverD(M.shape[0], C.row.astype(np.int32), C.col.astype(np.int32), C.data,
                                    cholespy.MatrixType.COO)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", type=int, nargs="+", default=[100, 200, 300])
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()
    try:
        import cholespy  # noqa: F401

        have_cholespy = True
    except ImportError:
        have_cholespy = False
    rows = []
    for n in args.sizes:
        _, prob = cylinder(n)
        M = mve_model(prob).lls.normal_matrix
        b = np.random.default_rng(0).standard_normal((M.shape[0], 3))
        t_ours, F = median_time(lambda: SparseCholesky(M), args.repeats)
        t_solve, x = median_time(lambda: F.solve(b), args.repeats)
        assert np.abs(M @ x - b).max() < 1e-8 * np.abs(b).max()
        row = [f"{n}²", M.shape[0], M.nnz, fmt(t_ours), fmt(t_solve)]
        if have_cholespy:
            row.append(fmt(median_time(lambda: _cholespy(M), args.repeats)[0]))
        else:
            row.append("not installed")
        row.append(fmt(median_time(lambda: spla.splu(M.tocsc(), permc_spec="MMD_AT_PLUS_A"), 1)[0]))
        rows.append(row)
        print(row, flush=True)
    text = table(["texture", "unknowns", "non-zeros", "CHOLMOD via cvxopt: factor (s)", "its 3-RHS solve (s)",
                  "cholespy: factor (s)", "SciPy splu: factor (s)"], rows)
    print(text)
    write_section("factorization", f"## Factorising the preconditioner (`python benchmarks/factorization.py`)\n\n"
                  f"{machine()}; median of {args.repeats} (splu: 1 run). Why cvxopt's CHOLMOD is a core "
                  f"dependency.\n\n{text}\n")


if __name__ == "__main__":
    main()
