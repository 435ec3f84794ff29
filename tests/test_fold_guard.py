"""The fold guard of GTT-MVE: a barrier on each face's signed area along the base normal."""

from __future__ import annotations

import dataclasses
import sys
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import gttjax
from gttjax.errors import ArgumentError
from gttjax.examples import cylinder_problem
from gttjax.geometry import geodesic_disk_patch
from gttjax.models import FoldGuard, branch_points, build_problem, folded_faces, mve_model, solve_mve
from gttjax.pipeline import transfer
from gttjax.cli import data_path
from gttjax.pipeline.texture import read_heightmap
from gttjax.pipeline.transfer import QualityWarning
from gttjax.quality import face_normals
from gttjax.solvers import mve_system as mv
from gttjax.solvers.gauss_newton import gauss_newton_matrix

from .conftest import DATA


@pytest.fixture(scope="module")
def guarded():
    """A cylinder problem guarded against the exact surface's face normals, at a perturbed
    iterate where the barrier is active on many faces (threshold 0.95 of the source area)."""
    P = cylinder_problem(24, rate=20)
    prob = build_problem(P.V_source, P.F_source, P.fixed_ids, P.fixed_positions, P.handle_ids, P.handle_targets)
    guard = FoldGuard(face_normals(P.exact, P.F_source), np.array([0.0, 0.0, 1.0]), threshold=0.95)
    prob = dataclasses.replace(prob, guard=guard)
    model = mve_model(prob)
    rng = np.random.default_rng(3)
    x = P.exact[prob.layout.unknown_ids] + 0.004 * rng.standard_normal((prob.n_unknown, 3))
    return prob, model.system, jnp.asarray(prob.layout.pad_unknowns(x))


def _barrier(x, system):
    return mv.barrier_residual(mv.full_vertices(x, system), system.barrier)


# Compiled once (module level): eager JAX ops on these shapes take seconds.
_barrier_jvp = jax.jit(lambda x, system, v: jax.jvp(lambda y: _barrier(y, system), (x,), (v,)))
_barrier_vjp = jax.jit(lambda x, system, u: jax.vjp(lambda y: _barrier(y, system), x)[1](u)[0])
_energy_grad = jax.jit(jax.grad(lambda y, system: sum(mv.energy_terms(y, system))))


def test_barrier_is_active_and_finite_at_the_test_iterate(guarded):
    prob, system, x = guarded
    q = np.asarray(_barrier(x, system))
    assert (q > 0).sum() > 10 and np.isfinite(q).all()
    assert folded_faces(prob, np.asarray(x)[: prob.n_unknown]).size == 0


def test_face_jacobian_products_match_jvp_and_vjp(guarded):
    prob, system, x = guarded
    lin, grad, (R, G, B) = mv.linearize_jit(x, system, jacobian="full")
    rng = np.random.default_rng(5)
    v = np.zeros(x.shape)
    v[: prob.n_unknown] = rng.standard_normal((prob.n_unknown, 3))
    v = jnp.asarray(v)
    q, jvp = _barrier_jvp(x, system, v)
    u = jnp.asarray(rng.standard_normal(q.shape))
    vjp = _barrier_vjp(x, system, u)
    np.testing.assert_allclose(lin.Jq.mv(v), jvp, rtol=1e-12, atol=1e-12 * float(jnp.abs(jvp).max()))
    np.testing.assert_allclose(lin.Jq.rmv(u, x.shape[0]), vjp, rtol=1e-12, atol=1e-12 * float(jnp.abs(vjp).max()))
    # The gradient of the whole energy includes the barrier's, and B is ½||q||².
    total = _energy_grad(x, system)
    np.testing.assert_allclose(grad, total, atol=1e-10 * float(jnp.abs(total).max()))
    assert float(B) == pytest.approx(0.5 * float(jnp.sum(q * q)), rel=1e-12) and float(B) > 0


def test_assembled_gauss_newton_matrix_includes_the_barrier(guarded):
    prob, system, x = guarded
    n = prob.n_unknown
    lin = mv.linearize_jit(x, system, jacobian="full")[0]
    M = gauss_newton_matrix(lin, n)
    v = np.random.default_rng(6).standard_normal((n, 3))
    ours = np.asarray(lin.matvec(jnp.asarray(prob.layout.pad_unknowns(v))))[:n]
    np.testing.assert_allclose((M @ v.T.ravel()).reshape(3, n).T, ours, atol=1e-11 * np.abs(ours).max())
    without = dataclasses.replace(lin, Jq=dataclasses.replace(lin.Jq, grads=jnp.zeros_like(lin.Jq.grads)))
    assert np.abs(np.asarray(without.matvec(jnp.asarray(prob.layout.pad_unknowns(v))))[:n] - ours).max() > 0


_barrier_model = jax.jit(lambda x, system: mv.barrier_model(mv.full_vertices(x, system), system.barrier))
_fold_jvp = jax.jit(lambda x, system, v: jax.jvp(
    lambda y: mv.fold_measure(mv.full_vertices(y, system), system.barrier), (x,), (v,)))


