"""Sparse SPD factorisation of the GN preconditioner matrix: gttjax's backends vs peers.

The matrix is ``(I - W)ᵀ(I - W) + 2λ SᵀS`` of an n x n quarter-cylinder texture (MVE weights,
20% handles, λ = 1): a 2-ring stencil, the one our Gauss-Newton factors once per problem and
then applies once per CG iteration (3 right-hand sides: x, y, z).

    python benchmarks/factorization.py [--sizes 100 200 300] [--gn-sizes 150 200] [--repeats 3]

A second table (``--gn-sizes``) factors what a preconditioner refresh factors: the 3n x 3n
Gauss-Newton matrix ``JᵀJ + 2λ SᵀS`` of a rough texture (the bundled gravel on the quarter
cylinder, at the linearized start), coordinates coupled, with gttjax's own ways: SuperLU in
double precision and its own minimum-degree order (the refresh until commit 0aa4c42), in
double with METIS's nested-dissection order of the vertex graph, in single precision with
that order (the ``gn`` default since), and CHOLMOD (double) in its own AMD order and in
METIS's (which gttjax gives it for these matrices). "CG its" is how many iterations
preconditioned CG then needs to solve that matrix to 1e-8 (relative 2-norm residual). A third
table solves those rough problems whole (``solve_mve``, ``gn``, SuperLU) with the refresh in
each precision, which is what ``gauss_newton.REFRESH_PRECISION`` was chosen on.

gttjax's backends (``gttjax.solvers.cholesky``): SciPy's SuperLU (BSD-3, the default) and
CHOLMOD through cvxopt (GPL-3, the ``cholmod`` extra, taken when installed). Peers, each
skipped when not installed: qdldl (Apache-2.0, simplicial LDLᵀ with AMD), cholespy and
sparsax (BSD-3 wrappers whose wheels bundle CHOLMOD, its GPL Supernodal module included),
pypardiso (BSD-3 wrapper around Intel MKL's PARDISO, Intel Simplified Software License). Each timing is a median; matrices are perturbed between repeats so that
no library can return a cached factor.
"""

from __future__ import annotations

import argparse
import os

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from _common import cylinder, fmt, machine, median_time, table, write_section
from gttjax.models import initial_guess, mve_model
from gttjax.solvers import mve_system as mv
from gttjax.solvers.cholesky import SparseCholesky, available_backends
from gttjax.solvers.gauss_newton import gauss_newton_matrix


def _cholespy(M):
    import cholespy

    C = M.tocoo()
    f = cholespy.CholeskySolverD(M.shape[0], C.row.astype(np.int32), C.col.astype(np.int32), C.data,
                                 cholespy.MatrixType.COO)

    def solve(b):
        x = np.zeros_like(b)
        f.solve(np.ascontiguousarray(b), x)
        return x
    return solve


def _sparsax(M):
    import jax.numpy as jnp
    import sparsax

    C = sp.triu(M).tocoo()
    tok = sparsax.factor(C.row.astype(np.int32), C.col.astype(np.int32), jnp.asarray(C.data), M.shape[0])
    tok.block_until_ready() if hasattr(tok, "block_until_ready") else None
    return lambda b: np.asarray(sparsax.solve_factor(tok, jnp.asarray(b)))


def _pypardiso(M):
    from pypardiso import PyPardisoSolver

    s = PyPardisoSolver(mtype=2)  # real symmetric positive definite
    s.set_phase(12)
    A = sp.triu(M, format="csr")
    s.factorize(A)
    return lambda b: s.solve(A, np.ascontiguousarray(b))


def _qdldl(M):
    import qdldl

    f = qdldl.Solver(sp.triu(M, format="csc"), upper=True)
    return lambda b: np.stack([f.solve(np.ascontiguousarray(c)) for c in b.T], axis=1)


def _ours(backend, precision="double"):
    def make(M):
        return SparseCholesky(M, backend=backend, precision=precision).solve
    return make


