"""Direct problem: the descriptors' defining properties (§3), one test per claim."""

from __future__ import annotations

import igl
import jax
import numpy as np
import pytest

import gttjax
from gttjax import descriptors as D
from gttjax.geometry import build_one_rings
from gttjax.solvers._compile import COMPILE_STATS, call

from .conftest import REAL_MESHES, load


def _setup(V, F):
    topo = build_one_rings(F, len(V))
    return topo, topo.pad_vertices(V)


def _hexagon(z=0.0, radius=1.0):
    ang = np.arange(6) * np.pi / 3
    ring = np.stack([radius * np.cos(ang), radius * np.sin(ang), np.zeros(6)], 1)
    V = np.vstack([[0, 0, z], ring])
    F = np.array([[0, 1 + k, 1 + (k + 1) % 6] for k in range(6)])
    return V, F


@pytest.mark.parametrize("z", [0.0, 0.3])
def test_regular_hexagon_mean_value_weights_are_one_sixth(z):
    V, F = _hexagon(z)
    topo, Vp = _setup(V, F)
    for w in (D.ncc_weights(Vp, topo.rings), D.mve_encoding(Vp, topo.rings)[0]):
        np.testing.assert_allclose(np.asarray(w)[0, :6], 1 / 6, atol=1e-15)
    # Cotangent weights of the flat regular hexagon are uniform too.
    np.testing.assert_allclose(np.asarray(D.cotangent_weights(Vp, topo.rings))[0, :6], 1 / 6, atol=1e-15)


def test_mean_value_weights_match_igl_mvc_on_a_nonconvex_star():
    # A star-shaped but non-convex planar ring: signed angles are needed to match igl.mvc.
    rng = np.random.default_rng(1)
    ang = np.sort(rng.uniform(0, 2 * np.pi, 9))
    rad = rng.uniform(0.4, 1.0, 9)
    ring = np.stack([rad * np.cos(ang), rad * np.sin(ang), np.zeros(9)], 1)
    V = np.vstack([[0.02, -0.03, 0.0], ring])
    F = np.array([[0, 1 + k, 1 + (k + 1) % 9] for k in range(9)])
    topo, Vp = _setup(V, F)
    ours = np.asarray(D.ncc_weights(Vp, topo.rings))[0, :9]
    ref = igl.mvc(V[:1, :2].copy(), ring[:, :2].copy())[0]
    np.testing.assert_allclose(ours, ref, atol=1e-12)


@pytest.mark.parametrize("name", REAL_MESHES)
def test_cotangent_weights_match_igl_cotmatrix(name):
    V, F = load(name)
    topo, Vp = _setup(V, F)
    w = np.asarray(D.cotangent_weights(Vp, topo.rings))
    C = igl.cotmatrix(V, F).tocsr()  # negative semi-definite: C_ij = ½(cot α + cot β), C_ii = -Σ
    Lw = D.weight_matrix(topo, w)
    # Ours: unit diagonal, -w_ij off-diagonal with rows summing to 1, i.e. L_w = diag(C)^-1 C.
    Ci = C[topo.interior].toarray()
    expected = Ci / C.diagonal()[topo.interior][:, None]
    np.testing.assert_allclose(Lw.toarray(), expected, atol=1e-12)


@pytest.mark.parametrize("name", REAL_MESHES + ("grid",))
def test_ncc_coordinates_are_parallel_to_vertex_normals(name, grid):
    V, F = grid if name == "grid" else load(name)
    topo, Vp = _setup(V, F)
    w = D.ncc_weights(Vp, topo.rings)
    delta = np.asarray(topo.unpad_rows(D.ncc_coordinates(Vp, topo.rings, w)))
    n = np.asarray(topo.unpad_rows(D.vertex_normals(Vp, topo.rings)))
    # |δ × n| relative to the mesh's typical |δ|: round-off of a few dozen flops.
    assert np.abs(np.cross(delta, n)).max() <= 1e-12 * np.abs(delta).max()
    # The normal is the area-weighted one, as documented: compare with libigl's.
    ref = igl.per_vertex_normals(V, F, igl.PER_VERTEX_NORMALS_WEIGHTING_TYPE_AREA)[topo.interior]
    np.testing.assert_allclose(n, ref, atol=1e-10)