def test_barrier_model_has_the_curvature_that_gauss_newton_leaves_out(guarded):
    # A careful step's model of each guarded face's term φ(d) = ½ q(d)²: the fold measure and
    # its gradient, and the part of φ'' that the linearised q misses (φ'' = q'² + q q''), so
    # that the Gauss-Newton rows (q' ∇d) plus it make the whole curvature of φ along ∇d.
    prob, system, x = guarded
    bm = _barrier_model(x, system)
    b = system.barrier
    v = np.zeros(x.shape)
    v[: prob.n_unknown] = np.random.default_rng(7).standard_normal((prob.n_unknown, 3))
    v = jnp.asarray(v)
    d, dd = _fold_jvp(x, system, v)
    np.testing.assert_array_equal(bm.d, d)
    np.testing.assert_allclose(bm.grad_d.mv(v), dd, rtol=1e-12, atol=1e-12 * float(jnp.abs(dd).max()))
    w, t = float(b.weight), float(b.threshold)
    active = np.asarray(b.mask & ~b.soft & (d < t) & (d > 0))
    assert active.sum() > 10 and np.all(np.asarray(bm.hard)[np.asarray(b.mask & ~b.soft)])

    def phi(s):
        return 0.5 * (w * (t / s - 1.0)) ** 2

    curvature = jax.vmap(jax.grad(jax.grad(phi)))(d)
    gauss_newton = (w * t / d**2) ** 2  # q'(d)²: the Jacobian rows q' ∇d squared
    Jq = mv.linearize_jit(x, system, jacobian="full")[0].Jq
    np.testing.assert_allclose(np.asarray(Jq.mv(v))[active],
                               (-(w * t / d**2) * dd)[active], rtol=1e-10)
    missing = np.asarray(bm.missing)
    np.testing.assert_allclose((gauss_newton + missing)[active], np.asarray(curvature)[active], rtol=1e-12)
    np.testing.assert_allclose(np.asarray(mv.barrier_curvature(d, b))[active], np.asarray(curvature)[active],
                               rtol=1e-12)
    assert np.all(missing[active] > 0) and np.all(missing[~active] == 0)


def test_normal_cg_adds_the_careful_steps_term_only_where_asked():
    # NormalPCG with extra = (G, e, on) solves (AᵀA + Gᵀ diag(e) G) x = Aᵀb when on, and the
    # plain normal equations, bit for bit as without it, when off.
    import lineax as lx

    from gttjax.jacobians.operator import FaceJacobian
    from gttjax.solvers import preconditioner
    from gttjax.solvers.gauss_newton import NormalPCG

    rng = np.random.default_rng(8)
    n, m = 6, 30
    A = rng.standard_normal((m, 3 * n))
    b = jnp.asarray(rng.standard_normal(m))
    op = lx.FunctionLinearOperator(lambda y: jnp.asarray(A) @ y.ravel(), jax.ShapeDtypeStruct((n, 3), jnp.float64))
    faces = jnp.asarray([[0, 1, 2], [2, 3, 4], [1, 4, 5], [5, 0, 3]])
    G = FaceJacobian(jnp.asarray(rng.standard_normal((4, 3, 3))), faces)
    e = jnp.asarray([3.0, 0.0, 50.0, 0.5])
    Gd = np.zeros((4, 3 * n))
    for f in range(4):
        for c in range(3):
            Gd[f, 3 * int(faces[f, c]):3 * int(faces[f, c]) + 3] = np.asarray(G.grads[f, c])
    with preconditioner.registered(lambda r: r, n) as token:
        plain = NormalPCG(rtol=1e-13, max_steps=200, token=token)
        x0 = lx.linear_solve(op, b, plain).value
        x_off = lx.linear_solve(op, b, NormalPCG(rtol=1e-13, max_steps=200, token=token,
                                                 extra=(G, e, jnp.array(False)))).value
        x_on = lx.linear_solve(op, b, NormalPCG(rtol=1e-13, max_steps=200, token=token,
                                                extra=(G, e, jnp.array(True)))).value
    np.testing.assert_array_equal(x_off, x0)
    want = np.linalg.solve(A.T @ A + Gd.T @ np.diag(np.asarray(e)) @ Gd, A.T @ np.asarray(b))
    np.testing.assert_allclose(np.asarray(x_on).ravel(), want, rtol=1e-9, atol=1e-11)
    assert np.abs(np.asarray(x_on) - np.asarray(x0)).max() > 1e-3


def test_a_folded_face_makes_the_energy_infinite_and_a_folded_start_is_refused(guarded):
    prob, system, x = guarded
    L = prob.layout
    f = next(f for f in prob.faces if (L.to_local[f] < prob.n_unknown).any())
    i = next(int(i) for i in f if L.to_local[i] < prob.n_unknown)
    V = prob.full_vertices(np.asarray(x)[: prob.n_unknown])
    # Push one unknown corner through the opposite edge: the face turns over.
    X = np.asarray(x).copy()
    X[L.to_local[i]] = V[i] + 3 * (V[f].mean(axis=0) - V[i])
    X = jnp.asarray(X)
    assert folded_faces(prob, np.asarray(X)[: prob.n_unknown]).size > 0
    assert not np.isfinite(float(mv.energy_terms(X, system)[2]))
    with pytest.raises(ArgumentError, match="folds"):
        solve_mve(prob, init=np.asarray(X)[: prob.n_unknown])
    # Without the guard the paper's energy is finite there.
    plain = mve_model(dataclasses.replace(prob, guard=None)).system
    assert np.isfinite(sum(float(e) for e in mv.energy_terms(X, plain)))