def _gn_matrix(n):
    """The Gauss-Newton matrix of the rough n x n benchmark problem at its linearized start."""
    import jax.numpy as jnp

    _, prob = cylinder(n, rough=True)
    model = mve_model(prob)
    x = jnp.asarray(prob.layout.pad_unknowns(initial_guess(model, "linearized")))
    lin = mv.linearize_jit(x, model.system, jacobian="full")[0]
    return gauss_newton_matrix(lin, prob.n_unknown).tocsc()


def _gn_ways():
    """gttjax's ways of factoring a refresh: label -> factory of a SparseCholesky (``block=1``:
    SuperLU's own order; ``block=3``: METIS's order of the vertex graph)."""
    ways = {"superlu, double, minimum degree": lambda M: SparseCholesky(M, backend="superlu", block=1),
            "superlu, double, METIS order": lambda M: SparseCholesky(M, backend="superlu", block=3),
            "superlu, single, METIS order (gn)": lambda M: SparseCholesky(M, backend="superlu", precision="single",
                                                                           block=3)}
    if "cholmod" in available_backends():
        ways["cholmod, double, its own AMD order"] = lambda M: SparseCholesky(M, backend="cholmod", block=1)
        ways["cholmod, double, METIS order (gn)"] = lambda M: SparseCholesky(M, backend="cholmod", block=3)
    return ways


def _pcg_iterations(M, solve, b, rtol=1e-8, max_steps=100):
    """Iterations of SciPy's CG on ``M x = b`` preconditioned by ``solve`` to ``rtol`` (2-norm)."""
    count = [0]

    def tick(_):
        count[0] += 1

    spla.cg(M, b, rtol=rtol, atol=0.0, maxiter=max_steps, M=spla.LinearOperator(M.shape, solve, dtype=np.float64),
            callback=tick)
    return count[0]


def gn_rows(sizes, repeats):
    rows = []
    for n in sizes:
        M0 = _gn_matrix(n)
        b = np.random.default_rng(0).standard_normal(M0.shape[0])
        for name, make in _gn_ways().items():
            reps = 1 if (name.startswith("superlu, double") and n > 150) else repeats
            count = [0]

            def factor():
                count[0] += 1
                return make(M0 * (1.0 + 1e-9 * count[0]))
            t_f, f = median_time(factor, reps)
            t_s, x = median_time(lambda: f.solve(b), 3)
            err = np.abs(M0 @ x - b).max() / np.abs(b).max()
            its = _pcg_iterations(M0, f.solve, b)
            held = [f]

            def refactor():
                # What a later refresh does: the same pattern, new values, the analysis reused.
                count[0] += 1
                held[0] = held[0].refactored(M0 * (1.0 + 1e-9 * count[0]), precision=f.precision,
                                             block=1 if "minimum degree" in name or "AMD" in name else 3)
                return held[0]
            t_r, _ = median_time(refactor, reps)
            rows.append([f"{n}² gravel", M0.shape[0], f"{M0.nnz:,}", name, f.precision, fmt(t_f), fmt(t_r), fmt(t_s),
                         f"{err:.0e}", its])
            print(rows[-1], flush=True)
    return rows


def solve_rows(sizes, repeats):
    """The whole rough solve (``solve_mve``, ``gn``, tol 1e-8, SuperLU) with its refresh in each
    precision (:data:`gttjax.solvers.gauss_newton.REFRESH_PRECISION`): what decides the default."""
    from gttjax.models import solve_mve
    from gttjax.solvers import gauss_newton

    saved, saved_env = gauss_newton.REFRESH_PRECISION, os.environ.get("GTTJAX_FACTORIZATION")
    os.environ["GTTJAX_FACTORIZATION"] = "superlu"  # CHOLMOD factors in double whatever it is asked
    rows = []
    try:
        for n in sizes:
            _, prob = cylinder(n, rough=True)
            for precision in ("double", "single"):
                gauss_newton.REFRESH_PRECISION = precision

                def run():
                    return solve_mve(prob, solver="gn", tol=1e-8, max_iterations=100)
                run()  # compile
                t, res = median_time(run, repeats)
                rows.append([f"{n}² gravel", precision, fmt(t), res.iterations, sum(res.history["cg_iterations"]),
                             res.history["preconditioner_refreshes"], f"{res.energy:.10g}"])
                print(rows[-1], flush=True)
    finally:
        gauss_newton.REFRESH_PRECISION = saved
        if saved_env is None:
            os.environ.pop("GTTJAX_FACTORIZATION")
        else:
            os.environ["GTTJAX_FACTORIZATION"] = saved_env
    return rows


