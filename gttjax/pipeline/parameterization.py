"""Disk parameterisation (§5.2): harmonic maps of the patch and the texture to the unit disk,
and the patch's map evened out (SLIM) so that it spreads the texture over the patch by area."""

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


# SLIM iterations of balanced_disk_map: at most this many, each while the last lowered the
# distortion energy by a relative BALANCE_TOL or more (on benchmarks/quality.py's patches it
# levels off after 3-5 iterations: the ear tip's from 31.3 to 6.26, against 4 for an isometry).
BALANCE_ITERATIONS = 10
BALANCE_TOL = 1e-3
# A harmonic map whose energy is within this fraction of an isometry's (4) is kept as it is.
# On benchmarks/quality.py's patches evening out changed nothing measurable below it (the demo
# patch 4.35, camelhead 4.41, teddy 4.91, Spot subdivided 5.02: a flat texture's Hausdorff
# distance from the patch within ±0.1% of the patch size either way) and helped above it (the
# bunny's back 5.56: 2.6% -> 1.6%; fertility 5.43: 1.7% -> 1.4%; the ear tip 31.3: 12% ->
# 2.9%), and a SLIM iteration costs about 0.4 s at 20k vertices (Spot subdivided to 750k
# vertices, the demo's patch of 37.5k: 4.71, kept; Fertility at 1.15M vertices: 6.18, evened
# out to 4.15).
BALANCE_SKIP = 0.3


def signed_areas(uv, F) -> np.ndarray:
    """Twice the signed area of each face of a planar map ``uv`` (positive: counter-clockwise)."""
    a, b, c = (uv[F[:, k]] for k in range(3))
    return (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])


def symmetric_dirichlet(V, F, uv) -> float:
    """The area-weighted mean over faces of ``||J||² + ||J⁻¹||²``, ``J`` the map's Jacobian from
    each face of ``V`` (3D) to its image in ``uv``: 4 for an isometry, larger for any
    stretch or squeeze (infinite for a face mapped to a point or folded over)."""
    a, b, c = (V[F[:, k]] for k in range(3))
    e1, e2 = b - a, c - a
    l1 = np.linalg.norm(e1, axis=1)
    x = e1 / l1[:, None]
    along = np.sum(e2 * x, axis=1)
    across = np.linalg.norm(e2 - along[:, None] * x, axis=1)
    # The face in a frame of its own plane: corners (0, 0), (l1, 0), (along, across).
    local = np.stack([np.stack([l1, np.zeros_like(l1)], axis=1), np.stack([along, across], axis=1)], axis=2)
    image = np.stack([uv[F[:, 1]] - uv[F[:, 0]], uv[F[:, 2]] - uv[F[:, 0]]], axis=2)
    J = image @ np.linalg.inv(local)
    det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
    frob = np.sum(J * J, axis=(1, 2))
    area = 0.5 * l1 * across
    with np.errstate(divide="ignore", invalid="ignore"):
        per_face = np.where(det > 0, frob + frob / (det * det), np.inf)  # ||J⁻¹||² = ||J||² / det²
    return float(np.sum(area * per_face) / area.sum())


def balanced_disk_map(V, F, boundary, uv, iterations: int = BALANCE_ITERATIONS) -> np.ndarray | None:
    """A disk map of the same boundary as ``uv`` that is closer to an isometry, or None.

    A harmonic map is conformal-like: on a patch far from developable (a thin lobe such as
    the bunny's ear tip) it squeezes some regions tenfold against others, and a texture laid
    on the patch through it keeps its own area where the patch offers a fraction of it, and
    balloons off the base. Scaled to the disk's area, the patch is mapped again by SLIM
    (Rabinovich et al. 2017, ``igl.slim_solve``) on the symmetric Dirichlet energy, which
    penalises stretch and squeeze alike, from ``uv`` and with its boundary held (soft penalty,
    then pinned back exactly), one iteration at a time while the energy
    (:func:`symmetric_dirichlet`) still falls by ``BALANCE_TOL`` relative. SLIM keeps a map
    injective, so ``uv`` must be: the result is None where ``uv`` has a face that is not
    positively oriented (after reflecting a map that is clockwise as a whole), or where the
    result is not injective or finite, and also where ``uv`` is within ``BALANCE_SKIP`` of an
    isometry's energy already (30%: nothing measurable to gain) — the caller keeps ``uv`` then.
    """
    import igl

    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    uv = np.asarray(uv, dtype=np.float64)
    b = np.asarray(boundary, dtype=np.int64)
    sign = 1.0 if signed_areas(uv, F).sum() > 0 else -1.0
    start = uv * np.array([1.0, sign])
    if not np.all(signed_areas(start, F) > 0):
        return None
    scaled = V * np.sqrt(np.pi / (igl.doublearea(V, F).sum() / 2))
    energy = symmetric_dirichlet(scaled, F, start)
    if energy <= 4.0 * (1.0 + BALANCE_SKIP):
        return None
    data = igl.slim_precompute(np.asfortranarray(scaled), np.asfortranarray(F.astype(np.int32)),
                               np.asfortranarray(start), igl.MappingEnergyType.SYMMETRIC_DIRICHLET,
                               b.astype(np.int32), np.asfortranarray(start[b]), 1e5)
    out = start
    for _ in range(int(iterations)):
        step = np.array(igl.slim_solve(data, 1)[:, :2], dtype=np.float64)
        step[b] = start[b]
        if not (np.isfinite(step).all() and np.all(signed_areas(step, F) > 0)):
            break
        new = symmetric_dirichlet(scaled, F, step)
        if not new < energy:
            break
        out, gain, energy = step, (energy - new) / energy, new
        if gain < BALANCE_TOL:
            break
    if out is start:
        return None
    return out * np.array([1.0, sign])
