"""Seam relaxation: even out the texture's triangles next to the glued boundary.

The texture's boundary is glued onto the patch boundary, a polyline of mesh edges with
corners, whose spacing and turns the texture's own boundary does not have. The solve keeps
the texture's detail everywhere, so at those corners and where the spacings differ the first
rings of texture faces are squeezed into slivers (the quality report's
``texture_seam_min_angle``), which render as shading streaks along the seam.

:func:`relax_seam` works on the faces around the texture vertices of the first two rings
inside the boundary. It flips edges towards Delaunay where the two faces are nearly coplanar
(within 20°: the surface keeps its shape) and the flip widens their smallest angle, then
moves those vertices along the texture's own surface (perpendicular to its vertex normal, so
the shape is kept to first order) towards the mean of their neighbours or a third of an edge
along one of eight tangent directions, one independent set of vertices at a time, each taking
the move that makes the smallest angle of its faces largest, and none where no move makes it
larger (a vertex that none helps while a face of its is under 10° then tries a ninth of an
edge along the same directions); twice. Neither turns a face against the base normal or against the
surface it was part of. Boundary vertices (the base's), handle vertices and everything
further inside stay where the solve put them.
"""

from __future__ import annotations

import numpy as np

from ..quality import corner_angle, smallest_angles


def _adjacency(F, n_vertices):
    import scipy.sparse as sp

    rows = np.concatenate([F[:, 0], F[:, 1], F[:, 2], F[:, 1], F[:, 2], F[:, 0]])
    cols = np.concatenate([F[:, 1], F[:, 2], F[:, 0], F[:, 0], F[:, 1], F[:, 2]])
    return sp.csr_matrix((np.ones(rows.size, dtype=bool), (rows, cols)), shape=(n_vertices, n_vertices))


def _rings(F, seeds, n_vertices, depth):
    """Vertices within ``depth`` edge rings of ``seeds`` (the seeds excluded)."""
    A = _adjacency(F, n_vertices)
    reached = np.zeros(n_vertices, dtype=bool)
    reached[seeds] = True
    front = reached.copy()
    for _ in range(depth):
        front = (A @ front) & ~reached
        reached |= front
    reached[seeds] = False
    return np.flatnonzero(reached)


def _colour(A, vertices):
    """A greedy colouring of ``vertices`` so that no two neighbours share a colour."""
    colour = [-1] * A.shape[0]
    ind, ptr = A.indices.tolist(), A.indptr.tolist()
    for v in vertices.tolist():
        used = {colour[w] for w in ind[ptr[v]:ptr[v + 1]]}
        c = 0
        while c in used:
            c += 1
        colour[v] = c
    return np.asarray(colour, dtype=np.int64)


# Tangent directions a free vertex also tries a step along (besides the step towards its
# neighbours' mean). With them the texture's smallest seam angle over benchmarks/quality.py's 21
# MVE height-map cases went from 8.6-23.7° to 11.1-26.2° (up on 18, within 0.1° on 3), and on
# three_peaks on the demo patch from 6.2° to 11.1°.
DIRECTIONS = 8
FINE_BELOW_DEG = 10.0  # the quality gate's seam angle (quality.SEAM_MIN_ANGLE)


def _cross(u, w):
    """``np.cross`` over the last axis, written out (its axis handling cost the candidates'
    many small calls more than the arithmetic)."""
    out = np.empty(np.broadcast_shapes(u.shape, w.shape))
    out[..., 0] = u[..., 1] * w[..., 2] - u[..., 2] * w[..., 1]
    out[..., 1] = u[..., 2] * w[..., 0] - u[..., 0] * w[..., 2]
    out[..., 2] = u[..., 0] * w[..., 1] - u[..., 1] * w[..., 0]
    return out


def _cosines(a, b):
    return np.sum(a * b, axis=1) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-300)


