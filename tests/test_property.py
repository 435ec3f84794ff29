"""Property test: over random valid meshes, patches, rigid motions and parameters, transfer()
returns a valid mesh or raises a library error, never another exception, never NaN.

CI runs ``EXAMPLES`` examples (12 by default, derandomised so that every run draws the same
ones; ``GTTJAX_PROPERTY_EXAMPLES=200 pytest tests/test_property.py`` runs more).
"""

from __future__ import annotations

import os
import warnings

import numpy as np
import trimesh
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import gttjax
from gttjax.errors import GTTError
from gttjax.examples import bumpy_heights
from gttjax.geometry import geodesic_disk_patch
from gttjax.pipeline import transfer
from gttjax.pipeline.transfer import QualityWarning

EXAMPLES = int(os.environ.get("GTTJAX_PROPERTY_EXAMPLES", "12"))


def _base(kind: str, seed: int):
    rng = np.random.default_rng(seed)
    if kind == "sphere":
        m = trimesh.creation.icosphere(subdivisions=3)
        V = m.vertices * rng.uniform(0.5, 2.0, 3)  # an ellipsoid
    elif kind == "torus":
        m = trimesh.creation.torus(major_radius=1.0, minor_radius=rng.uniform(0.3, 0.6), major_sections=40,
                                   minor_sections=20)
        V = m.vertices
    else:  # an open, wavy sheet
        n = 24
        x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
        z = 0.1 * np.sin(rng.uniform(2, 6) * x) * np.cos(rng.uniform(2, 6) * y)
        V = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
        i = np.arange(n - 1)
        a = (i[:, None] * n + i[None, :]).ravel()
        F = np.concatenate([np.stack([a, a + 1, a + n + 1], 1), np.stack([a, a + n + 1, a + n], 1)])
        return V, F
    # Jitter every vertex a little along its normal: no two bases are alike.
    V = V + 0.01 * rng.standard_normal((len(V), 1)) * m.vertex_normals
    return np.asarray(V), np.asarray(m.faces)


def _rotation(a, b, c):
    q, r = np.linalg.qr(np.array([[1.0, a, b], [a, 1.0, c], [b, c, 1.0]]) + np.eye(3))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


@settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(
    kind=st.sampled_from(["sphere", "torus", "sheet"]),
    seed=st.integers(0, 2 ** 16),
    angles=st.tuples(*[st.floats(-0.9, 0.9)] * 3),
    shift=st.tuples(*[st.floats(-100, 100)] * 3),
    radius=st.floats(0.1, 0.45),
    method=st.sampled_from(["mve", "ncc", "lap"]),
    rate=st.floats(1.0, 60.0),
    height=st.floats(0.0, 0.1),
    footprint=st.sampled_from(["disk", "square"]),
    falloff=st.floats(0.0, 0.5),
    resolution=st.integers(12, 28),
)
def test_transfer_returns_a_valid_mesh_or_a_library_error(kind, seed, angles, shift, radius, method, rate,
                                                          height, footprint, falloff, resolution):
    V, F = _base(kind, seed)
    V = V @ _rotation(*angles).T + np.asarray(shift)
    rng = np.random.default_rng(seed)
    centre = int(rng.integers(len(V)))
    size = float(np.ptp(V, axis=0).max())
    heights = bumpy_heights(resolution, amplitude=1.0, seed=seed) + 0.2 * rng.random((resolution, resolution))
    try:
        patch = geodesic_disk_patch(V, F, centre, radius * size)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", QualityWarning)  # a flagged result is a valid outcome
            result = transfer((V, F), patch, heights, method=method, rate=rate, height=height,
                              footprint=footprint, falloff=falloff, seed=seed)
    except GTTError as exc:
        event(f"refused: {type(exc).__name__}")
        return  # refused with a library error: allowed
    event(f"transferred ({'ok' if result.quality['ok'] else 'flagged'})")
    for problem in result.quality["problems"]:
        event(f"flagged: {problem.split(' ')[0:3]}")
    assert np.isfinite(result.vertices).all()
    gttjax.validate_mesh(result.vertices, result.faces)
    keep = result.base_index >= 0
    outside = np.setdiff1d(np.arange(len(V)), patch.vertex_ids)
    kept = result.base_index[keep]
    moved = np.isin(kept, outside)
    # Base vertices outside the patch are carried over bit for bit.
    assert np.array_equal(result.vertices[keep][moved], V[kept[moved]])
    assert isinstance(result.quality["ok"], bool)