def test_guard_arguments_are_checked(guarded):
    prob, _, _ = guarded
    m = prob.faces.shape[0]
    for bad, match in ((FoldGuard(np.ones((m - 1, 3)), np.array([0, 0, 1.0])), "normals"),
                       (FoldGuard(np.ones((m, 3)), np.array([0, 0, 0.0])), "source_normal"),
                       (FoldGuard(np.ones((m, 3)), np.array([0, 0, 1.0]), threshold=1.5), "threshold"),
                       (FoldGuard(np.ones((m, 3)), np.array([0, 0, 1.0]), soft=np.zeros(3, bool)), "soft")):
        with pytest.raises(ArgumentError, match=match):
            mve_model(dataclasses.replace(prob, guard=bad))


@pytest.fixture(scope="module")
def bunny_back():
    V, F = gttjax.load_mesh(DATA / "bunny.off")
    # The geodesic disk as selected, its sharp boundary corners kept (smooth=False): at them
    # the paper's energy folds faces here, which the guard has to remove (on the smoothed
    # patch it folds none at 48²).
    patch = geodesic_disk_patch(V, F, 3310, 0.2 * np.ptp(V, axis=0).max(), smooth=False)
    return V, F, patch, read_heightmap(data_path("gravel_160.png"))


@pytest.fixture(scope="module")
def bunny_back_guarded(bunny_back):
    # Cut to the plain circle (outline="round"): at the patch's sharpest corner that squeezes one
    # face so that it folds even laid flat by the disk map, the case of the guard's finite
    # penalty. Cut to the corners (the default) no face folds there laid flat.
    V, F, patch, gravel = bunny_back
    return transfer((V, F), patch, gravel, resolution=48, outline="round")


def test_guard_removes_the_folds_of_a_rough_texture_on_a_scan(bunny_back, bunny_back_guarded):
    # The bundled gravel at 5% of the patch diameter on the bunny's back (a scan): the paper's
    # energy alone folds faces (measured: 2 at 48², before the seam relaxation, which the
    # guard's report also counts before); with the guard (the default) there are none. The
    # full displacement start squeezes faces here (the relief exceeds the scan's
    # curvature radius in places), so the guard starts from part of it (measured 0.59); one
    # face folds even laid flat by the disk map and gets the finite penalty.
    V, F, patch, gravel = bunny_back
    with pytest.warns(QualityWarning):
        plain = transfer((V, F), patch, gravel, resolution=48, fold_guard=False, relax_seam=False, outline="round")
    assert plain.quality["flipped_faces"] > 0
    guarded = bunny_back_guarded
    q, g = guarded.quality, guarded.report["fold_guard"]
    assert g["enabled"] and g["used"] and g["unguarded_folds"] == plain.quality["flipped_faces"]
    assert 0 < g["start_relief"] < 1 and g["soft_faces"] >= 1
    # It started from the paper's minimiser, the faces it took below half the threshold on the
    # finite penalty, and that left none folded (no second start was needed).
    assert g["start"] == "paper's minimiser" and g["restart_folds"] == 0 and g["restart_soft_faces"] >= 1
    assert g["restart_branch_points"] == 0
    assert [s["stage"] for s in guarded.report["solves"]][:2] == ["paper's energy", "fold guard"]
    # From here on the barrier itself holds the faces the restart had on the finite penalty:
    # the problem's guard has only the faces folded laid flat soft, as the barrier's own.
    assert int(np.sum(guarded.problem.guard.soft)) == g["soft_faces"]
    assert q["flipped_faces"] == 0 and q["self_intersections"] == 0 and q["ok"], q["problems"]
    assert guarded.report["converged"]
    # The barrier is a small part of the final energy (measured 0.2%): it acts on a few faces.
    assert guarded.solve.history["barrier"][-1] < 1e-2 * guarded.solve.energy
    assert q["relief_gain"] > 0.6


def test_a_restart_that_leaves_a_fold_falls_back_to_the_displacement_start(bunny_back, monkeypatch):
    # The finite penalty that lets the guarded solve start at the paper's minimiser may leave a
    # face folded; then the barrier alone is solved from the displacement mapping. Provoked by
    # giving the restart's guard next to no weight: it stays at the paper's folded minimiser.
    T = sys.modules["gttjax.pipeline.transfer"]
    softened_at = T._softened_at

    def weightless(guarded, x):
        problem, n = softened_at(guarded, x)
        return dataclasses.replace(problem, guard=dataclasses.replace(problem.guard, weight=1e-12)), n

    monkeypatch.setattr(T, "_softened_at", weightless)
    V, F, patch, gravel = bunny_back
    out = transfer((V, F), patch, gravel, resolution=48, outline="round")
    g = out.report["fold_guard"]
    assert g["used"] and g["start"] == "displacement" and g["restart_folds"] > 0
    assert [s["stage"] for s in out.report["solves"]][:3] == ["paper's energy", "fold guard",
                                                             "fold guard, from the displacement"]
    # The barrier's own guard (only the faces folded laid flat are soft) solved it: no fold.
    assert int(np.sum(out.problem.guard.soft)) == g["soft_faces"]
    assert out.quality["flipped_faces"] == 0 and out.quality["self_intersections"] == 0 and out.report["converged"]


