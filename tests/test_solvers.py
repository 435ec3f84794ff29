"""GTT solvers: every path reaches the same minimiser; reports are complete and honest."""

from __future__ import annotations

from pathlib import Path

import equinox as eqx
import jax
import lineax as lx
import numpy as np
import optimistix as optx
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

import gttjax
from gttjax.descriptors import laplacian_weights, weight_matrix
from gttjax.errors import ConvergenceError
from gttjax.examples import cylinder_problem
from gttjax.models import MVE_SOLVERS, build_problem, solve_lap, solve_mve, solve_ncc
from gttjax.solvers._compile import COMPILE_STATS
from gttjax.solvers.result import ConvergenceWarning


def _problem(n=20, seed=0, lam=1.0, angle=np.pi / 2, rate=20.0):
    P = cylinder_problem(n, rate=rate, seed=seed, angle=angle)
    return P, build_problem(P.V_source, P.F_source, P.fixed_ids, P.fixed_positions,
                            P.handle_ids, P.handle_targets, lam=lam)


@pytest.fixture(scope="module")
def small():
    return _problem()


@pytest.fixture(scope="module")
def reference(small):
    _, prob = small
    return solve_mve(prob, solver="gn-direct", tol=1e-12, max_iterations=100)


@pytest.mark.parametrize("solver", MVE_SOLVERS)
def test_every_mve_solver_reaches_the_same_minimiser(small, reference, solver):
    _, prob = small
    res = solve_mve(prob, solver=solver, tol=1e-10, max_iterations=100)
    assert res.converged, res.reason
    scale = np.abs(reference.vertices).max()
    # All minimise the same smooth energy from the same start; 1e-6 of the patch size is far
    # below the texture's relief (2% of it) and well above the solvers' tolerances.
    assert np.abs(res.vertices - reference.vertices).max() < 1e-6 * scale
    assert abs(res.energy - reference.energy) <= 1e-8 * reference.energy


@pytest.mark.parametrize("jacobian", ["full", "frozen", "block-diagonal"])
@pytest.mark.parametrize("assembly", ["analytic", "autodiff"])
def test_every_jacobian_model_reaches_the_same_minimiser(small, reference, jacobian, assembly):
    _, prob = small
    res = solve_mve(prob, jacobian=jacobian, assembly=assembly, tol=1e-10, max_iterations=200)
    # A model Jacobian's steps end near, not at, the minimiser (their fixed point is where
    # J̃ᵀr = 0): converged when an exact step would gain under tol, else "stalled".
    assert res.converged or (jacobian != "full" and res.reason == "stalled"), res.reason
    assert np.abs(res.vertices - reference.vertices).max() < 1e-6 * np.abs(reference.vertices).max()
    if res.converged:
        assert res.energy - reference.energy <= 1e-8 * reference.energy


def _rough_cylinder(n=32, amplitude=0.04):
    from gttjax.pipeline.texture import _resample, read_heightmap

    h = _resample(read_heightmap(Path(gttjax.__file__).parent / "data" / "gravel_160.png"), n)
    h = amplitude * (h - h.mean()) / np.abs(h - h.mean()).max()
    P = cylinder_problem(n, rate=20.0, seed=0, heights=h)
    return build_problem(P.V_source, P.F_source, P.fixed_ids, P.fixed_positions, P.handle_ids, P.handle_targets,
                         lam=1.0)


def test_a_model_jacobian_that_stops_short_of_the_minimum_says_so():
    # Steep gravel: the frozen (Prop. 6.1) and block-diagonal models omit the normals'
    # derivative, which is large here, and their steps stop lowering the energy well above the
    # minimum. That is "stalled", not a convergence; the exact model converges.
    prob = _rough_cylinder()
    exact = solve_mve(prob, solver="gn-direct", tol=1e-10)
    assert solve_mve(prob).converged
    for jacobian in ("frozen", "block-diagonal"):
        res = solve_mve(prob, jacobian=jacobian, max_iterations=40)
        assert res.energy >= (1 + 1e-3) * exact.energy  # well above the minimum...
        assert not res.converged and res.reason == "stalled", (jacobian, res.reason)  # ...and it says so


@pytest.mark.parametrize("init", ["linearized", "source", "ncc", "minimal", "array"])
def test_every_initial_guess_reaches_the_same_minimiser(small, reference, init):
    P, prob = small
    start = P.exact[prob.layout.unknown_ids] if init == "array" else init
    res = solve_mve(prob, init=start, tol=1e-10, max_iterations=100)
    assert res.converged, res.reason
    assert np.abs(res.vertices - reference.vertices).max() < 1e-6 * np.abs(reference.vertices).max()


@pytest.mark.parametrize("jacobian", ["full", "frozen", "block-diagonal"])
def test_gauss_newton_energy_decreases_monotonically(jacobian):
    _, prob = _problem(seed=2)  # the size of `small`: the same compiled steps
    res = solve_mve(prob, init="source", jacobian=jacobian, tol=1e-10, max_iterations=100)
    E = np.asarray(res.history["energy"])
    assert E[0] > 100 * E[-1]  # it had work to do
    assert np.all(np.diff(E) <= 1e-15 * E[0])  # Armijo: never up
    np.testing.assert_allclose(E, np.add(res.history["reconstruction"], res.history["constraint"]), rtol=1e-12)


def test_mve_solution_satisfies_first_order_optimality(reference, small):
    """∇J = Jᵀr + 2λSᵀ(Sx - t) vanishes at the minimiser (40), checked by finite differences of J."""
    import jax.numpy as jnp

    from gttjax.models import mve_model
    from gttjax.solvers import mve_system as mv

    _, prob = small
    model = mve_model(prob)
    x = jnp.asarray(prob.layout.pad_unknowns(reference.vertices))
    _, g, _ = mv.linearize(x, model.system, "full")
    g0 = jnp.asarray(prob.layout.pad_unknowns(prob.source[prob.layout.unknown_ids]))
    _, g_start, _ = mv.linearize(g0, model.system, "full")
    assert float(jnp.linalg.norm(g)) < 1e-7 * float(jnp.linalg.norm(g_start))


