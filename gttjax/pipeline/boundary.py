"""Boundary setting (§5.1): refine the shorter loop, match start vertices, scale and place."""

from __future__ import annotations

import numpy as np

from ..errors import PatchError, TextureError


def loop_edge_lengths(V, loop) -> np.ndarray:
    """Lengths of the edges ``loop[i] → loop[i+1]`` (cyclic)."""
    P = np.asarray(V)[loop]
    return np.linalg.norm(np.roll(P, -1, axis=0) - P, axis=1)


def loop_normal(points) -> np.ndarray:
    """Unit normal of a closed polyline's best-fit plane, by its vector area (right-hand rule).

    Raises
    ------
    TextureError
        The loop encloses no area.
    """
    P = np.asarray(points, dtype=np.float64)
    c = P.mean(axis=0)
    n = np.sum(np.cross(P - c, np.roll(P, -1, axis=0) - c), axis=0)
    norm = np.linalg.norm(n)
    if not norm > 0:
        raise TextureError("the texture's boundary encloses no area; it cannot be glued to a patch")
    return n / norm


def distribute_by_length(lengths, extra: int) -> np.ndarray:
    """How many points to insert on each edge: ``extra`` in all, proportional to length.

    Largest-remainder rounding of ``extra · L_e / L``, so long edges get more points and the
    refined edges are as even as integer counts allow.
    """
    lengths = np.asarray(lengths, dtype=np.float64)
    if extra <= 0:
        return np.zeros(lengths.size, dtype=np.int64)
    # Each edge of length L_e holding k_e points becomes k_e + 1 pieces of L_e/(k_e + 1);
    # spreading by length means pieces of about L/(n + extra) everywhere.
    ideal = lengths / lengths.sum() * (lengths.size + extra) - 1.0
    counts = np.maximum(np.floor(ideal), 0).astype(np.int64)
    short = extra - counts.sum()
    if short > 0:
        order = np.argsort(-(ideal - counts), kind="stable")
        counts[order[:short]] += 1
    elif short < 0:
        order = np.argsort(ideal - counts, kind="stable")
        for e in order:
            if short == 0:
                break
            if counts[e] > 0:
                counts[e] -= 1
                short += 1
    return counts


