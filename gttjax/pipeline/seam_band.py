"""A well-shaped seam on the base when the texture's boundary is finer than the patch's.

A detail mesh's boundary usually has more vertices than the patch boundary it is glued to,
so the patch boundary must be refined. Splitting each boundary edge and fanning the base face
across it from its opposite corner (:func:`~gttjax.pipeline.boundary.split_loop_edges`) makes
slivers: a face whose edge gets ``k`` points becomes ``k + 1`` thin triangles.

:func:`refine_seam_band` re-triangulates the **band** instead — the base faces outside the
patch with a vertex on its boundary. The band is an annulus between the refined boundary
loop (fine) and its outer loop of base vertices (coarse). It is laid out flat (the inner loop
by arc length, the outer one by arc length offset to where its vertices are) and rebuilt from
rings of new vertices whose counts halve from the fine loop towards the coarse one, zipped
loop to loop and improved by Lawson flips there; each new vertex goes onto the band's own
surface by its barycentric place in the fans laid out the same way; then, on the surface
itself, the new vertices are smoothed (each kept at its closest point on the band) and edges
flipped by their 3D angles. Base vertices keep their positions bit for bit, and every base face
outside the band is kept; the band's outer loop keeps its edges, so a watertight base stays
watertight. Where the band is not a simple annulus (a face with three boundary vertices, a
band touching the base's own boundary, ...), or the rebuilt band would turn a face against
the base or be no better shaped than the fans, it falls back to the fans.
"""

from __future__ import annotations

import numpy as np

from ..geometry.footprint import _improve_transition, _zip_loops, neighbour_mean
from ..quality import corner_angle, face_normals, triangle_angles
from .boundary import split_loop_edges

# The largest ratio of vertex counts between two consecutive rings (as in the texture's own
# transition rings: triangles between rings of ratio <= 2 keep good angles).
_RATIO = 2.0


def _min_angles(V, F) -> np.ndarray:
    """Smallest corner angle of each face, degrees."""
    return triangle_angles(V, F).min(axis=1)


def _facing(V, F, V_ref, F_ref):
    """Cosine between each face's normal and the normal of the reference face nearest to its
    centroid, and that face."""
    import igl

    _, near, _ = igl.point_mesh_squared_distance(V[F].mean(axis=1), V_ref, F_ref)
    near = np.asarray(near, dtype=np.int64)
    return np.einsum("ij,ij->i", face_normals(V, F), face_normals(V_ref, F_ref)[near]), near


def _improve_on_surface(V, F, free, V_ref, F_ref, sweeps: int = 6):
    """Laplacian smoothing of the ``free`` vertices, each kept on the reference surface (its
    closest point), and Lawson flips by the 3D angles, each step kept only if no face turns
    against the reference surface's normal (cosine above 0.5)."""
    import igl

    V, F = V.copy(), F.copy()
    for _ in range(sweeps):
        # Lawson flips over interior edges.
        edge_face = {}
        for f, (a, b, c) in enumerate(F.tolist()):
            for u, v, k in ((a, b, 2), (b, c, 0), (c, a, 1)):
                edge_face[(u, v)] = (f, k)
        for (u, v), (f, k) in list(edge_face.items()):
            if u > v or (v, u) not in edge_face:
                continue
            g, m = edge_face[(v, u)]
            if edge_face.get((u, v)) != (f, k) or edge_face.get((v, u)) != (g, m):
                continue  # changed by an earlier flip this sweep
            p, q = int(F[f, k]), int(F[g, m])
            if p == q or (p, q) in edge_face or (q, p) in edge_face:
                continue
            if corner_angle(V[p], V[u], V[v]) + corner_angle(V[q], V[v], V[u]) <= np.pi + 1e-9:
                continue
            trial = np.array([[p, u, q], [q, v, p]])
            cos, _ = _facing(V, trial, V_ref, F_ref)
            if np.any(cos <= 0.5) or _min_angles(V, trial).min() <= _min_angles(V, F[[f, g]]).min():
                continue
            for h in (f, g):
                for kk in range(3):
                    edge_face.pop((int(F[h, kk]), int(F[h, (kk + 1) % 3])), None)
            F[f], F[g] = trial
            for h in (f, g):
                a, b, c = F[h].tolist()
                for uu, vv, kk in ((a, b, 2), (b, c, 0), (c, a, 1)):
                    edge_face[(uu, vv)] = (h, kk)
        # Smoothing, on the surface.
        cand = V.copy()
        _, _, cand[free] = igl.point_mesh_squared_distance(neighbour_mean(V, F)[free], V_ref, F_ref)
        bad_now = np.sum(_facing(V, F, V_ref, F_ref)[0] <= 0.5)
        bad_cand = np.sum(_facing(cand, F, V_ref, F_ref)[0] <= 0.5)
        if bad_cand < bad_now or (bad_cand == bad_now and _min_angles(cand, F).min() >= _min_angles(V, F).min()):
            V = cand
    return V, F