def _stacked_lsqr(prob, A_u, rhs):
    """Independent oracle: sparse LSQR on the stacked system [A_u; sqrt(2λ) S] x = [rhs; sqrt(2λ) t]."""
    m = prob.handle_rows.size
    S = sp.csr_matrix((np.ones(m), (np.arange(m), prob.handle_rows)), shape=(m, prob.n_unknown))
    A = sp.vstack([A_u, np.sqrt(2 * prob.lam) * S]).tocsr()
    out = np.zeros((prob.n_unknown, 3))
    for c in range(3):
        b = np.concatenate([rhs[:, c], np.sqrt(2 * prob.lam) * prob.handle_targets[:, c]])
        out[:, c] = spla.lsqr(A, b, atol=1e-15, btol=1e-15, iter_lim=50000)[0]
    return out


def test_lap_solution_matches_an_independent_least_squares_solver(small):
    _, prob = _problem(n=16, lam=10.0)
    res = solve_lap(prob)
    topo = prob.layout.topology
    w = laplacian_weights(prob.source_local(), topo.rings, "cotangent")
    A_u, A_f = prob.split_columns(weight_matrix(topo, w))
    rhs = weight_matrix(topo, w) @ np.asarray(prob.source_local()) - A_f @ prob.fixed_positions
    ref = _stacked_lsqr(prob, A_u, rhs)
    assert np.abs(res.vertices - ref).max() < 1e-8 * np.abs(ref).max()


def test_lap_paper_scaling_is_the_unnormalised_cotangent_laplacian():
    # scaling="paper": rows of the unnormalised cotangent Laplacian, i.e. -igl.cotmatrix on the
    # unknown rows, checked against the same independent least-squares oracle.
    import igl

    from gttjax.errors import ArgumentError

    _, prob = _problem(n=16, lam=10.0)
    res = solve_lap(prob, scaling="paper")
    L = prob.layout
    C = -igl.cotmatrix(prob.source, prob.faces).tocsr()[L.unknown_ids]
    A = sp.csr_matrix(C[:, np.concatenate([L.unknown_ids, L.fixed_ids])])
    A_u, A_f = A[:, : prob.n_unknown], A[:, prob.n_unknown:]
    rhs = C @ prob.source - A_f @ prob.fixed_positions
    ref = _stacked_lsqr(prob, A_u, rhs)
    assert np.abs(res.vertices - ref).max() < 1e-8 * np.abs(ref).max()
    # It weighs R(V) more than the unit-diagonal rows: a different minimiser with handles.
    assert np.abs(res.vertices - solve_lap(prob).vertices).max() > 1e-6
    with pytest.raises(ArgumentError, match="cotangent"):
        solve_lap(prob, weights="uniform", scaling="paper")
    with pytest.raises(ArgumentError, match="scaling"):
        solve_lap(prob, scaling="unit")


def test_ncc_reaiming_converges_and_improves_on_one_solve():
    P, prob = _problem(n=24, lam=10.0, angle=np.pi)
    one = solve_ncc(prob, reaim=False)
    res = solve_ncc(prob)
    assert res.converged and res.iterations > 1
    err_one = np.abs(one.vertices - P.exact[prob.layout.unknown_ids]).max()
    err = np.abs(res.vertices - P.exact[prob.layout.unknown_ids]).max()
    # Re-aiming δ along the current normals (34) undoes the texture's rotation on the
    # half-cylinder, so it must get closer to the displaced surface than one solve.
    assert err < 0.8 * err_one


def test_non_convergence_is_reported_not_silent(small):
    _, prob = small
    res = solve_mve(prob, init="source", tol=1e-14, max_iterations=1)
    assert not res.converged and res.reason == "max_iterations"
    import optimistix as optx

    assert res.result == optx.RESULTS.nonlinear_max_steps_reached  # optimistix's code, as SolveInfo's
    # Levenberg-Marquardt reports the same reason and code.
    res_o = solve_mve(prob, init="source", solver="optimistix-lm", tol=1e-14, max_iterations=1)
    assert not res_o.converged and res_o.reason == "max_iterations"
    assert res_o.result == optx.RESULTS.nonlinear_max_steps_reached
    with pytest.warns(ConvergenceWarning, match="max_iterations"):
        res.warn_if_not_converged()
    with pytest.raises(ConvergenceError, match="did not converge"):
        res.raise_if_not_converged()


def test_result_reports_history_and_timings(reference):
    res = reference
    assert set(res.timings) == {"setup", "compile", "solve", "total"}
    assert all(v >= 0 for v in res.timings.values())
    n = res.iterations + 1  # the initial guess first
    assert all(len(res.history[k]) == n for k in ("energy", "reconstruction", "constraint"))
    assert len(res.history["cg_iterations"]) == res.iterations


def test_second_solve_in_the_same_bucket_does_not_recompile():
    # 900 vs 961 unknowns, 1922 vs 2048 faces, 180 handles each: the same size buckets.
    _, a = _problem(n=32, seed=4)
    _, b = _problem(n=33, seed=5, rate=18.75)
    assert a.layout.n_rows == b.layout.n_rows and a.layout.n_fixed_bucket == b.layout.n_fixed_bucket
    assert a.handle_rows.size == b.handle_rows.size
    from gttjax.models import fold_barrier

    assert fold_barrier(a).faces.shape == fold_barrier(b).faces.shape
    solve_mve(a)
    before = COMPILE_STATS["count"]
    out = {}
    assert _count_lowerings(lambda: out.update(res=solve_mve(b))) == 0
    assert COMPILE_STATS["count"] == before
    assert out["res"].timings["compile"] == 0.0


_LOWERINGS = {"on": False, "count": 0}


def _on_event(event, seconds, **kwargs):
    if _LOWERINGS["on"] and event == "/jax/core/compile/jaxpr_to_mlir_module_duration":
        _LOWERINGS["count"] += 1


jax.monitoring.register_event_duration_secs_listener(_on_event)


def _count_lowerings(fn):
    """How many programs JAX lowers (traces anew for XLA) while ``fn()`` runs."""
    _LOWERINGS.update(on=True, count=0)
    try:
        fn()
    finally:
        _LOWERINGS["on"] = False
    return _LOWERINGS["count"]