def test_branch_points_finds_a_ring_wound_twice_round_its_vertex(guarded):
    # Every face the right way up, yet the ring of one vertex winds twice round it (its eight
    # neighbours laid 90° apart in its tangent plane, twice round): the faces of its two
    # sheets cross, which no face's orientation shows. At the exact surface, none.
    prob, _, _ = guarded
    P = cylinder_problem(24, rate=20)
    x = P.exact[prob.layout.unknown_ids].copy()
    assert branch_points(prob, x).size == 0
    F = prob.faces
    unknown = np.zeros(prob.source.shape[0], bool)
    unknown[prob.layout.unknown_ids] = True
    valence = np.bincount(F.ravel(), minlength=unknown.size)
    fans = [v for v in np.flatnonzero(unknown & (valence == 8))
            if unknown[F[(F == v).any(axis=1)]].all()]
    v = int(fans[len(fans) // 2])
    around = F[(F == v).any(axis=1)]
    nxt = {}
    for f in around:  # each face (v, a, b) in its orientation: a -> b round v
        k = int(np.flatnonzero(f == v)[0])
        nxt[int(f[(k + 1) % 3])] = int(f[(k + 2) % 3])
    ring = [next(iter(nxt))]
    while len(ring) < 8:
        ring.append(nxt[ring[-1]])
    row = {int(u): i for i, u in enumerate(prob.layout.unknown_ids)}
    X = P.exact.copy()
    n = np.mean(face_normals(P.exact, around), axis=0)
    n /= np.linalg.norm(n)
    e1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    r = 0.5 * np.linalg.norm(X[ring[0]] - X[v])
    for i, u in enumerate(ring):
        t = i * 4 * np.pi / 8
        x[row[u]] = X[v] + r * (np.cos(t) * e1 + np.sin(t) * e2)
    Y = X.copy()
    Y[prob.layout.unknown_ids] = x
    cross = np.cross(Y[around[:, 1]] - Y[around[:, 0]], Y[around[:, 2]] - Y[around[:, 0]]) @ n
    assert np.all(cross > 0)  # every face of the fan the right way up
    assert v in branch_points(prob, x)


def test_a_restart_that_leaves_a_ring_wound_twice_falls_back_to_the_displacement_start(bunny_back, monkeypatch):
    # As a fold left by the restart's finite penalty: the barrier alone is then solved from the
    # displacement mapping (provoked: branch_points reports a vertex after the restart).
    T = sys.modules["gttjax.pipeline.transfer"]
    monkeypatch.setattr(T, "branch_points", lambda problem, x: np.array([problem.layout.unknown_ids[0]]))
    V, F, patch, gravel = bunny_back
    out = transfer((V, F), patch, gravel, resolution=48, outline="round")
    g = out.report["fold_guard"]
    assert g["start"] == "displacement" and g["restart_folds"] == 0 and g["restart_branch_points"] == 1
    assert [s["stage"] for s in out.report["solves"]][:3] == ["paper's energy", "fold guard",
                                                             "fold guard, from the displacement"]
    assert out.quality["flipped_faces"] == 0 and out.quality["self_intersections"] == 0


@pytest.mark.parametrize("solver", ["gn", "optimistix-lm"])
def test_optimistix_solvers_do_not_step_through_the_barrier(bunny_back_guarded, solver):
    # optimistix sees only residuals: a folded face must make them infinite (as the energy
    # is), or Levenberg-Marquardt's trust region accepts a step through the barrier (the
    # barrier residual of a folded face is zero; measured: energy infinite from the second
    # step on with bricks on fertility).
    guarded = bunny_back_guarded
    problem, c = guarded.problem, guarded.correspondence
    start = c.displaced(guarded.report["fold_guard"]["start_relief"] * c.offsets)[problem.layout.unknown_ids]
    result = solve_mve(problem, init=start, solver=solver, max_iterations=8)
    assert np.isfinite(result.energy) and result.energy < solve_mve(problem, init=start, max_iterations=0).energy
    assert folded_faces(problem, result.vertices).size == 0


def _assert_careful_steps_follow_the_rule(history, reason):
    # Every careful step came right after a step cut below CUT, and no stop comes right after
    # such a step unless that step was a careful one, and where that careful step was cut below
    # CUT too, the last of CAREFUL_RUN careful steps in a row. (A step cut to CUT itself may
    # count as below it: the descent measures the cut as the length moved over the full step's,
    # which round-off puts on either side of 1/8.)
    from gttjax.solvers.gauss_newton import CAREFUL_RUN, CUT

    assert len(history["careful"]) == len(history["alpha"])
    for k, careful in enumerate(history["careful"]):
        if careful:
            assert k > 0 and history["alpha"][k - 1] <= CUT
    assert history["alpha"][-1] >= CUT or history["careful"][-1]
    if history["alpha"][-1] < CUT and reason in ("step", "energy"):  # (the gradient test counts anywhere)
        run = len(history["careful"]) - max([k for k, c in enumerate(history["careful"]) if not c], default=-1) - 1
        assert run >= CAREFUL_RUN, (run, history["alpha"][-run - 1:])


def test_a_stop_right_after_a_step_cut_far_short_waits_for_a_careful_step():
    # One handle of a guarded cylinder pulled 7 edge lengths along the surface: the faces
    # around it, above the barrier's threshold (where its Gauss-Newton model is flat), would
    # fold at the full step, and the line search cuts step after step far short. The energy
    # test is then met right after a cut step; the rule before stopped there. Now such a stop
    # waits for a careful step (the barrier's whole curvature, faces that would fold
    # stiffened), and the stop comes after it. (Which step meets the test depends on
    # round-off: with 5 or 6 edge lengths some of SuperLU, CHOLMOD and XLA's fusion and loop
    # emitters take no careful step; with 7 all four ways take one.)
    P = cylinder_problem(16, rate=20)
    edge = np.mean(np.linalg.norm(P.exact[P.F_source[:, 0]] - P.exact[P.F_source[:, 1]], axis=1))
    ids = np.asarray(P.handle_ids)
    k = int(np.argmin(np.linalg.norm(P.exact[ids] - P.exact[ids].mean(axis=0), axis=1)))
    targets = np.array(P.handle_targets, dtype=np.float64)
    targets[k, 0] += 7 * edge
    prob = build_problem(P.V_source, P.F_source, P.fixed_ids, P.fixed_positions, P.handle_ids, targets, lam=10.0)
    prob = dataclasses.replace(prob, guard=FoldGuard(face_normals(P.exact, P.F_source), np.array([0.0, 0.0, 1.0])))
    result = solve_mve(prob, init=P.exact[prob.layout.unknown_ids], tol=1e-4, max_iterations=80)
    h = result.history
    assert result.converged and folded_faces(prob, result.vertices).size == 0
    assert len(h["alpha"]) == result.iterations
    assert any(h["careful"]), f"no careful step: this case no longer stops after a cut step (alphas {h['alpha']})"
    _assert_careful_steps_follow_the_rule(h, result.reason)


def test_a_guarded_transfer_with_steps_cut_far_short_ends_at_its_minimum(monkeypatch):
    # Bricks (64²) on the bunny's back, guarded, with SuperLU (the geodesic disk of radius
    # 0.2 x its size around vertex 3310 as smoothed before the smoothing removed spikes of
    # two faces, pinned in tests/data): the line search cuts steps far short here. The rule
    # before stopped on the energy test right after a step cut to 1/64, 1.4e-3 above the
    # minimum that a solve continued from there reaches (measured); now the solve ends at
    # that minimum (measured 1.6e-8 above it with XLA's fusion emitters, where its path takes
    # a careful step, and 5.9e-7 with its loop emitters, where the path needs none).
    from gttjax.geometry.patch import patch_from_faces
    from gttjax.solvers import cholesky
    from gttjax.solvers.gauss_newton import CUT

    monkeypatch.setenv(cholesky.ENV, "superlu")
    V, F = gttjax.load_mesh(DATA / "bunny.off")
    patch = patch_from_faces(F, np.load(DATA / "bunny_back_patch_faces.npy").astype(np.int64))
    bricks = np.load(DATA / "brick_64.npy").astype(np.float64)
    result = transfer((V, F), patch, bricks, resolution=64)
    h, q = result.solve.history, result.quality
    assert result.report["fold_guard"]["used"] and result.report["converged"]
    assert q["flipped_faces"] == 0 and q["self_intersections"] == 0 and q["ok"], q["problems"]
    assert len(h["alpha"]) == result.solve.iterations
    assert min(h["alpha"]) < CUT, "no step cut far short: this case no longer tests the barrier's cuts"
    _assert_careful_steps_follow_the_rule(h, result.solve.reason)
    further = solve_mve(result.problem, init=result.solve.vertices, tol=1e-8, max_iterations=100)
    assert further.converged and further.energy <= result.solve.energy
    assert result.solve.energy - further.energy < 1e-5 * further.energy


def test_careful_steps_leave_a_solve_without_a_guard_as_it_was(monkeypatch):
    # The careful step's machinery is in every compiled Gauss-Newton step, but a problem
    # without a guard never takes one: its solve is the same with it switched off — the same
    # steps and CG iterations, and the same vertices and energies up to the round-off of two
    # compiled programs (bit for bit with XLA's fusion emitters, 1 ulp apart with its loop
    # emitters, which order some sums differently).
    from gttjax.solvers import gauss_newton

    P = cylinder_problem(24, rate=20)
    prob = build_problem(P.V_source, P.F_source, P.fixed_ids, P.fixed_positions, P.handle_ids, P.handle_targets)
    on = solve_mve(prob, tol=1e-8)
    monkeypatch.setattr(gauss_newton, "BARRIER_ROUNDS", 0)
    off = solve_mve(prob, tol=1e-8)
    assert on.converged and not any(on.history["careful"])
    assert on.iterations == off.iterations and on.history["cg_iterations"] == off.history["cg_iterations"]
    np.testing.assert_allclose(on.vertices, off.vertices, rtol=0, atol=1e-13 * np.abs(off.vertices).max())
    np.testing.assert_allclose(on.history["energy"], off.history["energy"], rtol=1e-13)


def test_a_crawl_stop_ends_a_guarded_solve_after_its_run_of_cut_steps():
    # Handle targets that shrink the cylinder to 0.3 of its size pull every face towards a
    # guard (threshold 0.99) that lets none shrink: the line search cuts step after step
    # (the pipeline's crawl, where texture handles hold a displacement mapping that folds).
    # (At half its size the cuts come in shorter runs, which round-off places: with SuperLU
    # and XLA's loop emitters no run of 8 in 40 moves.)
    # With crawl=(8, 1/2) the solve stops, unconverged, at the end of the first run of 8
    # moves each cut to 1/2 or less, on the same path as the solve without it.
    P = cylinder_problem(16, rate=20)
    c = P.exact.mean(axis=0)
    prob = build_problem(P.V_source, P.F_source, P.fixed_ids, P.fixed_positions, P.handle_ids,
                         c + 0.3 * (P.handle_targets - c), lam=10.0)
    prob = dataclasses.replace(prob, guard=FoldGuard(face_normals(P.exact, P.F_source), np.array([0.0, 0.0, 1.0]),
                                                     threshold=0.99))
    start = P.exact[prob.layout.unknown_ids]
    plain = solve_mve(prob, init=start, tol=1e-10, max_iterations=40)
    cut = np.asarray(plain.history["alpha"]) <= 0.5
    runs = [m for m in range(8, cut.size + 1) if cut[m - 8:m].all()]
    assert runs, f"no run of 8 cut moves to stop on (alphas {plain.history['alpha']})"
    crawled = solve_mve(prob, init=start, tol=1e-10, max_iterations=40, crawl=(8, 0.5))
    assert not crawled.converged and crawled.reason == "crawling"
    assert crawled.iterations == runs[0]
    assert crawled.history["energy"] == plain.history["energy"][: runs[0] + 1]
    with pytest.raises(ArgumentError, match="crawl"):
        solve_mve(prob, init=start, crawl=(0, 0.5))


def test_guard_changes_nothing_where_the_papers_energy_does_not_fold():
    # The guard re-solves only when the paper's minimiser folds or crosses: here (the terrain
    # at 2% relief on Spot's demo patch) it does neither, and the result is the paper's, bit
    # for bit.
    from gttjax.cli import DEMO_CENTER, DEMO_RADIUS

    V, F = gttjax.load_mesh(DATA / "spot.obj")
    patch = geodesic_disk_patch(V, F, np.array(DEMO_CENTER), DEMO_RADIUS)
    terrain = np.load(DATA / "jacksboro_dem_256.npy").astype(np.float64)
    a = transfer((V, F), patch, terrain, resolution=32, height=0.02)
    b = transfer((V, F), patch, terrain, resolution=32, height=0.02, fold_guard=False)
    g = a.report["fold_guard"]
    assert g["enabled"] and not g["used"] and g["unguarded_folds"] == 0 and g["unguarded_crossings"] == 0
    np.testing.assert_array_equal(a.vertices, b.vertices)
    assert a.quality["flipped_faces"] == 0 and a.problem.guard is None


_read_blocks = jax.jit(lambda model, x: model.blocks(model.operator(x)))


def test_preconditioner_refresh_reads_the_exact_blocks_off_the_jacobian_operator(guarded):
    # The refresh factors the Gauss-Newton matrix from blocks read off the step's operator by
    # one product per colour and coordinate (no second assembly in the compiled step): every
    # ring block and every active barrier gradient must come out exactly, because the
    # colouring never lets two columns of one colour meet in a row.
    from gttjax.geometry.topology import column_colouring
    from gttjax.solvers.gauss_newton import GaussNewtonModel

    prob, system, x = guarded
    r = system.rings
    colours = column_colouring(r.neighbors, r.mask, r.row_mask)
    n = prob.n_unknown
    nbr, mask = np.asarray(r.neighbors)[:n], np.asarray(r.mask)[:n]
    for i in range(n):  # no vertex shares a colour with a neighbour or a neighbour's neighbour
        ring = [j for j, ok in zip(nbr[i], mask[i]) if ok and j < n]
        near = set(ring) | {k for j in ring for k, ok in zip(nbr[j], mask[j]) if ok and k < n}
        assert colours[i] not in {colours[k] for k in near - {i}}
    assert colours[:n].max() + 1 <= 20  # a greedy distance-2 colouring of a grid: few colours
    model = GaussNewtonModel(system, jnp.asarray(colours), "full", "analytic")
    J, Jq = _read_blocks(model, x)
    lin = mv.linearize_jit(x, system, jacobian="full")[0]
    assert float(jnp.abs(lin.Jq.grads).max()) > 0  # the barrier is active here
    np.testing.assert_array_equal(np.asarray(J.blocks), np.asarray(lin.J.blocks))
    unknown = (np.asarray(Jq.faces) < x.shape[0])[..., None]  # fixed corners carry no column
    np.testing.assert_array_equal(np.where(unknown, np.asarray(Jq.grads), 0.0),
                                  np.where(unknown, np.asarray(lin.Jq.grads), 0.0))


def test_a_fold_guard_that_runs_out_of_steps_lets_go_of_the_texture_handles(monkeypatch):
    # On a teddy disk of radius 0.2 x its size across the crease, 64² gravel, the guarded
    # solve with the texture handles crawled for all 200 steps (197 cut) and ended with a
    # folded face and relief gain 0.21 (a one-off run; 68 s, too slow here): the handles hold
    # the displacement mapping, which folds in a crease. Here the same stop is forced with a
    # small max_iterations on the test crease: the pipeline solves again without the texture
    # handles, from where the guard stopped, and the relief limit goes on from there.
    V, F = gttjax.load_mesh(DATA / "teddy.obj")
    patch = geodesic_disk_patch(V, F, 1149, 0.178 * np.ptp(V, axis=0).max())
    gravel = read_heightmap(data_path("gravel_160.png"))
    # Any relief gain but 1 is outside the matching band here, so that match_relief has to
    # decide whether to act on the stalled solve (from the paper's minimiser the guard's relief
    # is within the default band: measured 0.99 at its 12th step).
    monkeypatch.setattr(sys.modules["gttjax.pipeline.transfer"], "RELIEF_MATCH", 1.0 + 1e-12)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = transfer((V, F), patch, gravel, resolution=36, max_iterations=12)
    solves, L = out.report["solves"], out.report["relief_limit"]
    stages = [s["stage"] for s in solves]
    assert stages[:3] == ["paper's energy", "fold guard", "without texture handles"], stages
    assert solves[1]["reason"] == "max_iterations" and L["texture_handles_dropped"] == "fold guard stalled"
    # Its relief is not the solve's answer: match_relief leaves it alone.
    assert "did not converge" in out.report["match_relief"]["skipped"]
    assert not out.report["match_relief"]["applied"]
    # The guard stays on after the handles go: no face folds, and the one solve without them
    # starts where the guarded one stopped (no fold there either).
    assert out.quality["flipped_faces"] == 0
    assert out.report["fold_guard"]["used"]


def _stalled_cuts_on_the_crease(monkeypatch):
    """The teddy's crease at 28², with relief cuts made negligible (the crossings stay) and four
    pairs of texture faces (rows 0-7 of F_S) said to cross laid flat."""
    T = sys.modules["gttjax.pipeline.transfer"]
    V, F = gttjax.load_mesh(DATA / "teddy.obj")
    patch = geodesic_disk_patch(V, F, 1149, 0.178 * np.ptp(V, axis=0).max())
    monkeypatch.setattr(T, "_flat_crossing_pairs", lambda corr, F_S: np.array([[0, 1], [2, 3], [4, 5], [6, 7]]))
    monkeypatch.setattr(T, "_limited_relief", lambda weights, *args: weights * (1 - 1e-9))
    return T, V, F, patch, read_heightmap(data_path("gravel_160.png"))


def test_relief_limit_stops_when_a_cut_removes_no_crossing_and_the_flat_texture_crosses(monkeypatch):
    # Where the texture crosses itself even laid flat on the base (camelhead 1289 of
    # benchmarks/random_patches.py --seed 9, a mouth slit: 4 pairs), a cut that removes none of
    # the crossings is not followed by more: the gate flags the result, saying why. Provoked on
    # the teddy's crease at 28²: the flat placement's pairs are stubbed to 4, every pair left
    # counted as one of them, and the cut made negligible (the crossings stay).
    T, V, F, patch, gravel = _stalled_cuts_on_the_crease(monkeypatch)
    monkeypatch.setattr(T, "_crossings_left_are_flat", lambda crossing, first, flat: True)
    with pytest.warns(QualityWarning, match="laid flat on the base") as caught:
        out = transfer((V, F), patch, gravel, resolution=28)
    L = out.report["relief_limit"]
    assert L["rounds"] == 1 and L["flat_crossings"] == 4 and "crosses itself at 4" in L["stopped"]
    assert L["remaining_crossings"] >= L["crossings"][0] > 0
    assert [s["stage"] for s in out.report["solves"]][-2:] == ["without texture handles", "relief cut 1"]
    assert not out.quality["ok"] and out.quality["flat_crossings"] == 4
    assert "cutting the relief did not remove them" in str(caught[0].message)


def test_relief_limit_goes_on_cutting_where_the_pairs_left_do_not_cross_laid_flat(monkeypatch):
    # The same stalled cut, but the pairs left are not the ones that cross laid flat: a further
    # cut can still remove them (seed 9's teddy 1076 of benchmarks/random_patches.py: the third
    # cut left 6 of 6 pairs, while laid flat only 3 pairs cross; the fourth cut left none), so the
    # cutting goes on to its last round.
    T, V, F, patch, gravel = _stalled_cuts_on_the_crease(monkeypatch)
    with pytest.warns(QualityWarning, match="intersect"):
        out = transfer((V, F), patch, gravel, resolution=28)
    L = out.report["relief_limit"]
    assert L["rounds"] == T.RELIEF_LIMIT_ROUNDS and L["stopped"] is None and L["flat_crossings"] == 4
    assert L["remaining_crossings"] > 0


def test_crossings_left_are_flat_only_when_every_pair_left_crosses_laid_flat():
    from gttjax.pipeline.transfer import _crossings_left_are_flat

    flat = np.array([[3, 1], [5, 7]])
    first = 100  # the texture's faces are the output's faces 100, 101, ...
    assert _crossings_left_are_flat(np.array([[101, 103], [107, 105]]), first, flat)  # either order
    assert _crossings_left_are_flat(np.array([[105, 107]]), first, flat)
    assert not _crossings_left_are_flat(np.array([[101, 103], [102, 104]]), first, flat)
    assert not _crossings_left_are_flat(np.array([[12, 103]]), first, flat)  # a base face (12)
    assert _crossings_left_are_flat(np.zeros((0, 2), int), first, flat)


def test_relief_limit_removes_the_crossings_of_a_crease_and_says_where():
    # Teddy, a disk across the deep crease where two lobes meet (benchmarks/random_patches.py's
    # vertex 1149): the relief asked (5% of the patch diameter) is deeper than the crease leaves
    # room for, and the offsets of its two sides run into each other (measured at 36²: 97-99
    # crossing pairs of texture faces with CHOLMOD and SuperLU, none folded; at 32² the count
    # depends on the backend, 0 or 37). Halved around the crossings once, the
    # output crosses nothing, and the relief elsewhere stays the one asked.
    V, F = gttjax.load_mesh(DATA / "teddy.obj")
    patch = geodesic_disk_patch(V, F, 1149, 0.178 * np.ptp(V, axis=0).max())
    gravel = read_heightmap(data_path("gravel_160.png"))
    with pytest.warns(QualityWarning, match="intersect"):
        plain = transfer((V, F), patch, gravel, resolution=36, limit_relief=False)
    assert plain.quality["self_intersections"] > 0 and plain.quality["flipped_faces"] == 0
    assert plain.report["relief_limit"]["rounds"] == 0 and plain.quality["relief_limited_vertices"] == 0
    limited = transfer((V, F), patch, gravel, resolution=36)
    q, L = limited.quality, limited.report["relief_limit"]
    assert q["self_intersections"] == 0 and q["flipped_faces"] == 0 and q["ok"], q["problems"]
    # The texture handles (texture_rate, default 5%) hold the displacement mapping, which is what
    # crosses: the limit lets go of them first, then cuts.
    assert L["crossings_before_dropping_texture_handles"] == plain.quality["self_intersections"]
    assert L["enabled"] and L["rounds"] >= 1 and L["crossings"][0] > 0
    assert L["remaining_crossings"] == 0 and L["smallest_factor"] <= 0.5
    # report["solves"]: every solve, in order; the ones before the cuts are the iterations that
    # relief_limit counts, and the last is the result's.
    solves = limited.report["solves"]
    stages = [s["stage"] for s in solves]
    assert stages[0] == "paper's energy" and "without texture handles" in stages
    assert stages[len(stages) - L["rounds"]:] == [f"relief cut {k}" for k in range(1, L["rounds"] + 1)]
    assert [s["iterations"] for s in solves[len(solves) - L["rounds"] - 1:-1]] == L["iterations"]
    assert solves[-1]["iterations"] == limited.report["iterations"]
    assert all(0 <= s["cut_steps"] <= s["iterations"] and 0 <= s["careful_steps"] <= s["iterations"]
               and s["cg_iterations"] > 0 and s["seconds"] > 0 for s in solves)
    # Cut around the crease only (measured: 197 of 905 vertices), the relief as a whole is
    # within 10% of the one asked (measured 0.97 x).
    assert 0 < L["limited_vertices"] == q["relief_limited_vertices"] < 0.6 * limited.report["texture_vertices"]
    assert 0.9 <= q["relief_gain"] <= 1.1
    # The relief's pattern survives the cut: its offsets from the base follow the asked ones
    # about as closely as the unlimited solve's do with the same handles, the patch's alone
    # (measured: the limited solve's correlation 0.53; the unlimited one's with the texture
    # handles, which hold the displacement mapping, 0.62).
    def correlation(result):
        c = result.correspondence
        off = np.sum((result.mesh.vertices[c.output_ids] - c.base_points) * c.base_normals, axis=1)
        return np.corrcoef(off, c.offsets)[0, 1]

    with pytest.warns(QualityWarning, match="intersect"):
        own = transfer((V, F), patch, gravel, resolution=36, limit_relief=False, texture_rate=0)
    assert correlation(limited) > 0.9 * correlation(own)


def test_relief_limit_weights_halve_at_the_crossings_and_taper_off_at_the_relief_size():
    from gttjax.pipeline.transfer import RELIEF_LIMIT_TAPER, _limited_relief

    # Texture vertices on a line in the texture's plane, 0.1 apart; the largest offset 0.35.
    planar = np.column_stack([0.1 * np.arange(12), np.zeros(12), np.zeros(12)])
    offsets = np.full(12, 0.35)
    w = _limited_relief(np.ones(12), planar, np.array([[0, 1, 2]]), offsets)
    assert np.all(w[:3] == 0.5)
    radius = RELIEF_LIMIT_TAPER * 0.35  # from the nearest crossed vertex (2)
    far = np.abs(planar[:, 0] - 0.2) >= radius
    assert np.all(w[far] == 1.0) and np.all((w[~far] >= 0.5) & (w[~far] < 1.0))
    assert np.all(np.diff(w[2:]) >= 0)  # rising away from the crossings
    # A second cut halves again where it repeats; a flat texture has nothing to cut.
    assert np.all(_limited_relief(w, planar, np.array([[0, 1, 2]]), offsets)[:3] == 0.25)
    assert np.array_equal(_limited_relief(w, planar, np.array([[0, 1, 2]]), np.zeros(12)), w)