def _outer_loop(F_band, on_loop):
    """The band's outer loop (off-loop vertices, in the direction the band's faces run along
    it), or ``None`` if the band is not a simple annulus."""
    directed = {}
    count = {}
    for f in F_band.tolist():
        for k in range(3):
            u, v = f[k], f[(k + 1) % 3]
            key = (min(u, v), max(u, v))
            count[key] = count.get(key, 0) + 1
            if not on_loop[u] and not on_loop[v]:
                directed[u] = directed.get(u, []) + [v]
    for (u, v), c in count.items():
        if on_loop[u] != on_loop[v] and c != 2:
            return None  # a spoke of the band on its outer boundary: not an annulus
        if not on_loop[u] and not on_loop[v] and c != 1:
            return None
    if not directed or any(len(v) != 1 for v in directed.values()):
        return None
    start = next(iter(directed))
    loop = [start]
    while True:
        nxt = directed[loop[-1]][0]
        if nxt == start:
            break
        if nxt in directed and len(loop) <= len(directed):
            loop.append(nxt)
        else:
            return None
    return np.asarray(loop) if len(loop) == len(directed) else None


def _loop_position(s_query, s_knots, P):
    """Points at parameters ``s_query`` of a closed polyline with vertices ``P`` at increasing
    parameters ``s_knots`` in [0, 1)."""
    order = np.argsort(s_knots)
    s, P = s_knots[order], P[order]
    s_ext = np.concatenate([s[-1:] - 1.0, s, s[:1] + 1.0])
    P_ext = np.vstack([P[-1:], P, P[:1]])
    q = np.mod(s_query, 1.0)
    return np.column_stack([np.interp(q, s_ext, P_ext[:, d]) for d in range(3)])


