"""Quality of a textured mesh: folds, self-intersections, face shape, relief achieved.

These are the figures a user needs before trusting an output (preprocessing tier: NumPy,
SciPy). All of them are computed on the output mesh itself, against the base it came from:

* :func:`flipped_faces` — faces whose normal points against the base surface's normal at
  the corresponding place (a fold);
* :func:`self_intersecting_pairs` — pairs of faces that cross each other other than along
  an edge or a vertex they share;
* :func:`triangle_angles` — the corner angles (degrees), for slivers;
* :func:`dihedral_angles` — the angle between the normals of the faces across edges, for a
  seam's crease.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def face_normals(V, F) -> np.ndarray:
    """Unit face normals ``(m, 3)`` (zero rows for zero-area faces), by the right-hand rule."""
    V, F = np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64)
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


def corner_angle(P, Q, R) -> np.ndarray:
    """The angle at ``P`` (radians) of the triangles ``PQR``; points ``(..., 3)``, any leading shape."""
    u, w = Q - P, R - P
    u0, u1, u2 = u[..., 0], u[..., 1], u[..., 2]
    w0, w1, w2 = w[..., 0], w[..., 1], w[..., 2]
    # atan2 of |u x w| and u.w is accurate for tiny and for near-straight angles alike (the
    # cross product written out: np.cross's axis handling cost the seam relaxation's many
    # small calls more than the arithmetic).
    c0, c1, c2 = u1 * w2 - u2 * w1, u2 * w0 - u0 * w2, u0 * w1 - u1 * w0
    return np.arctan2(np.sqrt(c0 * c0 + c1 * c1 + c2 * c2), u0 * w0 + u1 * w1 + u2 * w2)


def smallest_angles(P) -> np.ndarray:
    """The smallest corner angle (radians) of triangles ``P`` given as points ``(..., 3, 3)``.

    Every corner's angle is ``atan2(2·area, u·w)`` with the same twice-area, so the smallest is
    the corner with the largest dot product of its two edges: one cross product and one
    ``atan2`` per triangle instead of three (the seam relaxation evaluates many candidates)."""
    P0, P1, P2 = P[..., 0, :], P[..., 1, :], P[..., 2, :]
    a, b, c = P2 - P1, P0 - P2, P1 - P0  # the edges opposite corners 0, 1, 2
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    c0, c1, c2 = c[..., 0], c[..., 1], c[..., 2]
    # The largest of the dot products of the two edges at corners 0, 1, 2 (+ 0.0: no -0.0, whose
    # atan2 with a zero area would be π).
    d = -np.minimum(np.minimum(c0 * b0 + c1 * b1 + c2 * b2, a0 * c0 + a1 * c1 + a2 * c2),
                    b0 * a0 + b1 * a1 + b2 * a2) + 0.0
    x0, x1, x2 = b1 * c2 - b2 * c1, b2 * c0 - b0 * c2, b0 * c1 - b1 * c0
    return np.arctan2(np.sqrt(x0 * x0 + x1 * x1 + x2 * x2), d)


def triangle_angles(V, F) -> np.ndarray:
    """Corner angles ``(m, 3)`` in degrees; corner ``k`` is at vertex ``F[:, k]``."""
    V, F = np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64)
    P = V[F]
    out = np.empty(F.shape, dtype=np.float64)
    for k in range(3):
        out[:, k] = np.degrees(corner_angle(P[:, k], P[:, (k + 1) % 3], P[:, (k + 2) % 3]))
    return out


def flipped_faces(V, F, reference_normals, faces=None) -> np.ndarray:
    """Ids of faces (among ``faces``, default all) whose normal opposes ``reference_normals``.

    Parameters
    ----------
    reference_normals : (len(faces), 3)
        The base surface's normal at each face's place (e.g. from the disk-map
        correspondence). A face is flipped when ``n_face · n_ref <= 0``; zero-area faces count
        as flipped (they have no orientation).
    """
    faces = np.arange(np.asarray(F).shape[0]) if faces is None else np.asarray(faces, dtype=np.int64)
    n = face_normals(V, np.asarray(F)[faces])
    return faces[np.sum(n * np.asarray(reference_normals), axis=1) <= 0]


def dihedral_angles(V, F, edges) -> np.ndarray:
    """Angle in degrees between the normals of the two faces on each undirected edge.

    0 means the faces are coplanar and consistently oriented, 180 a complete fold.
    Edges with fewer than two faces get NaN.
    """
    V, F = np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64)
    n_v = V.shape[0]
    fn = face_normals(V, F)
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    key = np.minimum(e[:, 0], e[:, 1]) * n_v + np.maximum(e[:, 0], e[:, 1])
    face = np.tile(np.arange(F.shape[0]), 3)
    order = np.argsort(key, kind="stable")
    key, face = key[order], face[order]
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    q = np.minimum(edges[:, 0], edges[:, 1]) * n_v + np.maximum(edges[:, 0], edges[:, 1])
    lo = np.searchsorted(key, q, side="left")
    hi = np.searchsorted(key, q, side="right")
    out = np.full(q.size, np.nan)
    two = hi - lo == 2
    c = np.clip(np.sum(fn[face[lo[two]]] * fn[face[lo[two] + 1]], axis=1), -1.0, 1.0)
    out[two] = np.degrees(np.arccos(c))
    return out


def _orient(a, b, c, d) -> np.ndarray:
    """Six times the signed volume of the tetrahedra ``(a, b, c, d)`` (rows)."""
    return _orient_uv(a, b - a, c - a, d)


def _orient_uv(a, u, v, d) -> np.ndarray:
    """:func:`_orient` ``(a, b, c, d)`` given ``u = b - a`` and ``v = c - a`` (a triangle's edge
    vectors, computed once per face where it meets many points)."""
    w = d - a
    return (u[:, 0] * (v[:, 1] * w[:, 2] - v[:, 2] * w[:, 1])
            - u[:, 1] * (v[:, 0] * w[:, 2] - v[:, 2] * w[:, 0])
            + u[:, 2] * (v[:, 0] * w[:, 1] - v[:, 1] * w[:, 0]))


def _segments_cross_triangles(P, Q, A, B, C, tol) -> np.ndarray:
    """Whether each segment ``PQ`` crosses the interior of triangle ``ABC`` (strictly)."""
    sp = _orient(A, B, C, P)
    sq = _orient(A, B, C, Q)
    straddles = ((sp > tol) & (sq < -tol)) | ((sp < -tol) & (sq > tol))
    t1 = _orient(P, Q, A, B)
    t2 = _orient(P, Q, B, C)
    t3 = _orient(P, Q, C, A)
    inside = ((t1 > tol) & (t2 > tol) & (t3 > tol)) | ((t1 < -tol) & (t2 < -tol) & (t3 < -tol))
    return straddles & inside


def _candidate_pairs(V, F, query):
    """Face pairs ``(a, b)``, ``a < b``, one of them in ``query``, whose bounding boxes overlap.

    Returns ``(pairs, reach, P)``: the pairs as indices into ``reach``, the faces that can
    pair at all (ascending face ids), and their corners ``V[F[reach]]``.

    Faces are binned by bounding radius into octaves, KD-trees of centroids per bin (its
    query faces, its others), so a few large base faces next to many small texture faces do
    not inflate every search radius; each pair of trees is searched at once in C
    (``query_pairs``, ``sparse_distance_matrix``), and each pair of faces in one search only
    (the Fertility output's check at 1.15M vertices, one-off timing: 0.33 s against 0.43 s
    when query faces met each other twice).
    """
    Pq = V[F[query]]
    q_lo, q_hi = Pq.min(axis=(0, 1)), Pq.max(axis=(0, 1))
    # Only faces whose box meets the query faces' box can pair with them (a small textured
    # region of a large base touches few base faces). Per axis, a face's box reaches that box
    # when one of its corners is below its top and one above its bottom: six bits per vertex,
    # OR-ed over each face's corners, so the millions of faces far away cost a byte gather
    # each, not a gather of their coordinates.
    bits = np.zeros(V.shape[0], dtype=np.uint8)
    for k in range(3):
        bits |= (V[:, k] <= q_hi[k]).astype(np.uint8) << k
        bits |= (V[:, k] >= q_lo[k]).astype(np.uint8) << (k + 3)
    reach = np.flatnonzero((bits[F[:, 0]] | bits[F[:, 1]] | bits[F[:, 2]]) == 63)
    P = V[F[reach]]
    lo_r, hi_r = P.min(axis=1), P.max(axis=1)
    centre = P.mean(axis=1)
    radius = np.linalg.norm(P - centre[:, None, :], axis=2).max(axis=1)
    level = np.floor(np.log2(np.maximum(radius, 1e-300) / max(radius.max(), 1e-300))).astype(np.int64)
    level = np.maximum(level, -40)
    in_query = np.zeros(F.shape[0], dtype=bool)
    in_query[query] = True
    in_query = in_query[reach]
    # Per bin, its query faces and its other faces, a tree of each: every unordered pair is
    # searched once (query-query pairs within a bin by query_pairs, across bins i < j only).
    # Pairs are kept as indices into reach (ascending, so their order is the face ids' order).
    bins = [np.flatnonzero(level == lv) for lv in np.unique(level)]
    q_bins = [b[in_query[b]] for b in bins]
    o_bins = [b[~in_query[b]] for b in bins]
    q_trees = [cKDTree(centre[b]) if b.size else None for b in q_bins]
    o_trees = [cKDTree(centre[b]) if b.size else None for b in o_bins]
    first, second = [], []

    def add(qb, members, i, j):
        if i.size:
            first.append(qb[i])
            second.append(members[j])

    def across(tree_a, a, tree_b, b):
        hits = tree_a.sparse_distance_matrix(tree_b, radius[a].max() + radius[b].max(), output_type="ndarray")
        if hits.size:
            add(a, b, hits["i"], hits["j"])

    for i, qb in enumerate(q_bins):
        if qb.size == 0:
            continue
        if qb.size > 1:
            local = q_trees[i].query_pairs(2 * radius[qb].max(), output_type="ndarray")
            add(qb, qb, local[:, 0], local[:, 1])
        for j in range(len(bins)):
            if j > i and q_bins[j].size:
                across(q_trees[i], qb, q_trees[j], q_bins[j])
            if o_bins[j].size:
                across(q_trees[i], qb, o_trees[j], o_bins[j])
    if not first:
        return np.zeros((0, 2), dtype=np.int64), reach, P
    first, second = np.concatenate(first), np.concatenate(second)
    a, b = np.minimum(first, second), np.maximum(first, second)
    key = np.sort(a * reach.size + b)  # 1-D keys sort far faster than rows (each pair is there once)
    a, b = key // reach.size, key % reach.size
    # Boxes overlap on every axis (written out per axis: NumPy's reductions along a short
    # last axis cost more than the comparisons).
    overlap = ((lo_r[a, 0] <= hi_r[b, 0]) & (lo_r[b, 0] <= hi_r[a, 0]) & (lo_r[a, 1] <= hi_r[b, 1])
               & (lo_r[b, 1] <= hi_r[a, 1]) & (lo_r[a, 2] <= hi_r[b, 2]) & (lo_r[b, 2] <= hi_r[a, 2]))
    return np.stack([a[overlap], b[overlap]], axis=1), reach, P


def self_intersecting_pairs(V, F, faces=None) -> np.ndarray:
    """Pairs of faces that intersect other than along what they share, ``(k, 2)`` sorted.

    Only pairs with at least one face in ``faces`` (default: all) are tested, so the check
    of a textured region costs what the region costs. Two faces intersect when an edge of
    one crosses the other's interior strictly (the exact criterion for triangles that are
    not coplanar); edges through a vertex the two faces share touch, not cross, and are not
    counted. Faces sharing an edge are skipped (folds between them are
    :func:`flipped_faces`' and :func:`dihedral_angles`' business), and so are coplanar
    overlaps. Vectorised; ``benchmarks/quality.py`` times it on 50k faces.
    """
    V, F = np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64)
    query = np.arange(F.shape[0]) if faces is None else np.unique(np.asarray(faces, dtype=np.int64))
    if query.size == 0 or F.shape[0] < 2:
        return np.zeros((0, 2), dtype=np.int64)
    pairs, reach, P = _candidate_pairs(V, F, query)
    if pairs.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    # Per face of reach (gathered per pair below): its corners' ids, edge vectors from its
    # first corner, and its longest edge.
    Fr = F[reach]
    u_r, v_r = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
    longest = np.linalg.norm(P - np.roll(P, 1, axis=1), axis=2).max(axis=1)
    a, b = pairs[:, 0], pairs[:, 1]
    Fa, Fb = Fr[a], Fr[b]
    shared = np.zeros(a.size, dtype=np.int64)
    for i in range(3):
        shared += (Fa[:, i] == Fb[:, 0]) | (Fa[:, i] == Fb[:, 1]) | (Fa[:, i] == Fb[:, 2])
    keep = shared < 2
    a, b, Fa, Fb = a[keep], b[keep], Fa[keep], Fb[keep]
    if a.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    # Volumes scale with length cubed; 1e-12 of it is far below any real crossing and far
    # above the round-off of a vertex lying on the other face's plane.
    tol = 1e-12 * np.maximum(longest[a], longest[b]) ** 3
    # A triangle entirely on one side of the other's plane (touching it at most) cannot
    # cross it: most candidate pairs end here, after six volumes instead of thirty.
    straddle = np.ones(a.size, dtype=bool)
    for f, tri_e in ((a, Fb), (b, Fa)):  # face f's plane, the other face's corners
        A, u, v = P[f, 0], u_r[f], v_r[f]
        d = [_orient_uv(A, u, v, V[tri_e[:, k]]) for k in range(3)]
        below = (d[0] <= tol) & (d[1] <= tol) & (d[2] <= tol)
        above = (d[0] >= -tol) & (d[1] >= -tol) & (d[2] >= -tol)
        straddle &= ~(below | above)
    a, b, Fa, Fb, tol = a[straddle], b[straddle], Fa[straddle], Fb[straddle], tol[straddle]
    hit = np.zeros(a.size, dtype=bool)
    for tri_e, f in ((Fa, b), (Fb, a)):
        A, B, C = P[f, 0], P[f, 1], P[f, 2]
        for k in range(3):
            Pk, Qk = V[tri_e[:, k]], V[tri_e[:, (k + 1) % 3]]
            hit |= _segments_cross_triangles(Pk, Qk, A, B, C, tol)
    return reach[np.stack([a[hit], b[hit]], axis=1)]


# Thresholds of the verdict. A seam face is a face with a vertex on the glued boundary.
SEAM_MIN_ANGLE = 10.0  # degrees; the issue-8 target for faces the pipeline makes
BLOW_UP_FACTOR = 3.0  # largest distance from the base, in units of (relief + 10% of the patch size)
# The texture keeps the base's shape: no vertex farther from the base than SHAPE_RELIEF x the
# relief asked plus SHAPE_PATCH x the patch size. Measured on benchmarks/quality.py's 21 height-map
# cases: 1.06-1.52 x the relief asked everywhere but on the bunny's ear tip, a thin lobe whose
# harmonic disk map squeezes the texture, which then balloons off the base (5.2-6.6 x; a flat
# texture 16% of the patch size off it, against 3% elsewhere). Through the balanced map (the
# default) the ear tip is at 2.05-2.23 x, a flat texture at 4%.
SHAPE_RELIEF = 2.0
SHAPE_PATCH = 0.05
# The relief achieved, as the least-squares slope of achieved against asked offsets, lies within
# this factor of 1 (the target is 10%, benchmarks/quality.py tracks it; past this factor the
# relief is lost or doubled). Measured 0.915-1.15 on all cases but the ear tip's 1.24-1.35
# (1.3-2.7 through the harmonic map).
RELIEF_FACTOR = 1.25
# A correspondence whose area stretch (5th-95th percentile) spreads wider than this factor
# marks a patch far from developable in the shape check's message: measured 1.3-2.4 on
# benchmarks/quality.py's patches, 15.6 on the ear tip through the harmonic map (3.6 balanced).
STRETCH_SPREAD = 4.0


def relief_gain(asked, achieved) -> float:
    """The relief achieved against the one asked: the least-squares slope of the ``achieved``
    offsets from the base against the ``asked`` ones (1 when the relief is as asked; NaN when
    the asked offsets are all equal, a flat texture)."""
    a = np.asarray(asked, dtype=np.float64)
    o = np.asarray(achieved, dtype=np.float64)
    a, o = a - a.mean(), o - o.mean()
    spread = float(np.sum(a * a))
    return float(np.sum(a * o) / spread) if spread > 0 else float("nan")


def correspondence_stretch(V_planar, F, base_points) -> np.ndarray:
    """Each face's area on the base (its corners at ``base_points``) over its area in
    ``V_planar`` (the texture laid flat in its own plane, at the scale it was glued at).

    1 everywhere on a developable patch whose disk map is an isometry; a curved patch
    squeezes the texture's faces somewhere (below 1) and stretches them elsewhere.
    """
    import igl

    V_planar, base_points = np.asarray(V_planar, dtype=np.float64), np.asarray(base_points, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    own = igl.doublearea(V_planar, F)
    return igl.doublearea(base_points, F) / np.maximum(own, np.finfo(np.float64).tiny)


def assess_transfer(V, F, texture_faces, seam_vertices, base_points, base_normals, texture_vertices,
                    requested_offsets, patch_diameter: float, handle_positions=None,
                    handle_targets=None, base_seam_min_angle: float = 180.0, energy: float = 0.0,
                    base_size: float | None = None, area_stretch=None, crossings=None,
                    relief_limit=None, flat_crossings: int | None = None) -> dict:
    """Quality figures of a textured mesh and a verdict (``ok``, ``problems``).

    Parameters
    ----------
    V, F : the output mesh.
    texture_faces : (t,) int
        Output faces that came from the texture (the new region).
    seam_vertices : (b,) int
        Output vertices on the glued boundary. The seam band is the base side's faces with a
        vertex there (``seam_min_angle``), the texture's side its faces with a vertex there
        (``texture_seam_min_angle``, their shape the solve's); both are checked against 10°, or
        against the base's own seam faces where those are worse.
    base_points, base_normals : (k, 3)
        For each of ``texture_vertices``, its place on the base patch and the base's unit
        normal there (from the disk-map correspondence).
    texture_vertices : (k,) int
        Output ids of the texture's vertices.
    requested_offsets : (k,) float
        The offset along the base normal that each of ``texture_vertices`` was asked for
        (the heights ε of eq. 27, mesh units); its peak-to-valley is the requested relief.
    patch_diameter : float
        The patch's size (boundary length / π).
    handle_positions, handle_targets : (h, 3), optional
        Where the handle vertices ended and where they were pulled.
    base_seam_min_angle : float
        The input base's own smallest angle among its faces along the patch boundary (a seam
        face below 10° is only a problem when it is worse than the base there).
    energy : float
        The solver's final energy (non-finite is a failure).
    base_size : float, optional
        The base's size (its bounding box's diagonal). A relief that reaches beyond it is a
        problem even when it is the one asked for: the output is then mostly texture (a
        ``height`` meant in mesh units, say, where it is a fraction of the patch diameter).
    area_stretch : (t,) float, optional
        For each texture face, its area on the base under the correspondence over its area
        in the texture's own plane (:func:`correspondence_stretch`). Its 5th and 95th
        percentiles are reported; where the texture does not keep the base's shape they say
        whether the correspondence squeezes it (a patch far from developable).
    crossings : (k, 2) int, optional
        ``self_intersecting_pairs(V, F, texture_faces)`` where the caller has it already.
    relief_limit : (k,) float, optional
        For each of ``texture_vertices``, the factor its requested offset was cut to where the
        base left the relief no room (``transfer(limit_relief=True)``), 1 elsewhere. The
        figures still compare with the relief requested; a relief-gain complaint says how
        many vertices were cut.
    flat_crossings : int, optional
        The crossing pairs of the texture laid flat on the base (every texture vertex at its
        place on the patch, no relief), where the caller measured them (``transfer``: after a
        relief cut that removed none of the crossings): a complaint about crossings then says
        that the texture crosses itself even there, and that cutting the relief did not help.

    Returns
    -------
    dict
        JSON-serialisable: ``flipped_faces``, ``self_intersections``, ``seam_min_angle``,
        ``seam_faces_below_10deg``, ``seam_max_crease``, ``relief_requested``,
        ``relief_measured`` (peak-to-valley of the offsets from the base), ``relief_gain`` (the
        least-squares slope of the achieved offsets against the requested ones: 1 when the
        relief is reproduced at its asked-for amplitude; the low-frequency shape error
        between handles does not bias it), ``max_distance_from_base``, ``area_stretch`` (the
        5th and 95th percentiles above, when given), ``handle_residual_max``,
        ``handle_residual_rms``, ``relief_limited_vertices`` (when ``relief_limit`` is given),
        ``ok``, ``problems`` (a list of sentences).
    """
    V, F = np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64)
    texture_faces = np.asarray(texture_faces, dtype=np.int64)
    on_seam = np.zeros(V.shape[0], dtype=bool)
    on_seam[np.asarray(seam_vertices, dtype=np.int64)] = True
    problems = []

    finite = bool(np.isfinite(V).all() and np.isfinite(energy))
    if not finite:
        problems.append("the output has non-finite coordinates or the energy is not finite")
        return {"ok": False, "problems": problems, "finite": False}

    # Folds: the face normal against the base normal at its corners' places.
    corner_normal = np.zeros((V.shape[0], 3))
    corner_normal[np.asarray(texture_vertices)] = base_normals
    ref = corner_normal[F[texture_faces]].sum(axis=1)
    flipped = flipped_faces(V, F, ref, texture_faces)

    crossing = self_intersecting_pairs(V, F, texture_faces) if crossings is None else np.asarray(crossings)

    # Only the faces along the seam matter here (a large base has millions of others).
    seam_faces = texture_faces[on_seam[F[texture_faces]].any(axis=1)]
    is_texture = np.zeros(F.shape[0], dtype=bool)
    is_texture[texture_faces] = True
    base_seam = np.flatnonzero(~is_texture & on_seam[F].any(axis=1))
    tex_angles = triangle_angles(V, F[seam_faces]).min(axis=1)
    base_angles = triangle_angles(V, F[base_seam]).min(axis=1)
    texture_seam_min = float(tex_angles.min()) if seam_faces.size else 180.0
    seam_min = float(base_angles.min()) if base_seam.size else 180.0
    below = int((base_angles < SEAM_MIN_ANGLE).sum())
    seam_edges = np.concatenate([F[seam_faces][:, [0, 1]], F[seam_faces][:, [1, 2]], F[seam_faces][:, [2, 0]]])
    seam_edges = seam_edges[on_seam[seam_edges].all(axis=1)]
    crease = dihedral_angles(V, F[np.concatenate([seam_faces, base_seam])], seam_edges)
    seam_crease = float(np.nanmax(crease)) if np.isfinite(crease).any() else 0.0

    offset = np.sum((V[np.asarray(texture_vertices)] - base_points) * base_normals, axis=1)
    relief_measured = float(offset.max() - offset.min())
    asked = np.asarray(requested_offsets, dtype=np.float64)
    relief_requested = float(np.ptp(asked))
    gain = relief_gain(asked, offset)
    distance = float(np.abs(offset).max())
    out = {
        "finite": True,
        "flipped_faces": int(flipped.size),
        "self_intersections": int(crossing.shape[0]),
        "seam_min_angle": seam_min,
        "seam_faces_below_10deg": below,
        "texture_seam_min_angle": texture_seam_min,
        "base_seam_min_angle": float(base_seam_min_angle),
        "seam_max_crease": seam_crease,
        "relief_requested": float(relief_requested),
        "relief_measured": relief_measured,
        "relief_gain": gain,
        "max_distance_from_base": distance,
    }
    spread_note = ""
    if area_stretch is not None:
        lo, hi = (float(q) for q in np.percentile(np.asarray(area_stretch, dtype=np.float64), [5, 95]))
        out["area_stretch"] = [lo, hi]
        if hi > STRETCH_SPREAD * lo:
            spread_note = (f"; the disk map spreads the texture's faces over {lo:.2g}-{hi:.2g} x their own area on "
                           "the base (5th-95th percentile): the patch is far from developable, a smaller or "
                           "flatter patch keeps the texture's shape")
    limited = 0
    if relief_limit is not None:
        limited = int(np.sum(np.asarray(relief_limit) < 1))
        out["relief_limited_vertices"] = limited
    if handle_positions is not None and len(handle_positions):
        res = np.linalg.norm(np.asarray(handle_positions) - np.asarray(handle_targets), axis=1)
        out["handle_residual_max"] = float(res.max())
        out["handle_residual_rms"] = float(np.sqrt(np.mean(res**2)))

    if flipped.size:
        problems.append(f"{flipped.size} texture faces are folded (their normal opposes the base's)")
    if crossing.shape[0]:
        flat = ""
        if flat_crossings:
            flat = (f"; laid flat on the base, with no relief, the texture crosses itself already ({flat_crossings} "
                    "pairs): the patch's surface comes closer to itself than the texture's faces can follow (a slit "
                    "or a narrow gap), and cutting the relief did not remove them; choose a patch that avoids it")
            out["flat_crossings"] = int(flat_crossings)
        problems.append(f"{crossing.shape[0]} pairs of faces intersect each other{flat}")
    # Both sides of the seam are held to 10°, or to the base's own seam faces where those are
    # worse; the texture's side is the pipeline's own making.
    seam_floor = min(SEAM_MIN_ANGLE, base_seam_min_angle)
    if below and seam_min < seam_floor:
        problems.append(f"{below} seam faces have an angle under {SEAM_MIN_ANGLE:g}° (smallest {seam_min:.2f}°)")
    if texture_seam_min < seam_floor:
        thin = int((tex_angles < seam_floor).sum())
        problems.append(f"{thin} texture faces along the seam have an angle under {seam_floor:.3g}° (smallest "
                        f"{texture_seam_min:.2f}°; the base's own seam faces go down to {base_seam_min_angle:.3g}°): "
                        "slivers that shade as streaks")
    bound = BLOW_UP_FACTOR * (relief_requested + 0.1 * patch_diameter)
    if distance > bound:
        problems.append(f"the texture strays {distance:.4g} from the base, more than {BLOW_UP_FACTOR:g} x (relief "
                        f"{relief_requested:.4g} + 10% of the patch size): a blow-up")
    elif distance > SHAPE_RELIEF * relief_requested + SHAPE_PATCH * patch_diameter:
        problems.append(f"the texture does not keep the base's shape: it lies up to {distance:.4g} off the base, "
                        f"more than {SHAPE_RELIEF:g} x the relief asked ({relief_requested:.4g}) + "
                        f"{SHAPE_PATCH:.0%} of the patch size ({patch_diameter:.4g}){spread_note}")
    if np.isfinite(gain) and not 1.0 / RELIEF_FACTOR <= gain <= RELIEF_FACTOR:
        cut = (f"; the relief was cut at {limited} vertices, where faces crossed: the base's creases leave it no "
               "more room there" if limited else "")
        problems.append(f"the relief achieved is {gain:.2f} x the relief asked (the slope of the offsets from the "
                        f"base against the asked ones), outside {1 / RELIEF_FACTOR:.2f}-{RELIEF_FACTOR:.2f}{cut}")
    if base_size is not None and relief_measured > base_size:
        problems.append(f"the relief reaches {relief_measured:.4g} (peak to valley), more than the base's own size "
                        f"{base_size:.4g} (its bounding box's diagonal): check height= (a fraction of the patch "
                        "diameter) or relief= (mesh units)")
    out["ok"] = not problems
    out["problems"] = problems
    return out