def _flip_band(V, F, band, corner_normals, max_dihedral: float, edges: set, on_boundary):
    """Lawson flips over the edges between two faces of ``band``: an edge whose opposite angles
    add up to more than π is flipped when the four corners are nearly coplanar (the normals of
    the two faces, or of the two faces the flip makes, within ``max_dihedral`` radians: the
    surface keeps its shape), the flip widens their
    smallest angle, and neither new face turns against the sum of its corners'
    ``corner_normals`` (the quality report's fold test). ``edges`` (all undirected
    edges of ``F`` as ``(min, max)``) is kept up to date. Returns the number of flips."""
    flips = 0
    cos_max = np.cos(max_dihedral)
    n = V.shape[0]
    for _ in range(4):
        faces = np.flatnonzero(band)
        # Half-edges u -> v of the band's faces, with the face and the opposite corner.
        u = F[faces].ravel()
        v = F[faces][:, [1, 2, 0]].ravel()
        opp = F[faces][:, [2, 0, 1]].ravel()
        owner = np.repeat(faces, 3)
        key = np.minimum(u, v) * n + np.maximum(u, v)
        order = np.argsort(key, kind="stable")
        k_sorted = key[order]
        pair = np.flatnonzero(k_sorted[1:] == k_sorted[:-1])
        i, j = order[pair], order[pair + 1]  # the two half-edges of an interior edge
        if i.size == 0:
            break
        ang = corner_angle(V[opp[i]], V[u[i]], V[v[i]]) + corner_angle(V[opp[j]], V[u[j]], V[v[j]])
        nf = np.cross(V[F[owner[i], 1]] - V[F[owner[i], 0]], V[F[owner[i], 2]] - V[F[owner[i], 0]])
        ng = np.cross(V[F[owner[j], 1]] - V[F[owner[j], 0]], V[F[owner[j], 2]] - V[F[owner[j], 0]])
        cos = _cosines(nf, ng)
        # The four corners are nearly coplanar when either diagonal's two faces are: a sliver's
        # own normal is round-off (measured: a 1.3° face at a corner of camelhead's seam), but
        # the other diagonal's well-shaped faces then show the quad is flat.
        Pa, Pb, Pp, Pq = V[u[i]], V[v[i]], V[opp[i]], V[opp[j]]
        cos_new = _cosines(np.cross(Pa - Pp, Pq - Pp), np.cross(Pb - Pq, Pp - Pq))
        flat = (cos >= cos_max) | (cos_new >= cos_max)
        cand = np.flatnonzero((ang > np.pi + 1e-9) & flat & (opp[i] != opp[j]))
        done = set()
        count = 0
        for c in cand[np.argsort(-ang[cand])].tolist():
            f, g = int(owner[i[c]]), int(owner[j[c]])
            if f in done or g in done:
                continue
            a, b, p, q = int(u[i[c]]), int(v[i[c]]), int(opp[i[c]]), int(opp[j[c]])
            if (min(p, q), max(p, q)) in edges:  # would make the mesh non-manifold
                continue
            if on_boundary[p] and on_boundary[q] and (on_boundary[a] or on_boundary[b]):
                continue  # a face with all three corners on the glued boundary: pinned flat there
            new = np.array([[p, a, q], [q, b, p]])
            P = V[new]
            nrm = np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0])
            if np.any(np.sum(nrm * corner_normals[new].sum(axis=1), axis=1) <= 0):
                continue
            # Nor against the surface there (the two faces' area-weighted normal, in which a
            # sliver's round-off normal weighs nothing): a non-convex quad's other diagonal
            # would lay one face over the other.
            if np.any(nrm @ (nf[c] + ng[c]) <= 0):
                continue
            if smallest_angles(P).min() <= smallest_angles(V[F[[f, g]]]).min() + 1e-12:
                continue
            F[f], F[g] = new
            edges.discard((min(a, b), max(a, b)))
            edges.add((min(p, q), max(p, q)))
            done.update((f, g))
            count += 1
        flips += count
        if count == 0:
            break
    return flips


