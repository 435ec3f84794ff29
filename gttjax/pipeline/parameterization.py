"""Disk parameterisation (§5.2): harmonic maps of the patch and the texture to the unit disk."""

from __future__ import annotations

import numpy as np


def boundary_angles(V, loop) -> np.ndarray:
    """Angles ``θ_i = 2π s_i / L`` by arc length along ``loop`` (``θ_0 = 0``)."""
    lengths = np.linalg.norm(np.roll(V[loop], -1, axis=0) - V[loop], axis=1)
    return 2 * np.pi * np.concatenate([[0.0], np.cumsum(lengths)[:-1]]) / lengths.sum()


def harmonic_disk_map(V, F, boundary, angles) -> np.ndarray:
    """Map a disk mesh to the unit disk: boundary vertex ``boundary[i]`` to angle ``angles[i]``,
    interior by the cotangent-harmonic extension (``igl.harmonic``). Returns ``(n, 2)``."""
    import igl

    bc = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    uv = igl.harmonic(np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64),
                      np.asarray(boundary, dtype=np.int64), bc, 1)
    return np.asarray(uv)
