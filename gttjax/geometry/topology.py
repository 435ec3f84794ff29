"""One-ring topology in NumPy, vectorised over vertices (preprocessing tier)."""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp

from .._arrays import device_array
from .._config import needs_x64
from ..descriptors.rings import OneRings, Rings
from ..errors import NonManifoldError, OrientationError, PatchError


def size_bucket(n: int, minimum: int = 64) -> int:
    """Round ``n`` up to a bucket: 4 buckets per octave (at most 25% padding)."""
    if n <= minimum:
        return minimum
    step = 2 ** max(int(math.floor(math.log2(n))) - 2, 0)
    return int(-(-n // step) * step)


def fixed_bucket(n: int, minimum: int = 64) -> int:
    """Round a count of fixed (Dirichlet) vertices up to a power of two (at least ``minimum``).

    Coarser than :func:`size_bucket`: the fixed rows are only gathered from, so their padding
    costs next to nothing, while each bucket of its own compiles the whole Gauss-Newton step
    again (the boundary of a texture of one row bucket has from 32 to 56 vertices: four
    buckets and four compilations under :func:`size_bucket`, one under this)."""
    return max(int(minimum), 1 << max(int(n) - 1, 0).bit_length())


def valence_bucket(d: int) -> int:
    """Round a maximum valence up to a multiple of 4 (at least 4)."""
    return max(4, -(-d // 4) * 4)


def isin_sorted(a, b) -> np.ndarray:
    """``np.isin(a, b)`` for integer arrays by sorting both (NumPy 2's hash-based ``isin``
    took 6 s on the 4.5M half-edges of a 750k-vertex mesh; this takes about 1 s)."""
    a, b = np.asarray(a).ravel(), np.asarray(b).ravel()
    if a.size == 0 or b.size == 0:
        return np.zeros(a.size, dtype=bool)
    sb = np.sort(b)
    order = np.argsort(a, kind="stable")
    sa = a[order]
    pos = np.minimum(np.searchsorted(sb, sa), sb.size - 1)
    out = np.empty(a.size, dtype=bool)
    out[order] = sb[pos] == sa
    return out


def euler_characteristic(F, n_vertices: int) -> int:
    """``V - E + F`` of a triangle mesh (1 for a disk, 2 - 2g for a closed surface of genus g)."""
    from .validation import _Edges

    F = np.asarray(F, dtype=np.int64)
    # The distinct undirected edges, one integer key each (np.unique over rows, axis=0, took
    # 0.13 s for a 23k-face patch; this takes a few ms).
    edges = _Edges(F, max(int(n_vertices), int(F.max(initial=-1)) + 1)).keys
    return int(n_vertices - edges.size + F.shape[0])


def _link_edges(F: np.ndarray):
    """Per face corner: ``(centre, from, to)`` with ``to`` following ``from`` in the ring."""
    a, b, c = F[:, 0], F[:, 1], F[:, 2]
    centre = np.concatenate([a, b, c])
    frm = np.concatenate([b, c, a])
    to = np.concatenate([c, a, b])
    return centre, frm, to


def boundary_loops(F: np.ndarray, n_vertices: int) -> tuple[np.ndarray, ...]:
    """Ordered boundary loops, each following the direction its faces imply.

    A boundary edge ``a → b`` is a directed face edge without its twin ``b → a``; each loop
    walks those edges (so it runs counter-clockwise seen from the normal side, for a disk
    whose faces are counter-clockwise). Loops are returned longest first.
    """
    src = F.ravel()
    dst = F[:, [1, 2, 0]].ravel()
    key = src.astype(np.int64) * n_vertices + dst
    twin = dst.astype(np.int64) * n_vertices + src
    is_bnd = ~isin_sorted(key, twin)
    bs, bd = src[is_bnd], dst[is_bnd]
    if bs.size == 0:
        return ()
    if np.unique(bs).size != bs.size:
        v = int(np.flatnonzero(np.bincount(bs) > 1)[0])
        raise NonManifoldError(f"vertex {v} lies on more than one boundary fan (a bow-tie vertex)")
    succ = np.full(n_vertices, -1, dtype=np.int64)
    succ[bs] = bd
    seen = np.zeros(n_vertices, dtype=bool)
    loops = []
    for start in bs:
        if seen[start]:
            continue
        loop = [start]
        seen[start] = True
        v = succ[start]
        while v != start:
            loop.append(v)
            seen[v] = True
            v = succ[v]
        loops.append(np.asarray(loop, dtype=np.int64))
    loops.sort(key=len, reverse=True)
    return tuple(loops)


@needs_x64
def build_one_rings(
    F, n_vertices: int | None = None, *, centers=None, vertex_bucket: int | None = None
) -> OneRings:
    """Counter-clockwise one-rings of all interior vertices, padded for the JAX tier.

    Parameters
    ----------
    F : (m, 3) int array
        Consistently oriented triangles of an edge-manifold mesh (see
        :func:`gttjax.geometry.validate_mesh`); any genus, with or without boundary.
    n_vertices : int, optional
        Number of vertices (default ``F.max() + 1``).
    centers : (k,) int array, optional
        Build rows for these vertices only, in this order (default: every interior vertex,
        ascending). Each must be interior, else :class:`~gttjax.errors.PatchError`.
    vertex_bucket : int, optional
        Row count for padded vertex arrays (default: ``size_bucket(n_vertices)``).

    Returns
    -------
    OneRings
        Rows for every vertex whose faces close up around it, ring order consistent with
        the face orientation, ``D`` = max valence rounded up to a multiple of 4, rows and
        vertex count rounded up to size buckets.

    Raises
    ------
    OrientationError
        A directed edge appears in two faces.
    NonManifoldError
        A vertex whose faces form more than one fan.
    """
    F = np.asarray(F, dtype=np.int64)
    nv = int(F.max()) + 1 if n_vertices is None else int(n_vertices)
    centre, frm, to = _link_edges(F)
    key = centre * nv + frm
    order = np.argsort(key, kind="stable")
    skey, sto = key[order], to[order]
    dup = np.flatnonzero(skey[1:] == skey[:-1])
    if dup.size:
        k = skey[dup[0]]
        raise OrientationError(
            f"faces are not consistently oriented: edge ({k % nv}, {k // nv}) is traversed "
            "twice in the same direction"
        )
    counts = np.bincount(centre, minlength=nv)
    # A vertex is interior when every link edge's end is also some link edge's start.
    end_key = centre * nv + to
    pos = np.searchsorted(skey, end_key)
    pos_c = np.minimum(pos, skey.size - 1)
    closes = skey[pos_c] == end_key
    open_vertex = np.zeros(nv, dtype=bool)
    np.logical_or.at(open_vertex, centre, ~closes)
    closed = (counts > 0) & ~open_vertex
    if centers is None:
        interior = np.flatnonzero(closed)
    else:
        interior = np.asarray(centers, dtype=np.int64)
        if interior.size and not closed[interior].all():
            bad = interior[~closed[interior]]
            raise PatchError(
                f"vertices {', '.join(map(str, bad[:5]))} ({bad.size} in all) need a closed one-ring "
                "but lie on the mesh boundary or in no face"
            )
    valence = counts[interior]

    def successor(c, v):
        p = np.searchsorted(skey, c * nv + v)
        return sto[np.minimum(p, skey.size - 1)]

    dmax = int(valence.max()) if interior.size else 0
    first = np.searchsorted(skey, interior * nv)
    ring = np.zeros((interior.size, max(dmax, 1)), dtype=np.int64)
    ring[:, 0] = frm[order][first]
    for k in range(1, dmax):
        ring[:, k] = successor(interior, ring[:, k - 1])
    # Walking `valence` steps must close the cycle; otherwise the faces form several fans.
    if interior.size:
        closes_up = successor(interior, ring[np.arange(interior.size), valence - 1]) == ring[:, 0]
        slots = np.arange(ring.shape[1])[None, :]
        valid = slots < valence[:, None]
        r = np.where(valid, ring, -1 - slots)
        srt = np.sort(r, axis=1)
        distinct = ~np.any((srt[:, 1:] == srt[:, :-1]) & (srt[:, 1:] >= 0), axis=1)
        bad = ~(closes_up & distinct)
        if bad.any():
            raise NonManifoldError(
                f"vertex {int(interior[np.flatnonzero(bad)[0]])} is not manifold: its faces form "
                f"more than one fan ({int(bad.sum())} such vertices)"
            )
    bucket = size_bucket(nv) if vertex_bucket is None else int(vertex_bucket)
    return _pad(ring, valence, interior, nv, boundary_loops(F, nv), bucket)


def _pad(ring, valence, interior, nv, loops, vertex_bucket) -> OneRings:
    n = interior.size
    D = valence_bucket(int(valence.max()) if n else 1)
    rows = size_bucket(max(n, 1))
    slots = np.arange(D)[None, :]
    mask = slots < valence[:, None]
    first = ring[:, :1] if n else np.zeros((0, 1), np.int64)
    nbr = np.where(mask, np.pad(ring, ((0, 0), (0, D - ring.shape[1]))), first)
    cyc_next = (slots + 1) % valence[:, None]
    cyc_prev = (slots - 1) % valence[:, None]
    nxt = np.where(mask, np.take_along_axis(nbr, cyc_next, axis=1), first)
    prv = np.where(mask, np.take_along_axis(nbr, cyc_prev, axis=1), first)

    def pad_rows(a):
        if n == 0:
            return np.zeros((rows,) + a.shape[1:], a.dtype)
        return np.concatenate([a, np.repeat(a[:1], rows - n, axis=0)])

    arrays = {
        "centers": pad_rows(interior),
        "neighbors": pad_rows(nbr),
        "next": pad_rows(nxt),
        "prev": pad_rows(prv),
        "next_slot": pad_rows(np.where(mask, cyc_next, 0)),
        "mask": pad_rows(mask),
        "row_mask": np.arange(rows) < n,
    }
    rings = Rings(**{k: device_array(v) for k, v in arrays.items()})
    return OneRings(
        n_vertices=nv,
        interior=interior,
        valence=valence,
        boundary_loops=loops,
        vertex_bucket=vertex_bucket,
        rings=rings,
        numpy=arrays,
    )


def column_colouring(neighbors, mask, row_mask, seed: int = 0) -> np.ndarray:
    """Colours of the unknowns such that no residual row touches two unknowns of one colour.

    A row of the MVE Jacobian (one per unknown) touches its vertex and its one-ring; a fold
    barrier row touches a face's corners, which are one another's neighbours. So two unknowns
    may share a colour when they are neither neighbours nor have a neighbour in common: a
    distance-2 colouring of the one-ring graph. Greedy (each vertex takes the smallest colour
    its distance-2 neighbours do not have), in vectorised rounds of locally-first vertices
    under a fixed random order (Jones-Plassmann). Padding rows get colour 0 (their Jacobian
    row is the identity: no other column reaches it). One Jacobian-vector product per colour
    and coordinate then recovers every block (:meth:`gttjax.solvers.gauss_newton.GaussNewtonModel.factor`).
    """
    nbr, mask, row_mask = np.asarray(neighbors), np.asarray(mask), np.asarray(row_mask)
    rows = nbr.shape[0]
    n = int(row_mask.sum())
    colours = np.zeros(rows, dtype=np.int64)
    if n == 0:
        return colours
    keep = mask[:n] & (nbr[:n] < n)
    i = np.broadcast_to(np.arange(n)[:, None], keep.shape)[keep]
    j = nbr[:n][keep]
    diag = np.arange(n)
    A = sp.csr_matrix((np.ones(i.size + n), (np.concatenate([i, diag]), np.concatenate([j, diag]))), shape=(n, n))
    A = ((A + A.T) != 0).astype(np.int32)
    G = (A @ A).tocsr()
    G.setdiag(0)
    G.eliminate_zeros()
    G.sort_indices()
    deg = np.diff(G.indptr)
    used = np.zeros((n, int(deg.max(initial=0)) + 1), dtype=bool)
    order = np.random.default_rng(seed).permutation(n)
    out = np.full(n, -1, dtype=np.int64)
    # Rounds over the edges between uncoloured vertices only (row-sorted; the set shrinks fast).
    r_e, c_e = np.repeat(np.arange(n), deg), G.indices
    uncoloured = np.ones(n, dtype=bool)
    while uncoloured.any():
        latest = np.full(n, -1)  # the latest uncoloured distance-2 neighbour in the order
        if r_e.size:
            starts = np.concatenate([[0], np.flatnonzero(np.diff(r_e)) + 1])
            latest[r_e[starts]] = np.maximum.reduceat(order[c_e], starts)
        sel = uncoloured & (order > latest)
        out[sel] = np.argmin(used[sel], axis=1)
        hit = sel[c_e]
        used[r_e[hit], out[c_e[hit]]] = True
        uncoloured &= ~sel
        keep = uncoloured[r_e] & uncoloured[c_e]
        r_e, c_e = r_e[keep], c_e[keep]
    colours[:n] = out
    return colours
