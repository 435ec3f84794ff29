"""Solver benchmark: our GTT-MVE solvers against SciPy and jaxopt peers, same problems, same run.

Problems: n x n height maps on a quarter cylinder, 20% handles, λ = 1 — smooth random bumps,
and (``--rough-sizes``) the bundled gravel photograph — all solvers started from the same
initial guess (`linearized`) and stopped at tolerance 1e-8. Ours (gttjax.solvers.gauss_newton):
the Gauss-Newton with inexact preconditioned CG steps (`gn`, the default), with exact
sparse-Cholesky steps (`gn-direct`), and optimistix LevenbergMarquardt on the same CG. Peers:
``scipy.optimize.least_squares(method="trf", tr_solver="lsmr")`` with the exact sparse
Jacobian (assembled from our closed-form blocks), the same with finite differences and
``jac_sparsity`` (n <= 100), and jaxopt's GaussNewton (matrix-free CG, n <= 100).

    python benchmarks/solvers.py [--sizes 50 100 200 300] [--rough-sizes 150] [--repeats 3]

Also measures compile time, recompilation on a second problem of the same bucket, and the
peak memory of a 300x300 solve (in a fresh process). Rewrites its section of RESULTS.md.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp
from scipy.optimize import least_squares

from _common import cylinder, fmt, machine, median_time, table, write_section
from gttjax.models import initial_guess, mve_model, solve_mve
from gttjax.solvers import mve_system as mv
from gttjax.solvers._compile import COMPILE_STATS, call

OURS = ["gn", "gn-direct", "optimistix-lm"]
SLOW = ("gn-direct", "optimistix-lm")  # reference paths: skipped above 200² to keep the run short
TOL = 1e-8


class StackedResidual:
    """The MVE energy as SciPy wants it: a flat residual of coordinate-major unknowns."""

    def __init__(self, prob, model):
        self.prob, self.model = prob, model
        self.n = prob.n_unknown
        self.rows = prob.layout.n_rows
        m = prob.handle_rows.size
        S = sp.csr_matrix((np.ones(m), (np.arange(m), prob.handle_rows)), shape=(m, self.n))
        self.S3 = np.sqrt(2 * prob.lam) * sp.block_diag([S, S, S]).tocsr()
        self.targets = prob.handle_targets.T.ravel()

    def unpack(self, z):
        x = np.zeros((self.rows, 3))
        x[: self.n] = z.reshape(3, self.n).T
        return jnp.asarray(x)

    def fun(self, z):
        r = call(mv.residuals_jit, self.unpack(z), self.model.system)[0]
        r = np.asarray(r)[: self.n].T.ravel()
        return np.concatenate([r, self.S3 @ z - np.sqrt(2 * self.prob.lam) * self.targets])

    def jac(self, z):
        lin = call(mv.linearize_jit, self.unpack(z), self.model.system, jacobian="full", assembly="analytic")[0]
        return sp.vstack([lin.J.to_scipy(self.n), self.S3]).tocsr()

    def sparsity(self, z):
        return (self.jac(z) != 0).astype(np.int8)


def _prepared(prob):
    """What every peer needs before it starts: our encoding (w, b) and the shared initial guess.

    Built inside each timed run, as our own solvers do, so all rows pay for it alike.
    """
    model = mve_model(prob)
    return model, initial_guess(model, "linearized")


def scipy_peer(prob, finite_differences=False):
    model, x0 = _prepared(prob)
    res = StackedResidual(prob, model)
    z0 = x0.T.ravel()
    kw = dict(method="trf", tr_solver="lsmr", ftol=TOL, xtol=TOL, gtol=TOL, max_nfev=200)
    if finite_differences:
        out = least_squares(res.fun, z0, jac="2-point", jac_sparsity=res.sparsity(z0), **kw)
    else:
        out = least_squares(res.fun, z0, jac=res.jac, **kw)
    return out.cost, out.nfev, out.status > 0


def jaxopt_peer(prob):
    model, x0 = _prepared(prob)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import jaxopt
    system = model.system
    n, rows = prob.n_unknown, prob.layout.n_rows

    def fun(z):
        x = jnp.zeros((rows, 3)).at[:n].set(z.reshape(n, 3))
        r, c, _ = mv.residuals(x, system)
        return jnp.concatenate([r[:n].ravel(), c.ravel()])

    solver = jaxopt.GaussNewton(residual_fun=fun, maxiter=30, tol=TOL)
    out = solver.run(jnp.asarray(x0.ravel()))
    z = out.params
    jax.block_until_ready(z)
    return 0.5 * float(jnp.sum(fun(z) ** 2)), int(out.state.iter_num), bool(out.state.error <= TOL)


def run(sizes, rough_sizes, repeats):
    rows = []
    extra = {}
    for n, rough in [(n, False) for n in sizes] + [(n, True) for n in rough_sizes]:
        P, prob = cylinder(n, rough=rough)
        label = f"{n}² gravel" if rough else f"{n}²"
        results = {}
        for name in OURS:
            if name in SLOW and n > 200:
                continue
            first = solve_mve(prob, solver=name, tol=TOL, max_iterations=100)
            if name == "gn" and not rough:
                extra[n] = {"compile_first_call": first.timings["compile"]}
            t, res = median_time(lambda: solve_mve(prob, solver=name, tol=TOL, max_iterations=100), repeats)
            results[name] = (t, res.energy, res.iterations, res.converged)
        peers = {}
        peers["scipy trf/lsmr, exact J"] = median_time(lambda: scipy_peer(prob), repeats)
        if n <= 100:
            peers["scipy trf/lsmr, FD + sparsity"] = median_time(lambda: scipy_peer(prob, True), 1)
            jaxopt_peer(prob)  # compile
            peers["jaxopt GaussNewton"] = median_time(lambda: jaxopt_peer(prob), repeats)
        best_peer = min(t for t, _ in peers.values())
        for name, (t, E, its, ok) in results.items():
            rows.append([label, f"ours: {name}", fmt(t), f"{E:.10g}", its, "yes" if ok else "no",
                         fmt(best_peer / t)])
        for name, (t, (E, its, ok)) in peers.items():
            rows.append([label, name, fmt(t), f"{E:.10g}", its, "yes" if ok else "no", fmt(best_peer / t)])
        for r in rows[-len(results) - len(peers):]:
            print(r, flush=True)
    header = ["texture", "solver", "wall time (s)", "energy J reached", "iterations / nfev", "converged",
              "speed-up vs best peer"]
    return header, rows, extra


def recompile_check():
    # 900 vs 961 unknowns, 1922 vs 2048 faces, 180 handles each: the same size buckets.
    _, a = cylinder(32, seed=4)
    P_b = __import__("gttjax.examples", fromlist=["cylinder_problem"]).cylinder_problem(33, rate=18.75, seed=5)
    from gttjax.models import build_problem

    b = build_problem(P_b.V_source, P_b.F_source, P_b.fixed_ids, P_b.fixed_positions, P_b.handle_ids,
                      P_b.handle_targets)
    solve_mve(a)
    before = COMPILE_STATS["count"]
    res = solve_mve(b)
    return COMPILE_STATS["count"] - before, res.timings["compile"]


PEAK_SCRIPT = """
import sys, time, json
sys.path.insert(0, 'benchmarks')
from _common import cylinder
from gttjax.models import solve_mve
P, prob = cylinder({n})
t = time.perf_counter(); r = solve_mve(prob, tol=1e-8); t_cold = time.perf_counter() - t
t = time.perf_counter(); r = solve_mve(prob, tol=1e-8); t_warm = time.perf_counter() - t
# VmHWM (peak resident set) starts afresh at exec; ru_maxrss would include the parent's peak.
hwm = [l for l in open('/proc/self/status') if l.startswith('VmHWM')][0].split()[1]
print(json.dumps({{"peak_mb": int(hwm) / 1024, "cold": t_cold,
                  "warm": t_warm, "compile": r.timings["compile"], "timings": r.timings}}))