@pytest.mark.parametrize("name", REAL_MESHES + ("grid",))
def test_mve_reconstruction_is_exact_on_the_source(name, grid):
    V, F = grid if name == "grid" else load(name)
    topo, Vp = _setup(V, F)
    w, b = D.mve_encoding(Vp, topo.rings)
    D.check_mve_encoding(Vp, topo, w, b, D.mve_normals(Vp, topo.rings))
    F_V = np.asarray(topo.unpad_rows(D.mve_reconstruction(Vp, topo.rings, w, b)))
    scale = np.ptp(V, axis=0).max()
    # F(V_S; w(V_S), b(V_S)) = V_S to round-off (a few ulps of the mesh's extent).
    assert np.abs(F_V - V[topo.interior]).max() <= 1e-13 * scale
    # δ_M is the offset of v_i from its projection v'_i, along n_i (eq. 13).
    delta = np.asarray(topo.unpad_rows(D.mve_coordinates(Vp, topo.rings, w, b)))
    n = np.asarray(topo.unpad_rows(D.mve_normals(Vp, topo.rings)))
    l = np.asarray(topo.unpad_rows(D.ring_centroids(Vp, topo.rings)))
    expected = np.sum((V[topo.interior] - l) * n, axis=1, keepdims=True) * n
    np.testing.assert_allclose(delta, expected, atol=1e-13 * scale)


def test_mve_weights_reproduce_the_projected_centre(meshes):
    V, F = meshes["teddy.obj"]
    topo, Vp = _setup(V, F)
    w, _ = D.mve_encoding(Vp, topo.rings)
    n = D.mve_normals(Vp, topo.rings)
    ring = np.asarray(Vp)[topo.numpy["neighbors"]]
    vi = np.asarray(Vp)[topo.numpy["centers"]]
    rel = D.project_on_plane(ring - vi[:, None], np.asarray(n)[:, None])
    # Mean-value coordinates reproduce linear functions: Σ w_ij (v'_j - v'_i) = 0.
    resid = np.einsum("rd,rdc->rc", np.asarray(w), np.asarray(rel))[: topo.n_interior]
    assert np.abs(resid).max() <= 1e-13 * np.ptp(V, axis=0).max()


def test_edge_parallel_to_normal_is_a_clear_error():
    # A ring whose centre sits exactly above neighbour 0 (edge along the MVE normal).
    V, F = _hexagon(0.0)
    V = V.copy()
    V[0] = [V[1, 0], V[1, 1], 0.5]
    topo, Vp = _setup(V, F)
    w, b = D.mve_encoding(Vp, topo.rings)
    assert np.isfinite(np.asarray(b)).all()  # safe arithmetic: no NaN inside JAX
    with pytest.raises(gttjax.errors.DegenerateGeometryError, match=r"edge \(0, 1\) is parallel"):
        D.check_mve_encoding(Vp, topo, w, b, D.mve_normals(Vp, topo.rings))


def test_degenerate_ring_is_a_clear_error():
    V, F = _hexagon(0.0)
    V = V.copy()
    V[1:, :2] *= 1e-200  # the ring collapses onto the centre: normal undefined
    topo, Vp = _setup(V, F)
    n = D.mve_normals(Vp, topo.rings)
    with pytest.raises(gttjax.errors.DegenerateGeometryError, match="degenerate one-ring at vertex 0"):
        D.check_ring_normals(n, topo, "MVE")