def test_another_handle_count_on_the_same_texture_does_not_recompile():
    # 5% and 40% handles on one 32² texture: the handles are laid out by row, so the solve's
    # shapes are the texture's alone (with a handle bucket of its own each count compiled anew).
    # Counted by JAX's own lowering events: the solver loop is jitted by optimistix/equinox,
    # which COMPILE_STATS (our ahead-of-time cache) does not see.
    _, a = _problem(n=32, seed=6, rate=5.0)
    _, b = _problem(n=32, seed=7, rate=40.0)
    assert a.handle_rows.size < b.handle_rows.size / 4
    solve_mve(a)
    lowered = _count_lowerings(lambda: solve_mve(b))
    assert lowered == 0


def test_handles_by_row_give_the_gathered_layouts_energy_gradient_and_steps():
    import dataclasses

    import jax.numpy as jnp

    from gttjax.geometry.dirichlet import pad_to_bucket
    from gttjax.models import initial_guess, mve_model
    from gttjax.solvers import mve_system as mv

    _, prob = _problem(n=20, seed=8, rate=30.0)
    model = mve_model(prob)
    by_row = model.system
    assert by_row.handles_by_row and by_row.handle_rows.shape[0] == prob.layout.n_rows
    rows, mask = pad_to_bucket(prob.handle_rows)
    targets, _ = pad_to_bucket(prob.handle_targets)
    gathered = dataclasses.replace(by_row, handle_rows=jnp.asarray(rows), handle_targets=jnp.asarray(targets),
                                   handle_mask=jnp.asarray(mask), handles_by_row=False)
    x = jnp.asarray(prob.layout.pad_unknowns(initial_guess(model, "linearized")))
    x = x + 0.01 * jnp.asarray(np.random.default_rng(0).standard_normal(x.shape))
    lin_a, grad_a, energies_a = mv.linearize(x, by_row, "full")
    lin_b, grad_b, energies_b = mv.linearize(x, gathered, "full")
    assert energies_a[1] > 0
    np.testing.assert_allclose(np.asarray(energies_a), np.asarray(energies_b), rtol=1e-13)
    np.testing.assert_allclose(np.asarray(grad_a), np.asarray(grad_b), rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(np.asarray(lin_a.cdiag), np.asarray(lin_b.cdiag))
    v = jnp.asarray(np.random.default_rng(1).standard_normal(x.shape))
    np.testing.assert_allclose(np.asarray(mv.handle_tangent(v, by_row))[np.asarray(prob.handle_rows)],
                               np.asarray(mv.handle_tangent(v, gathered))[: prob.handle_rows.size], rtol=1e-15)


def _malloc_in_use():
    """Bytes the C heap has handed out and not had back (glibc's mallinfo2, every arena and
    mmapped chunk), or None where that is not available. Unlike the resident size it does not
    count freed memory the allocator keeps."""
    import ctypes
    import ctypes.util

    class MallInfo2(ctypes.Structure):
        _fields_ = [(name, ctypes.c_size_t) for name in ("arena", "ordblks", "smblks", "hblks", "hblkhd",
                                                         "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost")]

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c"))
        libc.mallinfo2.restype = MallInfo2
    except (OSError, AttributeError, TypeError):
        return None
    info = libc.mallinfo2()
    return info.uordblks + info.hblkhd


@pytest.mark.skipif(_malloc_in_use() is None, reason="needs glibc's mallinfo2 to count the C heap")
def test_superlu_factors_made_in_other_threads_give_their_memory_back():
    # SciPy registers SuperLU's allocations per thread (scipy/scipy#15921): a factor made in one
    # thread and freed in another leaked all of it (the preconditioner refreshes run in XLA's
    # callback threads: 12 GB on one rough transfer). 4 factors of a 14.7k-row matrix made in
    # short-lived threads and dropped here: the former cholesky.py kept 1.2 GB of C heap after 8
    # (about 150 MB a factor, so some 600 MB after these 4), this one under the bound of 40 MB.
    import gc
    import threading

    from gttjax.solvers.cholesky import SparseCholesky

    m = 70
    L1 = sp.diags([-1.0, 2.0, -1.0], [-1, 0, 1], shape=(m, m))
    L = sp.kronsum(L1, L1) + 0.01 * sp.eye(m * m)
    K = sp.kron(np.array([[2.0, 0.5, 0.3], [0.5, 2.0, 0.2], [0.3, 0.2, 2.0]]), L).tocsc()
    b = np.ones(K.shape[0])

    def factor_in_a_thread():
        box = []
        t = threading.Thread(target=lambda: box.append(SparseCholesky(K, backend="superlu", block=3)))
        t.start()
        t.join()
        assert np.abs(K @ box[0].solve(b) - b).max() < 1e-8
        box.clear()
        gc.collect()

    factor_in_a_thread()
    before = _malloc_in_use()
    for _ in range(4):
        factor_in_a_thread()
    assert (_malloc_in_use() - before) / 2**20 < 40


def test_a_process_that_factored_with_superlu_exits_cleanly():
    # A SuperLU factor still alive at exit was freed on the main thread during the interpreter's
    # teardown (its own thread, a daemon, is stopped by then), which SciPy's per-thread register
    # does not survive: the script exited with status 120 after "TypeError: an integer is
    # required" on flushing stdout. Now they are freed on their thread at exit.
    import subprocess
    import sys

    script = ("import numpy as np, scipy.sparse as sp\n"
              "from gttjax.solvers.cholesky import SparseCholesky\n"
              "f = SparseCholesky(sp.eye(100, format='csc') * 2.0, backend='superlu')\n"
              "print(f.solve(np.ones(100))[0])\n")
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, (run.returncode, run.stderr)
    assert run.stdout.strip() == "0.5" and "Exception ignored" not in run.stderr, run.stderr


def test_factorisation_backends_agree_and_are_chosen_as_documented(monkeypatch):
    import scipy.sparse as sp

    from gttjax.errors import GTTError
    from gttjax.solvers import cholesky

    rng = np.random.default_rng(0)
    R = sp.random(300, 300, density=0.02, random_state=1)
    A = (R @ R.T + sp.eye(300)).tocsc()
    B = rng.standard_normal((300, 3))
    solutions = {}
    for backend in cholesky.available_backends():
        F = cholesky.SparseCholesky(A, backend=backend)
        assert F.backend == backend
        solutions[backend] = F.solve(B)
        assert np.abs(A @ solutions[backend] - B).max() < 1e-10 * np.abs(B).max()
        assert F.solve(B[:, 0]).shape == (300,)
    assert "superlu" in solutions  # the permissive default is always there
    monkeypatch.setenv(cholesky.ENV, "superlu")
    assert cholesky.resolve_backend("auto") == "superlu"
    monkeypatch.delenv(cholesky.ENV)
    expected = "cholmod" if "cholmod" in cholesky.available_backends() else "superlu"
    assert cholesky.resolve_backend("auto") == expected
    with pytest.raises(ValueError, match="factorisation backend must be"):
        cholesky.resolve_backend("umfpack")

    def missing(name):
        raise ImportError(f"No module named {name!r}")
    monkeypatch.setattr(cholesky, "_import", missing)
    with pytest.raises(GTTError, match=r'pip install "gttjax\[cholmod\]"'):
        cholesky.resolve_backend("cholmod")
    with pytest.raises(GTTError, match="non-finite"):
        cholesky.SparseCholesky(A * np.nan, backend="superlu")


def test_a_single_precision_preconditioner_factor_is_kept_only_where_it_inverts_its_probe():
    # precision="single": SuperLU factors in float32 (a preconditioner's factor), checked on a
    # probe; where float32 cannot invert the matrix well (condition 1e12) it factors in double.
    import scipy.sparse as sp

    from gttjax.solvers import cholesky

    rng = np.random.default_rng(0)
    R = sp.random(300, 300, density=0.02, random_state=1)
    A = (R @ R.T + sp.eye(300)).tocsc()
    B = rng.standard_normal((300, 3))
    single = cholesky.SparseCholesky(A, backend="superlu", precision="single")
    assert single.precision == "single" and single.probe_error < 1e-4
    X = single.solve(B)
    assert X.dtype == np.float64
    err = np.abs(A @ X - B).max() / np.abs(B).max()
    assert 1e-12 < err < 1e-4  # a float32 solve: good, and not the double one
    Q, _ = np.linalg.qr(rng.standard_normal((60, 60)))
    hard = sp.csc_matrix((Q * np.geomspace(1.0, 1e12, 60)) @ Q.T)
    hard = (hard + hard.T) / 2
    kept = cholesky.SparseCholesky(hard, backend="superlu", precision="single")
    assert kept.precision == "double"
    b = hard @ np.ones(60)
    assert np.abs(kept.solve(b) - 1).max() < 1e-3
    huge = cholesky.SparseCholesky(A * 1e50, backend="superlu", precision="single")  # beyond float32's range
    assert huge.precision == "double"
    for backend in cholesky.available_backends():
        if backend != "superlu":  # CHOLMOD factors in double whatever it is asked
            assert cholesky.SparseCholesky(A, backend=backend, precision="single").precision == "double"
    with pytest.raises(ValueError, match="precision must be"):
        cholesky.SparseCholesky(A, precision="half")


def test_vertex_blocked_matrices_factor_in_nested_dissection_order(monkeypatch):
    # A 3n x 3n matrix of 3-vectors coupled vertex to vertex (coordinate-major): SuperLU factors
    # it in METIS's order of the vertex graph, each vertex's three rows together; the solves
    # are those of the plain factor.
    import builtins

    import scipy.sparse as sp

    from gttjax.solvers import cholesky

    n = 2500
    L = sp.diags([-1.0, 2.0, -1.0], [-1, 0, 1], shape=(50, 50))
    G = (sp.kron(L, sp.eye(50)) + sp.kron(sp.eye(50), L)).tocsc()  # a 50 x 50 grid's Laplacian
    rng = np.random.default_rng(2)
    C = rng.standard_normal((3, 3))
    A = (sp.kron(C @ C.T + 3 * np.eye(3), G) + sp.eye(3 * n)).tocsc()
    order = cholesky.nested_dissection(A, block=3)
    assert np.array_equal(np.sort(order), np.arange(3 * n))
    assert np.array_equal(order.reshape(n, 3) % n, np.repeat(order[::3, None] % n, 3, axis=1))  # vertex by vertex
    assert np.array_equal(order, cholesky.nested_dissection(A, block=3))  # deterministic
    assert cholesky.nested_dissection(A, block=1) is None
    B = rng.standard_normal((3 * n, 2))
    nd = cholesky.SparseCholesky(A, backend="superlu", block=3)
    plain = cholesky.SparseCholesky(A, backend="superlu")
    assert nd._perm is not None and plain._perm is None
    X = nd.solve(B)
    assert np.abs(A @ X - B).max() < 1e-10 * np.abs(B).max()
    assert np.abs(X - plain.solve(B)).max() < 1e-10 * np.abs(X).max()
    real_import = builtins.__import__

    def no_pymetis(name, *args, **kwargs):
        if name == "pymetis":
            raise ImportError("No module named 'pymetis'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_pymetis)
    assert cholesky.nested_dissection(A, block=3) is None  # SuperLU's own order then
    X2 = cholesky.SparseCholesky(A, backend="superlu", block=3).solve(B)
    assert np.abs(X2 - X).max() < 1e-10 * np.abs(X).max()


def test_large_scalar_matrices_factor_in_nested_dissection_order_with_superlu_only(monkeypatch):
    # The flat-texture matrix of a large texture (a scalar matrix, one row per vertex): SuperLU
    # factors it in METIS's order of its graph from ND_MIN_SCALAR_ROWS rows on, in its own
    # below; CHOLMOD orders it itself. The solves are those of the factor in SuperLU's order.
    # (The threshold lowered to 20k rows, so that a 150 x 150 grid crosses it.)
    import scipy.sparse as sp

    from gttjax.solvers import cholesky

    monkeypatch.setattr(cholesky, "ND_MIN_SCALAR_ROWS", 20000)

    k = 150
    L = sp.diags([-1.0, 2.0, -1.0], [-1, 0, 1], shape=(k, k))
    G = sp.kron(L, sp.eye(k)) + sp.kron(sp.eye(k), L)  # a 150 x 150 grid's Laplacian
    A = (G @ G + 0.1 * sp.eye(k * k)).tocsc()  # a 2-ring stencil, as (I - W)ᵀ(I - W)
    assert A.shape[0] >= cholesky.ND_MIN_SCALAR_ROWS
    order = cholesky.nested_dissection(A)
    assert np.array_equal(np.sort(order), np.arange(k * k))
    assert np.array_equal(order, cholesky.nested_dissection(A, block=1))  # deterministic, the default block
    small = sp.csc_matrix(A[: cholesky.ND_MIN_SCALAR_ROWS - 1, : cholesky.ND_MIN_SCALAR_ROWS - 1])
    assert cholesky.nested_dissection(small) is None
    B = np.random.default_rng(4).standard_normal((k * k, 3))
    nd = cholesky.SparseCholesky(A, backend="superlu")
    assert np.array_equal(nd._perm, order)
    assert cholesky.SparseCholesky(small, backend="superlu")._perm is None
    X = nd.solve(B)
    assert np.abs(A @ X - B).max() < 1e-9 * np.abs(B).max()
    if "cholmod" in cholesky.available_backends():
        assert np.abs(cholesky.SparseCholesky(A, backend="cholmod").solve(B) - X).max() < 1e-9 * np.abs(X).max()


@pytest.mark.parametrize("precision", ["double", "single"])
def test_a_refactored_factor_is_the_fresh_factor_of_its_matrix_and_consumes_the_old_one(precision):
    # A preconditioner refresh factors a matrix of one pattern again: refactored() reuses the
    # analysis (CHOLMOD's symbolic factor, refilled in place; SuperLU's nested-dissection
    # order) and must give the very factor a fresh SparseCholesky gives, bit for bit.
    import weakref

    import scipy.sparse as sp

    from gttjax.errors import GTTError
    from gttjax.solvers import cholesky

    L = sp.diags([-1.0, 2.0, -1.0], [-1, 0, 1], shape=(30, 30))
    G = (sp.kron(L, sp.eye(30)) + sp.kron(sp.eye(30), L)).tocsc()  # a 30 x 30 grid: 2700 rows
    rng = np.random.default_rng(3)

    def matrix(seed):
        C = np.random.default_rng(seed).standard_normal((3, 3))
        return (sp.kron(C @ C.T + 3 * np.eye(3), G) + sp.eye(3 * G.shape[0])).tocsc()

    A, A2 = matrix(0), matrix(1)
    B = rng.standard_normal((A.shape[0], 2))
    real_splu = cholesky._owned_splu
    for backend in cholesky.available_backends():
        old = cholesky.SparseCholesky(A, backend=backend, precision=precision, block=3)
        if backend == "superlu":
            # SuperLU's old factor is freed before the new one is made (two are never held).
            gone = weakref.ref(old._f)
            alive_at_factor = []

            def spy(M, **options):
                alive_at_factor.append(gone() is not None)
                return real_splu(M, **options)

            cholesky._owned_splu = spy
        try:
            new = old.refactored(A2, precision=precision, block=3)
        finally:
            cholesky._owned_splu = real_splu
        if backend == "superlu":
            assert alive_at_factor and not any(alive_at_factor)
        fresh = cholesky.SparseCholesky(A2, backend=backend, precision=precision, block=3)
        assert new.reused and not fresh.reused and new.backend == backend
        assert new.precision == fresh.precision
        assert np.array_equal(new.solve(B), fresh.solve(B)), backend  # bit for bit
        assert np.abs(A2 @ new.solve(B) - B).max() < (1e-4 if new.precision == "single" else 1e-10) * np.abs(B).max()
        with pytest.raises(GTTError, match="consumed"):
            old.solve(B)
        # Another pattern (a coupling dropped): a fresh factorisation, correct.
        D = (A2 + sp.diags(np.ones(A2.shape[0] - 1), 1) * 0.1 + sp.diags(np.ones(A2.shape[0] - 1), -1) * 0.1).tocsc()
        other = new.refactored(D, precision=precision, block=3)
        assert not other.reused
        assert np.abs(D @ other.solve(B) - B).max() < (1e-4 if other.precision == "single" else 1e-10) * np.abs(B).max()
        # A matrix given with unsorted indices and duplicates has the same pattern, once canonical.
        C = sp.coo_matrix(A)
        dup = sp.csc_matrix((np.concatenate([0.5 * C.data, 0.5 * C.data]),
                             (np.concatenate([C.row, C.row]), np.concatenate([C.col, C.col]))), shape=A.shape)
        again = cholesky.SparseCholesky(A, backend=backend, precision=precision, block=3).refactored(dup, precision,
                                                                                                     block=3)
        assert again.reused
        assert np.abs(A @ again.solve(B) - B).max() < (1e-4 if again.precision == "single" else 1e-10) * np.abs(B).max()


def test_refreshes_reuse_the_analysis_of_the_factor_they_replace_and_give_the_same_solve(monkeypatch):
    # A rough solve refreshes its preconditioner several times; every refresh after the first
    # refactors the factor it replaces (the pinned flat-texture factor is never touched), and
    # the solve is the one fresh factorisations give, bit for bit.
    from gttjax.solvers import cholesky, preconditioner

    prob = _rough_cylinder(32, 0.3)  # steep gravel: 2 refreshes within 20 iterations
    calls = []
    real = cholesky.SparseCholesky.refactored

    def spy(self, A, *args, **kwargs):
        out = real(self, A, *args, **kwargs)
        calls.append(out.reused)
        return out

    monkeypatch.setattr(cholesky.SparseCholesky, "refactored", spy)
    held = set(preconditioner._factors)
    reused = solve_mve(prob, tol=1e-8, max_iterations=20)
    refreshes = reused.history["preconditioner_refreshes"]
    assert refreshes >= 2 and calls == [True] * (refreshes - 1)
    assert set(preconditioner._factors) == held  # the last factor released too

    def fresh(self, A, precision="double", block=1):
        self._consume()
        return cholesky.SparseCholesky(A, backend=self.backend, precision=precision, block=block)

    monkeypatch.setattr(cholesky.SparseCholesky, "refactored", fresh)
    plain = solve_mve(prob, tol=1e-8, max_iterations=20)
    assert plain.history["preconditioner_refreshes"] == refreshes
    assert np.array_equal(np.asarray(plain.vertices), np.asarray(reused.vertices))


def test_a_refresh_whose_matrix_does_not_factor_factors_it_shifted(monkeypatch):
    # A Gauss-Newton matrix that is nearly singular at some iterate can meet a non-positive
    # pivot (it ended a transfer with an error from inside the compiled step). The refresh is a
    # preconditioner only: it factors M + μ diag(M) for the first shift that factors, and says
    # so with a FactorizationError only when none does.
    import scipy.sparse as sp

    from gttjax.errors import FactorizationError
    from gttjax.solvers import cholesky, gauss_newton

    L = sp.diags([-1.0, 2.0, -1.0], [-1, 0, 1], shape=(40, 40))
    M = (sp.kron(sp.eye(3), sp.kron(L, sp.eye(40)) + sp.kron(sp.eye(40), L)) + 1e-3 * sp.eye(4800)).tocsc()
    real = cholesky.SparseCholesky.__init__
    seen = []

    def picky(self, A, *args, **kwargs):
        shift = float(A.diagonal()[0] - M.diagonal()[0])
        seen.append(shift)
        if shift <= 0:  # the unshifted matrix "does not factor"
            raise FactorizationError("sparse Cholesky failed: the matrix is not positive definite (7)")
        real(self, A, *args, **kwargs)

    monkeypatch.setattr(cholesky.SparseCholesky, "__init__", picky)
    f = gauss_newton.refresh_factor(M)
    assert len(seen) == 2 and seen[0] == 0 and seen[1] == pytest.approx(1e-10 * M.diagonal()[0])
    b = np.random.default_rng(0).standard_normal(M.shape[0])
    assert np.abs(M @ f.solve(b) - b).max() < 1e-6 * np.abs(b).max()  # the shift is far below M's scale

    def never(self, A, *args, **kwargs):
        raise FactorizationError("sparse Cholesky failed: the matrix is not positive definite (7)")

    monkeypatch.setattr(cholesky.SparseCholesky, "__init__", never)
    with pytest.raises(FactorizationError, match="does not factor even shifted by 0.0001 x its diagonal"):
        gauss_newton.refresh_factor(M)


def test_two_solves_in_two_threads_match_the_solves_one_after_the_other():
    # The preconditioners of jitted solves are named by tokens, not kept in a shared slot.
    import threading

    import jax.numpy as jnp

    from gttjax.differentiable import transfer_solve, transfer_topology

    a, b = cylinder_problem(12, rate=20, seed=1), cylinder_problem(12, rate=20, seed=1, amplitude=0.08)
    topo = transfer_topology(a.F_source, len(a.V_source), a.fixed_ids, a.handle_ids)
    problems = [(a, 1.0), (b, 0.3)]

    def run(P, lam):
        return np.asarray(transfer_solve(topo, jnp.asarray(P.V_source), P.fixed_positions, P.handle_targets, lam))

    serial = [run(P, lam) for P, lam in problems]
    mve = {k: build_problem(P.V_source, P.F_source, P.fixed_ids, P.fixed_positions, P.handle_ids,
                            P.handle_targets, lam=lam) for k, (P, lam) in enumerate(problems)}
    serial_gn = [solve_mve(mve[k], tol=1e-8).vertices for k in range(2)]
    out, out_gn = [None, None], [None, None]

    def worker(k):
        for _ in range(2):
            out[k] = run(*problems[k])
            out_gn[k] = solve_mve(mve[k], tol=1e-8).vertices

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not np.allclose(serial[0], serial[1])
    for k in range(2):
        assert np.array_equal(out[k], serial[k])
        assert np.array_equal(out_gn[k], serial_gn[k])


def test_hessian_solver_of_the_implicit_derivative_refuses_an_unconverged_solve():
    """SymmetricPCG (optimistix.ImplicitAdjoint's linear solver in transfer_solve) solves an SPD
    system, and one that CG cannot finish within max_steps is an error, not a wrong derivative."""
    import jax
    import jax.numpy as jnp
    import lineax as lx

    from gttjax.solvers import preconditioner
    from gttjax.solvers.gauss_newton import SymmetricPCG

    rng = np.random.default_rng(0)
    Q, _ = np.linalg.qr(rng.standard_normal((12, 12)))
    A = Q @ np.diag(np.logspace(0, 4, 12)) @ Q.T  # SPD, condition number 1e4
    b = rng.standard_normal(12)
    op = lx.MatrixLinearOperator(jnp.asarray(A))
    with preconditioner.registered(lambda r: r, 12) as token:  # no preconditioning
        x = lx.linear_solve(op, jnp.asarray(b), SymmetricPCG(rtol=1e-10, max_steps=200, token=token)).value
        assert np.abs(A @ np.asarray(x) - b).max() < 1e-8 * np.abs(b).max()
        with pytest.raises(Exception, match="maximum number of solver steps"):
            jax.block_until_ready(lx.linear_solve(op, jnp.asarray(b), SymmetricPCG(rtol=1e-10, max_steps=3,
                                                                                  token=token)).value)


def test_armijo_gauss_newton_stops_when_the_line_search_finds_no_decrease():
    """A model that points uphill (here a Jacobian with the wrong sign) never passes Armijo's
    test: ArmijoGaussNewton stops after max_backtracks halvings with nonlinear_divergence at
    the last accepted point, instead of halving on until max_steps."""
    import jax
    import jax.numpy as jnp
    import lineax as lx
    import optimistix as optx

    from gttjax.solvers.gauss_newton import ArmijoGaussNewton

    @jax.custom_jvp
    def residual(y):
        return y ** 3 + y

    @residual.defjvp
    def _wrong_sign(primals, tangents):
        (y,), (dy,) = primals, tangents
        return residual(y), -(3 * y ** 2 + 1) * dy

    solver = ArmijoGaussNewton(rtol=1e-8, atol=1e-8, descent=optx.NewtonDescent(linear_solver=lx.AutoLinearSolver(
        well_posed=True)))
    y0 = jnp.array([0.5, -1.0, 2.0])
    sol = optx.least_squares(lambda y, _: residual(y), solver, y0, max_steps=200, throw=False)
    assert sol.result == optx.RESULTS.nonlinear_divergence
    assert int(sol.stats["num_steps"]) <= 32  # the first (accepting) step and 30 halvings
    assert np.array_equal(np.asarray(sol.value), np.asarray(y0))


def test_energy_test_of_the_optimistix_descent_skips_the_solve_once_the_energy_stops_falling():
    # InexactNewtonDescent(etol): at an accepted point whose step lowered E = ½||r||² by at
    # most etol relative, a zero step and the stop flag instead of a linear solve (optimistix's
    # Cauchy test alone kept stepping at the round-off floor: 16 steps for 3 on the 300² map,
    # benchmarks/solvers.py); a real decrease gets the Newton step.
    import jax.numpy as jnp
    import lineax as lx
    import optimistix as optx

    from gttjax.solvers.gauss_newton import InexactNewtonDescent

    descent = InexactNewtonDescent(linear_solver=lx.AutoLinearSolver(well_posed=False), etol=1e-6)
    y = jnp.array([1.0, 2.0])
    jac = lx.MatrixLinearOperator(jnp.eye(2))

    def at(residual):
        return optx.FunctionInfo.ResidualJac(jnp.asarray(residual), jac)

    first = descent.query(y, at([1.0, 1.0]), descent.init(y, None))
    assert not bool(first.small) and float(first.energy) == 1.0  # nothing to compare with yet
    stalled = descent.query(y, at([1.0, 1.0 - 1e-9]), first)
    assert bool(stalled.small) and np.all(np.asarray(stalled.newton) == 0.0)
    falling = descent.query(y, at([0.5, 0.5]), first)
    assert not bool(falling.small)
    np.testing.assert_allclose(np.asarray(falling.newton), [0.5, 0.5])


def test_cg_goes_on_past_a_loose_tolerance_while_within_min_steps():
    # pcg(min_steps, min_rtol): an inexact-Newton solve stops at rtol, except within its first
    # min_steps iterations, where it goes on down to min_rtol (cheap when the preconditioner is
    # good). Here: a 40 x 40 SPD system, Jacobi-preconditioned.
    import jax.numpy as jnp

    from gttjax.solvers.cg import pcg

    rng = np.random.default_rng(0)
    Q, _ = np.linalg.qr(rng.standard_normal((40, 40)))
    A = jnp.asarray(Q @ np.diag(np.linspace(1, 3, 40)) @ Q.T)
    b = jnp.asarray(rng.standard_normal(40))
    d = jnp.diag(A)

    def solve(**kw):
        x, r, k = pcg(lambda v: A @ v, b, lambda v: v / d, 0.1, 100, **kw)
        return float(r / jnp.linalg.norm(b)), int(k)

    loose, k_loose = solve()
    assert 1e-2 < loose <= 0.1 and k_loose <= 3
    tight, k_tight = solve(min_steps=30, min_rtol=1e-6)
    assert tight <= 1e-6 and k_loose < k_tight <= 30
    capped, k_capped = solve(min_steps=4, min_rtol=1e-12)  # min_rtol out of reach: stops at min_steps
    assert k_capped == 4 and capped < loose


@eqx.filter_jit
def _query(descent, fn, y, system, state):
    """``descent.query`` at ``y``, compiled as the solver compiles it (called eagerly, each of
    its conds and loops compiles on its own, and again at the next call)."""
    r, lin, _ = jax.linearize(lambda v: fn(v, system), y, has_aux=True)
    info = optx.FunctionInfo.ResidualJac(r, lx.FunctionLinearOperator(lin, jax.eval_shape(lambda: y)))
    return descent.query(y, info, state)


@pytest.mark.parametrize("eager", [True, False])
def test_after_a_failed_accurate_solve_later_accurate_solves_factor_first(eager):
    # An accurate solve (a stopping test awaits confirmation) that CG cannot finish with the
    # factor it has factors again and solves once more; the CG iterations of both attempts are
    # counted. From then on every accurate solve factors first (on the fold barrier each failed
    # CG run cost more than the factorisation: Fertility at 1.15M vertices, 128² gravel); with
    # eager_refresh=False the next one tries the older factor again first.
    import dataclasses

    import jax.numpy as jnp

    from gttjax.models import initial_guess, mve_model
    from gttjax.solvers import gauss_newton as gn
    from gttjax.solvers import preconditioner

    prob = _rough_cylinder(32, 0.3)
    model = mve_model(prob)
    system = model.system
    y0 = jnp.asarray(prob.layout.pad_unknowns(initial_guess(model, "linearized")))
    fn = gn.residual_with_block_jvp("full", "analytic")

    cap = 8  # 2 refresh_after: an accurate attempt's CG budget before it factors again
    with preconditioner.registered(model.lls.factor.solve, prob.n_unknown) as token:
        opt = gn.make_solver("gn", tol=1e-8, length=1.0, token=token, system=system,
                             colours=prob.layout.column_colours, refresh_after=cap // 2)
        descent = dataclasses.replace(opt.descent, eager_refresh=eager)
        state = eqx.tree_at(lambda s: s.accurate, descent.init(y0, None), jnp.array(True))
        first = _query(descent, fn, y0, system, state)
        # The flat-texture factor cannot reach accurate_rtol in `cap` iterations on this steep gravel.
        assert int(first.refreshes) == 1 and int(first.cg_steps) > cap
        assert bool(first.eager) == eager and bool(first.refresh) == eager
        y1 = y0 - 0.5 * first.newton
        second = _query(descent, fn, y1, system, first)
        assert int(second.refreshes) == 2
        if eager:
            assert int(second.cg_steps) <= cap  # factored first: one attempt, no failed one
        else:
            assert int(second.cg_steps) > cap  # the older factor was tried again, and failed
        for t in (int(first.token), int(second.token)):
            preconditioner.discard(t)


@pytest.mark.parametrize("predict", [True, False])
def test_an_accurate_solve_that_the_factor_in_use_would_fail_factors_first(predict, monkeypatch):
    # The rate of the last solve with a factor (log of its relative residual per CG iteration)
    # predicts how many iterations an accurate solve with it needs. Where that is more than the
    # accurate budget (2 refresh_after), the solve factors first instead of paying for a failed
    # CG run and then factoring anyway (benchmarks/pipeline.py, Spot with 200² gravel: 60 failed
    # iterations, a fifth of the transfer). With the prediction off, the same query fails first.
    import dataclasses

    import jax.numpy as jnp

    from gttjax.models import initial_guess, mve_model
    from gttjax.solvers import gauss_newton as gn
    from gttjax.solvers import preconditioner

    if not predict:
        monkeypatch.setattr(gn, "PREDICTED_FAILURE", 1e9)
    prob = _rough_cylinder(32, 0.3)
    model = mve_model(prob)
    system = model.system
    y0 = jnp.asarray(prob.layout.pad_unknowns(initial_guess(model, "linearized")))
    fn = gn.residual_with_block_jvp("full", "analytic")

    cap = 8  # 2 refresh_after
    with preconditioner.registered(model.lls.factor.solve, prob.n_unknown) as token:
        opt = gn.make_solver("gn", tol=1e-8, length=1.0, token=token, system=system,
                             colours=prob.layout.column_colours, refresh_after=cap // 2)
        descent = dataclasses.replace(opt.descent, eager_refresh=False)
        inexact = _query(descent, fn, y0, system, descent.init(y0, None))
        # The inexact solve (the forcing term's rtol, the flat-texture factor) measured its rate.
        assert int(inexact.refreshes) == 0 and float(inexact.rate) < 0
        assert np.log(descent.accurate_rtol) / float(inexact.rate) > cap  # a predicted failure
        state = eqx.tree_at(lambda s: (s.accurate, s.refresh), inexact, (jnp.array(True), jnp.array(False)))
        accurate = _query(descent, fn, y0, system, state)
        assert int(accurate.refreshes) == 1
        if predict:
            assert int(accurate.cg_steps) <= cap  # factored first: one attempt, no failed one
        else:
            assert int(accurate.cg_steps) > cap  # the flat factor was tried first, and failed
        # Either way the step is the accurate one.
        assert bool(accurate.exact_enough)
        preconditioner.discard(int(accurate.token))


def test_a_test_that_no_accurate_solve_can_confirm_ends_the_solve_unconfirmed(monkeypatch):
    # A preconditioner too poor for CG to reach confirm_rtol even with a fresh factor (here the
    # refresh factors only the Gauss-Newton matrix's diagonal): at the minimiser the energy test
    # is met at every point but never confirmed. Before, the solve went on factoring at every
    # point (until the line search found no decrease, or max_iterations); it now stops after
    # UNCONFIRMED_POINTS such points and says it did not converge ("unconfirmed"), at the energy
    # of a good solve.
    from gttjax.solvers import gauss_newton as gn

    prob = _rough_cylinder(16, 0.3)
    good = solve_mve(prob, tol=1e-8)
    assert good.converged and good.history["preconditioner_refreshes"] >= 1
    # Per move, the history says which moves' linear solves factored (they add up to the count).
    assert len(good.history["factorizations"]) == good.iterations
    assert sum(good.history["factorizations"]) == good.history["preconditioner_refreshes"]

    class Jacobi:
        def __init__(self, M):
            self.d = M.diagonal()

        def solve(self, B):
            return B / self.d[:, None]

    monkeypatch.setattr(gn, "refresh_factor", lambda M, replaced=None, precision="double": Jacobi(sp.csr_matrix(M)))
    poor = solve_mve(prob, tol=1e-8, max_iterations=30)
    assert not poor.converged and poor.reason == "unconfirmed"
    assert poor.iterations < 30
    assert abs(poor.energy - good.energy) <= 1e-6 * good.energy
    # Off (a limit out of reach), the same solve goes on factoring at every point until the
    # iteration limit (measured, SuperLU: 30 moves and 24 refreshes against 16 and 9) or until
    # the line search finds no decrease, and says no more than that.
    monkeypatch.setattr(gn, "UNCONFIRMED_POINTS", 10**9)
    crawl = solve_mve(prob, tol=1e-8, max_iterations=30)
    assert crawl.reason in ("line_search", "max_iterations") and not crawl.converged
    assert crawl.iterations > poor.iterations
    assert crawl.history["preconditioner_refreshes"] > poor.history["preconditioner_refreshes"]
    # (stopped by its iteration limit, it had also factored for the step it then did not take)
    assert sum(crawl.history["factorizations"]) <= crawl.history["preconditioner_refreshes"]


def test_a_refresh_that_would_not_fit_in_memory_is_refused_and_the_solve_still_converges(monkeypatch):
    # The 3n x 3n factor of a preconditioner refresh needs memory; when it would not fit, the
    # host refuses it (hands the factor in use back) and the solve goes on with more CG.
    from gttjax.solvers import gauss_newton, preconditioner

    prob = _rough_cylinder(amplitude=0.08)
    refreshed = solve_mve(prob, tol=1e-8)
    assert refreshed.converged and refreshed.history["preconditioner_refreshes"] >= 1
    monkeypatch.setattr(gauss_newton, "REFRESH_BYTES_PER_NONZERO", 1e30)
    held = set(preconditioner._factors)
    refused = solve_mve(prob, tol=1e-8)
    assert refused.converged, refused.reason
    assert refused.history["preconditioner_refreshes"] == 0 and not any(refused.history["factorizations"])
    assert max(refused.history["cg_iterations"]) > 60  # CG had its full budget, not the refresh's
    assert abs(refused.energy - refreshed.energy) <= 1e-8 * refreshed.energy
    assert set(preconditioner._factors) == held  # no factor left behind


@pytest.mark.parametrize("shift", [0.0, 1000.0])
def test_a_start_at_an_exact_minimiser_stops_at_once_as_exact(small, shift):
    # Handles and boundary at the source's own places: the source is a zero of the energy and
    # the solve starts there (a flat texture on a plane). Round-off is not something to
    # iterate on, wherever the mesh sits in space.
    P, _ = small
    V = P.V_source + shift
    prob = build_problem(V, P.F_source, P.fixed_ids, V[P.fixed_ids], P.handle_ids, V[P.handle_ids], lam=1.0)
    res = solve_mve(prob, init="source", tol=1e-10, max_iterations=50)
    assert res.converged and res.reason == "exact", (res.reason, res.history["energy"])
    assert res.iterations <= 1
    assert np.abs(res.vertices - V[prob.layout.unknown_ids]).max() < 1e-9 * (1.0 + shift)
