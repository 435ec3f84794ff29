"""Fill-reducing orders for the flat-texture matrix: the backends' own against METIS's.

The matrix is the one every MVE solve factors first, as its preconditioner (and LAP, NCC and
the differentiable API as their solver): ``(I - W)ᵀ(I - W) + 2λ SᵀS`` of an n x n
quarter-cylinder texture (MVE weights, 20% handles, λ = 1), one row per unknown vertex, a
2-ring stencil. Each backend factors it in its own order (SuperLU: minimum degree on AᵀA + A;
CHOLMOD: AMD) and in METIS's nested dissection of the matrix's graph (``pymetis``), METIS's call
timed with the factorisation, as a user pays for it. gttjax gives SuperLU METIS's order from
``cholesky.ND_MIN_SCALAR_ROWS`` rows on, and lets CHOLMOD order scalar matrices itself.

    python benchmarks/ordering.py [--sizes 100 128 160 200 230 260 300] [--repeats 3]

Prints a table and rewrites its section of RESULTS.md.
"""

from __future__ import annotations

import argparse

import numpy as np
import scipy.sparse as sp

from _common import cylinder, fmt, machine, median_time, table, write_section
from gttjax.models import mve_model
from gttjax.solvers import cholesky
from gttjax.solvers.cholesky import SparseCholesky, available_backends


def _superlu(metis: bool):
    def make(M):
        saved = cholesky.ND_MIN_SCALAR_ROWS
        cholesky.ND_MIN_SCALAR_ROWS = 0 if metis else np.inf
        try:
            f = SparseCholesky(M, backend="superlu")
        finally:
            cholesky.ND_MIN_SCALAR_ROWS = saved
        assert (f._perm is not None) == metis
        return f.solve
    return make


def _cholmod(metis: bool):
    def make(M):
        if not metis:
            return SparseCholesky(M, backend="cholmod").solve
        # gttjax gives CHOLMOD METIS's order only for matrices of 3-vectors (cholesky.fill_order):
        # here it gets the scalar matrix's too.
        saved = cholesky.fill_order, cholesky.ND_MIN_SCALAR_ROWS
        cholesky.fill_order = lambda backend, A, block=1: cholesky.nested_dissection(A, block)
        cholesky.ND_MIN_SCALAR_ROWS = 0
        try:
            return SparseCholesky(M, backend="cholmod").solve
        finally:
            cholesky.fill_order, cholesky.ND_MIN_SCALAR_ROWS = saved
    return make


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", type=int, nargs="+", default=[100, 128, 160, 200, 230, 260, 300])
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()
    ways = {"superlu": (_superlu(False), _superlu(True))}
    if "cholmod" in available_backends():
        ways["cholmod"] = (_cholmod(False), _cholmod(True))
    rows = []
    for n in args.sizes:
        _, prob = cylinder(n)
        M0 = sp.csc_matrix(mve_model(prob).lls.normal_matrix)
        b = np.random.default_rng(0).standard_normal((M0.shape[0], 3))
        for backend, (own, metis) in ways.items():
            times, errors = [], []
            for make in (own, metis):
                count = [0]

                def factor():
                    count[0] += 1  # perturbed between repeats: no cached factor
                    return make(M0 * (1.0 + 1e-9 * count[0]))
                t, solve = median_time(factor, args.repeats)
                x = solve(b)
                times.append(t)
                errors.append(np.abs(M0 @ x - b).max() / np.abs(b).max())
            used = "METIS" if backend == "superlu" and M0.shape[0] >= cholesky.ND_MIN_SCALAR_ROWS else "own"
            rows.append([f"{n}²", f"{M0.shape[0]:,}", backend, fmt(times[0]), fmt(times[1]),
                         f"{times[0] / times[1]:.2f}x", used, f"{max(errors):.0e}"])
            print(rows[-1], flush=True)
    text = table(["texture", "rows", "backend", "own order (s)", "METIS order, its call included (s)",
                  "own / METIS", "gttjax uses", "residual"], rows)
    print(text)
    write_section("ordering", "## Orders for the flat-texture matrix (`python benchmarks/ordering.py`)\n\n"
                  f"{machine()}; factorisation (with METIS's call, where it orders) median of {args.repeats}, "
                  "matrices perturbed between repeats. The matrix every solve factors first "
                  f"(`mve_model(...).lls.normal_matrix`, quarter cylinder). gttjax gives SuperLU METIS's order "
                  f"from {cholesky.ND_MIN_SCALAR_ROWS:,} rows on (`cholesky.ND_MIN_SCALAR_ROWS`) and lets "
                  "CHOLMOD order scalar matrices itself (`cholesky.fill_order`). Residual: the larger of the two orders' "
                  "max |Mx - b| / max |b|.\n\n" + text)


if __name__ == "__main__":
    main()