def split_loop_edges(V, F, loop, counts, splittable=None):
    """Insert ``counts[i]`` evenly spaced points on each loop edge ``loop[i] → loop[i+1]``.

    Every face (among ``splittable``, default all) that contains a split edge, in either
    direction, is re-triangulated so the mesh stays conforming: a face with one split edge
    becomes a fan from its opposite corner; a face with several gets a new vertex at its
    centroid (on the face's plane, so the surface does not move) and a fan around it.

    Returns
    -------
    V_new, F_new, refined_loop, face_origin
        ``face_origin[k]`` is the old face each new face comes from.
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    loop = np.asarray(loop, dtype=np.int64)
    counts = np.asarray(counts, dtype=np.int64)
    n = loop.size
    new_points, inserted, refined = [], {}, []
    next_id = V.shape[0]
    for i in range(n):
        a, b = loop[i], loop[(i + 1) % n]
        refined.append(a)
        k = int(counts[i])
        if k == 0:
            continue
        t = np.arange(1, k + 1)[:, None] / (k + 1)
        pts = (1 - t) * V[a] + t * V[b]
        ids = list(range(next_id, next_id + k))
        next_id += k
        new_points.append(pts)
        inserted[(a, b)] = ids
        inserted[(b, a)] = ids[::-1]
        refined.extend(ids)
    if not inserted:
        return V, F, loop, np.arange(F.shape[0])
    V_new = np.vstack([V] + new_points)
    eligible = np.ones(F.shape[0], dtype=bool) if splittable is None else np.asarray(splittable, dtype=bool)
    out_faces, origin, extra_vertices = [], [], []
    for f_id, (a, b, c) in enumerate(F.tolist()):
        edges = [(a, b), (b, c), (c, a)]
        hits = [e for e in edges if e in inserted] if eligible[f_id] else []
        if not hits:
            out_faces.append((a, b, c))
            origin.append(f_id)
            continue
        polygon = []
        for e in edges:
            polygon.append(e[0])
            polygon.extend(inserted.get(e, []))
        if len(hits) == 1:
            (p, q) = hits[0]
            apex = ({a, b, c} - {p, q}).pop()
            chain = [p] + inserted[(p, q)] + [q]
            tris = [(chain[j], chain[j + 1], apex) for j in range(len(chain) - 1)]
        else:
            centre = next_id
            next_id += 1
            extra_vertices.append(V[[a, b, c]].mean(axis=0))
            tris = [(polygon[j], polygon[(j + 1) % len(polygon)], centre) for j in range(len(polygon))]
        out_faces.extend(tris)
        origin.extend([f_id] * len(tris))
    if extra_vertices:
        V_new = np.vstack([V_new, np.asarray(extra_vertices)])
    return V_new, np.asarray(out_faces, dtype=np.int64), np.asarray(refined, dtype=np.int64), np.asarray(origin)


def rigid_fit(source, target):
    """Rotation ``R`` and translation ``t`` minimising ``Σ ||R s_i + t - t_i||²`` (Kabsch)."""
    cs, ct = source.mean(axis=0), target.mean(axis=0)
    H = (source - cs).T @ (target - ct)
    U, _, Wt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Wt.T @ U.T))
    R = Wt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return R, ct - cs @ R.T


def best_start_offset(source_loop_points, target_loop_points) -> int:
    """The cyclic offset ``o`` (``source[i] ↔ target[(o + i) mod n]``) with the best rigid fit."""
    S = np.asarray(source_loop_points)
    T = np.asarray(target_loop_points)
    n = S.shape[0]
    if T.shape[0] != n:
        raise PatchError(f"boundary loops differ in length after refinement ({n} vs {T.shape[0]})")
    Sc = S - S.mean(axis=0)
    Tc = T - T.mean(axis=0)
    # For each offset, the Kabsch residual is ||S||² + ||T||² - 2 Σ singular values of
    # H(o) = Σ_i s_i t_{i+o}ᵀ; the 9 cross-correlations over all offsets come from FFTs.
    H = np.empty((n, 3, 3))
    fs = np.fft.rfft(Sc, axis=0)
    ft = np.fft.rfft(Tc, axis=0)
    for a in range(3):
        for b in range(3):
            H[:, a, b] = np.fft.irfft(np.conj(fs[:, a]) * ft[:, b], n=n)
    sv = np.linalg.svd(H, compute_uv=False)
    dets = np.sign(np.linalg.det(H))
    score = sv[:, 0] + sv[:, 1] + dets * sv[:, 2]  # proper rotations only
    return int(np.argmax(score))


def flip_boundary_ears(F, loop, V=None) -> np.ndarray:
    """Flip away faces whose three vertices all lie on the boundary loop ("ears").

    Once the texture boundary is glued to the patch boundary, three consecutive boundary
    vertices can land on one straight (split) edge of the patch, and an ear on them would
    have zero area. Each ear ``(u, v, t)`` whose edge ``u → v`` is interior is flipped with the
    face across that edge, so every face keeps at least one interior vertex (orientation is
    preserved).

    With the vertex positions ``V`` (the texture laid flat, or the detail mesh itself), a flip
    is made only where the quadrilateral of the two faces is convex enough for both new faces
    to keep the old pair's orientation, each with at least ``EAR_FLIP_MIN_AREA`` (0.1%) of the pair's
    mean area; an ear no flip can remove so stays (a face fixed by the seam is better than an
    inverted or zero-area one in the encoding).

    Raises
    ------
    PatchError
        An ear whose three edges are all on the boundary (the mesh is a single triangle), or
        ears that flipping cannot remove.
    """
    F = np.array(F, dtype=np.int64)
    loop = np.asarray(loop, dtype=np.int64)
    V = None if V is None else np.asarray(V, dtype=np.float64)
    on_bnd = np.zeros(int(max(F.max(), loop.max())) + 1, dtype=bool)
    on_bnd[loop] = True
    bnd_edges = set(zip(loop.tolist(), np.roll(loop, -1).tolist()))
    kept = set()
    for _ in range(4 * F.shape[0]):
        ears = [int(f) for f in np.flatnonzero(on_bnd[F].all(axis=1)) if int(f) not in kept]
        if not ears:
            return F
        f = ears[0]
        a, b, c = F[f].tolist()
        inner = [(u, v, t) for u, v, t in ((a, b, c), (b, c, a), (c, a, b)) if (u, v) not in bnd_edges]
        if not inner:
            raise PatchError("the texture is a single triangle: it has no interior vertex")
        flip = None
        for u, v, t in inner:
            g = np.flatnonzero(((F == v) | (F == u)).sum(axis=1) == 2)
            g = [int(k) for k in g if k != f and _has_directed_edge(F[k], v, u)]
            if not g:
                raise PatchError(f"texture face {f} has an interior edge with no face across it")
            w = int(({*F[g[0]].tolist()} - {u, v}).pop())
            if V is None or _flip_keeps_orientation(V, (u, v, t), (v, u, w)):
                flip = (g[0], u, v, t, w)
                break
        if flip is None:
            kept.add(f)
            continue
        k, u, v, t, w = flip
        F[f] = (t, u, w)
        F[k] = (t, w, v)
    raise PatchError("could not remove boundary ears from the texture by edge flips")


EAR_FLIP_MIN_AREA = 1e-3  # a sliver with an interior corner beats an ear (the teddy crease at 36²: 0.7%)


def _flip_keeps_orientation(V, ear, across) -> bool:
    """Whether flipping the shared edge of faces ``ear = (u, v, t)`` and ``across = (v, u, w)``
    gives faces ``(t, u, w)`` and ``(t, w, v)`` oriented as the pair was, neither of them
    under ``EAR_FLIP_MIN_AREA`` of the pair's mean area."""
    def area_normal(a, b, c):
        return np.cross(V[b] - V[a], V[c] - V[a])

    u, v, t = ear
    w = across[2]
    old = area_normal(*ear) + area_normal(*across)
    mean = 0.5 * (np.linalg.norm(area_normal(*ear)) + np.linalg.norm(area_normal(*across)))
    unit = old / max(np.linalg.norm(old), np.finfo(np.float64).tiny)
    return all(float(area_normal(*new) @ unit) > EAR_FLIP_MIN_AREA * mean for new in ((t, u, w), (t, w, v)))


def _has_directed_edge(face, a, b) -> bool:
    x, y, z = face.tolist()
    return (x, y) == (a, b) or (y, z) == (a, b) or (z, x) == (a, b)
