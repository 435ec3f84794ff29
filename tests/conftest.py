"""Shared fixtures. Tests run in float64 (gttjax enables it on import) with warnings as errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import gttjax
from gttjax.examples import bumpy_heights

DATA = Path(__file__).parent / "data"
REAL_MESHES = ("spot.obj", "bunny.off", "teddy.obj")


@pytest.fixture(scope="session")
def meshes():
    """The real test meshes, loaded once: name -> (V, F)."""
    return {name: gttjax.load_mesh(DATA / name) for name in REAL_MESHES}


@pytest.fixture(scope="session")
def grid():
    """A 40x40 height-map texture (smooth bumps, 0.05 amplitude on the unit square)."""
    return gttjax.heightmap_mesh(bumpy_heights(40, amplitude=0.05, seed=3), 1.0 / 39)


def load(name):
    return gttjax.load_mesh(DATA / name)


def random_rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q