def refine_seam_band(V, F, loop, counts, in_patch):
    """Refine the patch boundary ``loop`` by ``counts[i]`` points on edge ``i`` and rebuild the
    band of base faces across it with well-shaped triangles.

    Same contract as :func:`~gttjax.pipeline.boundary.split_loop_edges` (the points on the
    boundary edges are the same, in the same order): returns ``V_new, F_new, refined_loop,
    face_origin``; ``face_origin[k]`` is an old face at the place of new face ``k`` (patch
    faces keep their own ids' origin, unsplit). Also returns the band faces' smallest angle
    (degrees) and whether the band was rebuilt (``False``: the fans of ``split_loop_edges``).
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    in_patch = np.asarray(in_patch, dtype=bool)
    # The fans: the fallback, and the boundary points every variant shares.
    V_fan, F_fan, refined, origin_fan = split_loop_edges(V, F, loop, counts, splittable=~in_patch)
    on_loop = np.zeros(V.shape[0], dtype=bool)
    on_loop[loop] = True
    band = np.flatnonzero(~in_patch & on_loop[F].any(axis=1))
    fan_band = np.flatnonzero(~in_patch[origin_fan] & np.isin(origin_fan, band))
    fan_min = float(_min_angles(V_fan, F_fan[fan_band]).min()) if fan_band.size else 180.0
    fans = (V_fan, F_fan, refined, origin_fan, fan_min, False)
    if band.size == 0 or int(np.sum(counts)) == 0:
        return fans
    F_band = F[band]
    # Every band face has one boundary vertex, or the two ends of one boundary edge.
    position = -np.ones(V.shape[0], dtype=np.int64)
    position[loop] = np.arange(loop.size)
    n_on = on_loop[F_band].sum(axis=1)
    if np.any(n_on == 3):
        return fans
    for f in F_band[n_on == 2]:
        i, j = sorted(position[v] for v in f if on_loop[v])
        if not (j - i == 1 or (i == 0 and j == loop.size - 1)):
            return fans
    outer = _outer_loop(F_band, on_loop)
    if outer is None or outer.size < 3:
        return fans

    # The inner loop in the embedding's counter-clockwise sense: the band lies to the left of
    # its directed edges along the outer loop, to the right along the inner one, so the inner
    # loop runs against the band faces' direction there.
    a, b = refined[0], refined[1]
    edge_dirs = {(f[k], f[(k + 1) % 3]) for f in F_fan[fan_band].tolist() for k in range(3)}
    inner = refined[::-1] if (a, b) in edge_dirs else refined
    if (a, b) not in edge_dirs and (b, a) not in edge_dirs:
        return fans
    P_in = V_fan[inner]
    seg = np.linalg.norm(np.roll(P_in, -1, axis=0) - P_in, axis=1)
    L = float(seg.sum())
    s_in = np.concatenate([[0.0], np.cumsum(seg)[:-1]]) / L
    s_of = dict(zip(inner.tolist(), s_in.tolist()))
    # The outer loop's parameter: its own arc length, offset to agree with where its vertices
    # are (the circular mean parameter of the boundary vertices each shares band faces with);
    # a loop that runs the other way, or strays from its anchors, is not this annulus.
    P_out = V[outer]
    seg_out = np.linalg.norm(np.roll(P_out, -1, axis=0) - P_out, axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg_out)[:-1]]) / seg_out.sum()
    anchor = np.zeros(outer.size)
    for k, o in enumerate(outer.tolist()):
        ring = {v for f in F_band[(F_band == o).any(axis=1)].tolist() for v in f if on_loop[v]}
        ang = 2 * np.pi * np.array([s_of[v] for v in ring])
        anchor[k] = np.arctan2(np.sin(ang).mean(), np.cos(ang).mean()) / (2 * np.pi)
    d = 2 * np.pi * (anchor - arc)
    s_out = np.mod(arc + np.arctan2(np.sin(d).mean(), np.cos(d).mean()) / (2 * np.pi), 1.0)
    stray = np.abs(np.mod(s_out - anchor + 0.5, 1.0) - 0.5)
    if stray.max() > 0.5 / max(outer.size, 4) + 2.0 / outer.size:
        return fans
    width = float(np.mean(np.linalg.norm(P_out - _loop_position(s_out, s_in, P_in), axis=1)))
    if not width > 0:
        return fans

    # Rings between: counts halving from the inner loop to at most _RATIO x the outer loop's,
    # spaced by the coarser neighbour's spacing.
    sizes = [inner.size]
    while sizes[-1] > _RATIO * outer.size:
        sizes.append(int(np.ceil(sizes[-1] / 2)))
    sizes = sizes[1:]
    gaps = np.array([1.0 / min(m, k) for m, k in zip([inner.size] + sizes, sizes + [outer.size])])
    t_rings = (np.cumsum(gaps) / gaps.sum())[:-1]
    R0 = L / (2 * np.pi)

    # Local ids: inner loop, rings, outer loop; (s, t) parameters and a flat embedding.
    s_all = [s_in]
    t_all = [np.zeros(inner.size)]
    ring_ids = []
    nxt = inner.size
    for m, t in zip(sizes, t_rings):
        s_all.append((np.arange(m) + 0.5) / m)
        t_all.append(np.full(m, t))
        ring_ids.append(np.arange(nxt, nxt + m))
        nxt += m
    outer_local = np.arange(nxt, nxt + outer.size)
    s_all.append(s_out)
    t_all.append(np.ones(outer.size))
    s_all, t_all = np.concatenate(s_all), np.concatenate(t_all)
    XY = (R0 + t_all * width)[:, None] * np.column_stack([np.cos(2 * np.pi * s_all), np.sin(2 * np.pi * s_all)])

    def rolled(ids):  # start each loop at its smallest parameter, as the zip expects
        return np.roll(ids, -int(np.argmin(s_all[ids])))

    loops = [np.arange(inner.size)] + ring_ids + [outer_local]
    tris = np.vstack([_zip_loops(XY, rolled(loops[k + 1]), rolled(loops[k])) for k in range(len(loops) - 1)])
    free = np.zeros(XY.shape[0], dtype=bool)
    free[inner.size:nxt] = True
    XY, tris = _improve_transition(XY, tris, free, np.ones(tris.shape[0], dtype=bool))

    # New vertices on the band's surface: located in the fans (a triangulation of the band,
    # each fan triangle a piece of a base face) laid out in the same embedding, and placed by
    # their barycentric coordinates there.
    lay = {int(g): XY[k] for k, g in enumerate(inner.tolist())}
    lay.update({int(g): XY[k] for k, g in zip(outer_local.tolist(), outer.tolist())})
    T = F_fan[fan_band]
    if not all(int(v) in lay for v in np.unique(T)):
        return fans
    A = np.array([[lay[int(v)] for v in f] for f in T])  # (m, 3, 2)
    area2 = ((A[:, 1, 0] - A[:, 0, 0]) * (A[:, 2, 1] - A[:, 0, 1])
             - (A[:, 1, 1] - A[:, 0, 1]) * (A[:, 2, 0] - A[:, 0, 0]))
    if np.any(area2 <= 0):
        return fans  # the fans do not lay out flat: no place to put new vertices
    Q = XY[free]
    w = np.empty((Q.shape[0], T.shape[0], 3))
    for k in range(3):
        P1, P2 = A[:, (k + 1) % 3], A[:, (k + 2) % 3]
        w[:, :, k] = ((P1[None, :, 0] - Q[:, None, 0]) * (P2[None, :, 1] - Q[:, None, 1])
                      - (P1[None, :, 1] - Q[:, None, 1]) * (P2[None, :, 0] - Q[:, None, 0])) / area2[None]
    inside = np.all(w >= -1e-9, axis=2)
    if not np.all(inside.any(axis=1)):
        return fans
    host = np.argmax(inside, axis=1)
    wk = np.clip(w[np.arange(Q.shape[0]), host], 0.0, None)
    wk /= wk.sum(axis=1, keepdims=True)
    on_band = np.einsum("kj,kjd->kd", wk, V_fan[T[host]])
    n_kept = V.shape[0] + int(np.sum(counts))  # the base and the boundary points (no fan centres)
    global_ids = np.concatenate([inner, n_kept + np.arange(nxt - inner.size), outer])
    V_new = np.vstack([V_fan[:n_kept], on_band])
    F_new_band = global_ids[tris]

    # Even out the new vertices on the surface itself (the embedding is not length-true across
    # the band, so some triangles come out sheared there): then accept only a better band, with
    # no face turned against the band's own normal.
    V_new, F_new_band = _improve_on_surface(V_new, F_new_band, np.arange(n_kept, V_new.shape[0]), V, F_band)
    facing, near_face = _facing(V_new, F_new_band, V, F_band)
    new_min = float(_min_angles(V_new, F_new_band).min())
    if np.any(facing <= 0.5) or new_min <= fan_min:
        return fans
    keep = np.ones(F.shape[0], dtype=bool)
    keep[band] = False
    F_out = np.vstack([F[keep], F_new_band])
    origin = np.concatenate([np.flatnonzero(keep), band[near_face]])
    return V_new, F_out, refined, origin, new_min, True
