"""Fig. 3 and Fig. 4 of the paper as property tests: one test per table cell.

Fig. 3 (invariance, f(T x) = f(x)) and Fig. 4 (equivariance, f(T x) = T f(x)) for
translation, rotation and isotropic scaling, on three real meshes and a height-map grid,
with seeded random transforms. A ✓ cell asserts the identity to round-off; an X cell asserts
that it fails by a wide margin (so the table is checked in both directions).
"""

from __future__ import annotations

import functools

import jax
import numpy as np
import pytest

from gttjax import descriptors as D
from gttjax.geometry import build_one_rings

from .conftest import DATA, random_rotation

MESHES = ("spot.obj", "bunny.off", "teddy.obj", "grid")
SEEDS = (0, 1)


@jax.jit
def _all_descriptors(V, rings):
    wu = D.uniform_weights(V, rings)
    wc = D.cotangent_weights(V, rings)
    wn = D.ncc_weights(V, rings)
    w, b = D.mve_encoding(V, rings)
    return {
        "L_w uniform": wu,
        "L_w cotangent": wc,
        "delta_L": D.laplacian_coordinates(V, rings, wc),
        "N_w": wn,
        "delta_N": D.ncc_coordinates(V, rings, wn),
        "w": w,
        "b": b,
        "delta_M": D.mve_coordinates(V, rings, w, b),
    }


@functools.lru_cache(maxsize=None)
def _mesh(name):
    import gttjax
    from gttjax.examples import bumpy_heights

    if name == "grid":
        return gttjax.heightmap_mesh(bumpy_heights(40, amplitude=0.05, seed=3), 1.0 / 39)
    return gttjax.load_mesh(DATA / name)


def _transform(kind, seed, scale):
    """A random ``T_g`` of eq. (16), acting on rows of 3-vectors (points or outputs alike)."""
    rng = np.random.default_rng(seed)
    if kind == "translation":
        t = rng.normal(0, 10 * scale, 3)
        return lambda X: X + t
    if kind == "rotation":
        R = random_rotation(rng)
        return lambda X: X @ R.T
    s = float(np.exp(rng.uniform(np.log(0.1), np.log(10))))
    return lambda X: s * X


@functools.lru_cache(maxsize=None)
def _outputs(name, kind, seed):
    V, F = _mesh(name)
    topo = build_one_rings(F, len(V))
    scale = float(np.ptp(V, axis=0).max())
    T = _transform(kind, seed, scale)
    m = topo.n_interior
    base = {k: np.asarray(v)[:m] for k, v in _all_descriptors(topo.pad_vertices(V), topo.rings).items()}
    moved = {k: np.asarray(v)[:m] for k, v in _all_descriptors(topo.pad_vertices(T(V)), topo.rings).items()}
    return base, moved, T


def _rel(a, b):
    return np.abs(a - b).max() / max(np.abs(b).max(), 1e-300)


# Round-off bound for ✓ cells: transforms move coordinates by up to 10x the mesh size, and
# the descriptors subtract nearby positions, so relative errors reach ~1e-13; 1e-9 leaves a
# margin that still fails on any real bug. X cells must differ by more than 1e-3.
EXACT, DIFFERENT = 1e-9, 1e-3

FIG3 = {  # invariance f(T x) = f(x)
    "L_w uniform": ("translation", "rotation", "scaling"),
    "L_w cotangent": ("translation", "rotation", "scaling"),
    "delta_L": ("translation",),
    "N_w": ("translation", "rotation", "scaling"),
    "delta_N": ("translation",),
    "w": ("translation", "rotation", "scaling"),
    "b": ("translation", "rotation", "scaling"),
    "delta_M": ("translation",),
}
FIG4 = {  # equivariance f(T x) = T f(x) for the vector-valued coordinates
    "delta_L": ("rotation", "scaling"),
    "delta_N": ("rotation", "scaling"),
    "delta_M": ("rotation", "scaling"),
}
KINDS = ("translation", "rotation", "scaling")


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("descriptor", list(FIG3))
@pytest.mark.parametrize("mesh", MESHES)
def test_fig3_invariance(mesh, descriptor, kind, seed):
    base, moved, _ = _outputs(mesh, kind, seed)
    err = _rel(moved[descriptor], base[descriptor])
    if kind in FIG3[descriptor]:
        assert err < EXACT
    else:
        assert err > DIFFERENT


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("descriptor", list(FIG4))
@pytest.mark.parametrize("mesh", MESHES)
def test_fig4_equivariance(mesh, descriptor, kind, seed):
    base, moved, T = _outputs(mesh, kind, seed)
    err = _rel(moved[descriptor], T(base[descriptor]))
    if kind in FIG4[descriptor]:
        assert err < EXACT
    else:
        # Translation: the coordinates stay put, f(x + t) = f(x), so f(x + t) != f(x) + t.
        assert err > DIFFERENT


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("mesh", MESHES)
def test_prop42_F_commutes_with_transforms(mesh, kind):
    """Prop. 4.2: with (w, b) encoded once, F(T V; w, b) = T F(V; w, b) for any V.

    The paper calls this F's invariance; it is what lets GTT-MVE place a texture rotated or
    scaled. Checked on a perturbed V, where F(V) != V, so the identity is not trivial.
    """
    V, F = _mesh(mesh)
    topo = build_one_rings(F, len(V))
    scale = float(np.ptp(V, axis=0).max())
    w, b = D.mve_encoding(topo.pad_vertices(V), topo.rings)
    rng = np.random.default_rng(7)
    Vq = V + 0.003 * scale * rng.standard_normal(V.shape)
    T = _transform(kind, 11, scale)
    m = topo.n_interior
    FV = np.asarray(D.mve_reconstruction(topo.pad_vertices(Vq), topo.rings, w, b))[:m]
    FTV = np.asarray(D.mve_reconstruction(topo.pad_vertices(T(Vq)), topo.rings, w, b))[:m]
    assert _rel(FV, Vq[topo.interior]) > 1e-5  # non-trivial: F moved the vertices
    assert _rel(FTV, T(FV)) < EXACT