"""


def peak_memory(n):
    out = subprocess.run([sys.executable, "-c", PEAK_SCRIPT.format(n=n)], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", type=int, nargs="+", default=[50, 100, 200, 300])
    p.add_argument("--rough-sizes", type=int, nargs="*", default=[150],
                   help="sizes of the rough problem (the bundled gravel as the height map)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--memory-size", type=int, default=300)
    args = p.parse_args()
    header, rows, extra = run(args.sizes, args.rough_sizes, args.repeats)
    text = table(header, rows)
    print(text)
    recompiles, compile_s = recompile_check()
    mem = peak_memory(args.memory_size)
    compile_rows = [[f"{n}²", fmt(v["compile_first_call"])] for n, v in extra.items()]
    targets = (
        "* Compile time of the first `gn` solve per size (s): "
        + ", ".join(f"{r[0]}: {r[1]}" for r in compile_rows) + ".\n"
        f"* A second solve in the same size bucket (a 33² problem after a 32² one): {recompiles} new "
        f"compilations, {compile_s:.3g} s compiling.\n"
        f"* A fresh process solving {args.memory_size}²: peak resident memory (VmHWM) {mem['peak_mb']:.0f} MB, cold solve "
        f"{mem['cold']:.2f} s, warm {mem['warm']:.2f} s (setup {mem['timings']['setup']:.2f}, solve "
        f"{mem['timings']['solve']:.2f}).\n"
    )
    print(targets)
    write_section("solvers", f"## Solvers (`python benchmarks/solvers.py`)\n\n{machine()}; float64, warm, "
                  f"median of {args.repeats} (FD peer: 1 run). Quarter-cylinder height maps (smooth bumps; "
                  f"\"gravel\": the bundled gravel photo, 2% relief), 20% handles, "
                  f"λ = 1, same start (`linearized`), tolerance {TOL:g}. Every row's time includes the "
                  f"MVE encoding, the initial guess and (ours) the sparse factorisation; the exact-J peer "
                  f"uses our closed-form sparse Jacobian. The speed-up column is best peer time / this "
                  f"time.\n\n{text}\n\n{targets}")


if __name__ == "__main__":
    main()