def test_gradients_stay_finite_on_padding_and_degenerate_slots(meshes):
    V, F = meshes["bunny.off"]  # valences up to 16: many padded slots
    topo, Vp = _setup(V, F)
    w, b = D.mve_encoding(Vp, topo.rings)

    def loss(V):
        return jax.numpy.sum(D.mve_residual(V, topo.rings, w, b) ** 2) + jax.numpy.sum(
            D.mve_encoding(V, topo.rings)[1] ** 2)

    g = jax.grad(loss)(Vp)
    assert np.isfinite(np.asarray(g)).all()


_mve_jit = jax.jit(D.mve_encoding)


def test_same_bucket_does_not_recompile():
    # Two different meshes (different vertex counts) that fall into the same size buckets.
    V1, F1 = gttjax.heightmap_mesh(np.random.default_rng(0).uniform(0, 0.1, (30, 31)))
    V2, F2 = gttjax.heightmap_mesh(np.random.default_rng(1).uniform(0, 0.1, (31, 30)) + 1.0)
    V3, F3 = gttjax.heightmap_mesh(np.random.default_rng(2).uniform(0, 0.1, (29, 32)))
    topos = [build_one_rings(F, len(V)) for V, F in ((V1, F1), (V2, F2), (V3, F3))]
    assert len({(t.vertex_bucket, t.numpy["neighbors"].shape) for t in topos}) == 1
    before = COMPILE_STATS["count"]
    outs = [call(_mve_jit, t.pad_vertices(V), t.rings) for t, V in zip(topos, (V1, V2, V3))]
    assert COMPILE_STATS["count"] - before == 1  # compiled for the first mesh only
    assert all(np.isfinite(np.asarray(o[0])).all() for o in outs)


def test_bending_a_flat_encoding_onto_a_cylinder_gives_the_cylinders_encoding():
    # A flat 30x30 grid on [0, 1]² rolled onto a cylinder of radius 1 (an isometry).
    V, F = gttjax.heightmap_mesh(np.zeros((30, 30)), 1.0 / 29)
    V = V - np.array([0.5, 0.5, 0.0])
    N = np.column_stack([np.sin(V[:, 0]), np.zeros(len(V)), np.cos(V[:, 0])])
    P = N + np.column_stack([np.zeros(len(V)), V[:, 1], np.zeros(len(V))])
    topo, Vp = _setup(V, F)
    Pp, Np = topo.pad_vertices(P), topo.pad_vertices(N)
    w, b = D.mve_encoding(Vp, topo.rings)
    assert np.abs(np.asarray(b)).max() == 0.0  # flat
    bent = np.asarray(D.bent_mve_heights(b, topo.rings, Vp, Pp, Np))
    _, b_rolled = D.mve_encoding(Pp, topo.rings)
    rows = slice(0, topo.n_interior)
    b_rolled = np.asarray(b_rolled)[rows]
    # Edge elevations up to |e| / 2R ≈ 0.017 here; the estimate is within 2% of the
    # cylinder's own encoding.
    assert np.abs(bent[rows] - b_rolled).max() <= 0.02 * np.abs(b_rolled).max()
    # Decoding on the cylinder: the bent encoding puts each vertex back on it along the
    # normal, the flat one (a plane per ring) does not.
    n = np.asarray(D.mve_normals(Pp, topo.rings))[rows]

    def off_surface(heights):
        return np.abs(np.sum(np.asarray(D.mve_residual(Pp, topo.rings, w, heights))[rows] * n, axis=1)).max()

    assert off_surface(bent) <= 1e-3 * off_surface(b)


def test_bending_onto_a_plane_changes_nothing(grid):
    V, F = grid
    topo, Vp = _setup(V, F)
    _, b = D.mve_encoding(Vp, topo.rings)
    flat_points = V * np.array([1.0, 1.0, 0.0]) + 7.0
    up = np.tile([0.0, 0.0, 1.0], (len(V), 1))
    bent = D.bent_mve_heights(b, topo.rings, Vp, topo.pad_vertices(flat_points), topo.pad_vertices(up))
    np.testing.assert_allclose(np.asarray(bent), np.asarray(b), rtol=1e-12, atol=1e-15)