def _peer_available(name):
    try:
        __import__(name)
        return True
    except ImportError:
        return False


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", type=int, nargs="+", default=[100, 200, 300])
    p.add_argument("--gn-sizes", type=int, nargs="*", default=[150, 200])
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()
    methods = {f"{b} (gttjax)": _ours(b) for b in available_backends()}
    methods["superlu, single (gttjax, not used for this matrix)"] = _ours("superlu", "single")
    for name, fn in (("qdldl", _qdldl), ("cholespy", _cholespy), ("sparsax", _sparsax), ("pypardiso", _pypardiso)):
        if _peer_available(name):
            methods[f"{name} (peer)"] = fn
    rows = []
    for n in args.sizes:
        _, prob = cylinder(n)
        M0 = sp.csc_matrix(mve_model(prob).lls.normal_matrix)
        b = np.random.default_rng(0).standard_normal((M0.shape[0], 3))
        for name, make in methods.items():
            if name.startswith(("superlu", "qdldl")) and n > 200 and args.repeats > 1:
                reps = 1
            else:
                reps = args.repeats
            count = [0]

            def factor():
                count[0] += 1
                return make(M0 * (1.0 + 1e-9 * count[0]))
            t_f, solve = median_time(factor, reps)
            t_s, x = median_time(lambda: solve(b), max(reps, 3))
            err = np.abs(M0 @ x - b).max() / np.abs(b).max()
            rows.append([f"{n}²", M0.shape[0], name, fmt(t_f), fmt(t_s), f"{err:.0e}"])
            print(rows[-1], flush=True)
    text = table(["texture", "unknowns", "backend", "factor (s)", "3-RHS solve (s)", "residual"], rows)
    print(text)
    gn_text = ""
    if args.gn_sizes:
        gn_text = table(["texture", "rows", "non-zeros", "factorisation", "precision kept", "factor (s)",
                         "refactored, same pattern (s)", "solve (s)", "residual", "CG its to 1e-8"],
                        gn_rows(args.gn_sizes, args.repeats))
        print(gn_text)
        solve_text = table(["texture", "refresh precision", "solve (s)", "GN iterations", "CG iterations",
                            "refreshes", "energy"], solve_rows(args.gn_sizes, args.repeats))
        print(solve_text)
        gn_text = ("\nThe Gauss-Newton matrix of a rough texture, what a preconditioner refresh factors (3n x 3n, "
                   "gravel on the quarter cylinder at the linearized start; SuperLU in double above 150²: one "
                   "factorisation). A refresh factors a later iterate's matrix; there, end to end, single precision "
                   "was the faster (`gttjax.solvers.gauss_newton.REFRESH_PRECISION`), though not at this start. "
                   "*Refactored*: `SparseCholesky.refactored` on a matrix of the same pattern, as every refresh "
                   "after a solve's first does (CHOLMOD's symbolic analysis, SuperLU's order reused):"
                   f"\n\n{gn_text}\n\nThe whole rough solve (`solve_mve`, `gn`, tol 1e-8, SuperLU, median of "
                   f"{args.repeats}, warm) with its refresh in each precision:\n\n{solve_text}\n")
    threads = os.environ.get("OMP_NUM_THREADS", "unset")
    write_section("factorization", f"## Factorising the preconditioner (`python benchmarks/factorization.py`)\n\n"
                  f"{machine()}, OMP_NUM_THREADS={threads}; medians of {args.repeats} factorisations "
                  f"(SuperLU and qdldl above 200²: 1) and of ≥ 3 solves; matrices perturbed between repeats. "
                  f"Residual: max |Mx - b| / max |b|.\n\n{text}\n{gn_text}")


if __name__ == "__main__":
    main()