def _incident(F, vertices):
    """The faces around each of ``vertices``: ``(len(vertices), width)`` ids and the padding mask."""
    order = np.argsort(F.ravel(), kind="stable")
    owner = F.ravel()[order]
    start = np.searchsorted(owner, vertices)
    stop = np.searchsorted(owner, vertices, side="right")
    width = int((stop - start).max())
    incident = -np.ones((vertices.size, width), dtype=np.int64)
    for j in range(width):
        has = start + j < stop
        incident[has, j] = order[start[has] + j] // 3
    pad = incident < 0
    return np.where(pad, 0, incident), pad


def relax_seam(V, F, boundary, normals, fixed=(), depth: int = 2, sweeps: int = 6, rate: float = 0.5,
               max_dihedral_deg: float = 20.0):
    """Edge flips and tangential smoothing of the texture's first ``depth`` rings inside ``boundary``.

    Parameters
    ----------
    V, F : the texture mesh (solved positions), ``(n, 3)`` and ``(m, 3)``.
    boundary : its glued boundary vertices (never moved).
    normals : ``(n, 3)`` the base normal at each texture vertex: a flip or move that would turn a
        face's normal against the sum of its corners' is refused (the quality report's fold
        test). Moves follow the texture's own surface (perpendicular to its vertex normal).
    fixed : vertices not to move either (handles).

    Returns
    -------
    V_new, F_new, moved, flipped
        The relaxed positions and faces (copies), how many vertices moved and edges flipped.
    """
    V = np.array(V, dtype=np.float64)
    F = np.array(F, dtype=np.int64)
    n = V.shape[0]
    free = _rings(F, np.asarray(boundary, dtype=np.int64), n, depth)
    free = np.setdiff1d(free, np.asarray(fixed, dtype=np.int64))
    if free.size == 0:
        return V, F, 0, 0
    N = np.asarray(normals, dtype=np.float64)
    N = N / np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-300)
    moved = np.zeros(n, dtype=bool)
    flipped = 0
    on_boundary = np.zeros(n, dtype=bool)
    on_boundary[np.asarray(boundary, dtype=np.int64)] = True
    pairs = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    edges = set(zip(pairs.min(axis=1).tolist(), pairs.max(axis=1).tolist()))
    for _ in range(2):
        # Flips (a sliver at a corner of the boundary is a matter of connectivity) over the
        # faces with a free vertex, then smoothing of the free vertices.
        flipped += _flip_band(V, F, np.isin(F, free).any(axis=1), N, np.radians(max_dihedral_deg), edges,
                              on_boundary)
        face_ref = N[F].sum(axis=1)
        A = _adjacency(F, n)
        degree = np.asarray(A[free].sum(axis=1)).ravel()
        colour = _colour(A, free)[free]
        inc, pad = _incident(F, free)

        # What a colour's vertices need and a sweep does not change (the faces stay as they
        # are while the vertices move): their ids, neighbour rows, incident faces and padding.
        groups = []
        for c in range(int(colour.max()) + 1):
            sel = colour == c
            ids = free[sel]
            Ai = A[ids]
            groups.append(dict(ids=ids, Ai=Ai, rows=np.repeat(np.arange(ids.size), np.diff(Ai.indptr)),
                               degree=degree[sel], faces=F[inc[sel]], pad=pad[sel],
                               face_ref=face_ref[inc[sel]]))

        def candidates(g, P0, before, moves):
            """The colour ``g``'s vertices' smallest face angle where each is moved by each of
            ``moves`` (``(k, selected, 3)``), and the smallest cosine-like product of their
            faces' normals with the base's and with their own normals before the move (their
            faces' corners ``P0``, normals ``before``): ``(k, selected)`` each. The vertices of
            one colour share no face, so every candidate of every vertex is evaluated at once."""
            ids, faces, unused = g["ids"], g["faces"], g["pad"]
            own = (faces == ids[:, None, None])[None, ..., None]  # the moved vertex's corner
            P = np.where(own, (V[ids][None] + moves)[:, :, None, None, :], P0[None])
            angles = np.where(unused, np.pi, smallest_angles(P))
            nrm = _cross(P[..., 1, :] - P[..., 0, :], P[..., 2, :] - P[..., 0, :])
            facing = np.minimum(np.sum(nrm * g["face_ref"], axis=-1), np.sum(nrm * before, axis=-1))
            facing = np.where(unused, 1.0, facing)
            return angles.min(axis=-1), facing.min(axis=-1)

        for _ in range(sweeps):
            changed = 0
            for g in groups:
                ids, Ai, rows, deg, pad_g = g["ids"], g["Ai"], g["rows"], g["degree"], g["pad"]
                mean = np.asarray(Ai @ V) / deg[:, None]
                d = mean - V[ids]
                # The colour's faces as they are: their corners and normals serve the tangent
                # plane, the angles to beat and the fold test of every candidate.
                P0 = V[g["faces"]]  # (selected, width, 3, 3)
                before = _cross(P0[..., 1, :] - P0[..., 0, :], P0[..., 2, :] - P0[..., 0, :])
                # Along the texture's own surface (its area-weighted vertex normal), which keeps
                # its shape to first order.
                t = np.where(pad_g[..., None], 0.0, before)
                t = t.sum(axis=1)
                t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-300)
                d -= np.sum(d * t, axis=1, keepdims=True) * t
                # Candidates: the step towards the neighbours' mean, and steps of a third of the
                # vertex's mean edge length along DIRECTIONS directions of its tangent plane
                # (next to a reflex corner of the seam the mean lies at the corner, and a step
                # towards it does not widen the smallest angle); each vertex takes the candidate
                # that widens the smallest angle of its faces most, if any does.
                spacing = np.bincount(rows, np.linalg.norm(V[Ai.indices] - V[ids[rows]], axis=1),
                                      minlength=ids.size) / deg
                e1 = np.cross(t, np.where(np.abs(t[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]]))
                e1 /= np.maximum(np.linalg.norm(e1, axis=1, keepdims=True), 1e-300)
                e2 = np.cross(t, e1)
                angles = 2 * np.pi * np.arange(DIRECTIONS) / DIRECTIONS
                moves = [rate * d] + [(spacing / 3)[:, None] * (np.cos(a) * e1 + np.sin(a) * e2) for a in angles]
                # A colour's vertices share no face: a move changes only its own faces.
                moves = np.stack(moves)
                best = np.where(pad_g, np.pi, smallest_angles(P0)).min(axis=-1)
                after, facing = candidates(g, P0, before, moves)
                choice = np.full(ids.size, -1)
                for k in range(moves.shape[0]):  # the first candidate that widens most wins
                    better = (after[k] > best + 1e-12) & (facing[k] > 0)
                    best = np.where(better, after[k], best)
                    choice = np.where(better, k, choice)
                # A vertex that no such move helps while a face of its is under FINE_BELOW_DEG
                # tries a ninth of an edge along the same directions: a third can overshoot
                # where its faces pull against each other (a cap on a long seam edge, its
                # largest angle 158°: camelhead, benchmarks/random_patches.py).
                stuck = (choice < 0) & (best < np.radians(FINE_BELOW_DEG))
                if stuck.any():
                    fine = moves[1:] * np.where(stuck, 1.0 / 3.0, 0.0)[None, :, None]
                    after, facing = candidates(g, P0, before, fine)
                    for k in range(fine.shape[0]):
                        better = stuck & (after[k] > best + 1e-12) & (facing[k] > 0)
                        best = np.where(better, after[k], best)
                        choice = np.where(better, moves.shape[0] + k, choice)
                    moves = np.concatenate([moves, fine])
                ok = choice >= 0
                V[ids[ok]] += moves[choice[ok], np.flatnonzero(ok)]
                moved[ids[ok]] = True
                changed += int(ok.sum())
            if changed == 0:
                break
    return V, F, int(moved.sum()), int(flipped)
