"""Mesh validation: every requirement gttjax places on an input mesh, with clear errors."""

from __future__ import annotations

import functools

import numpy as np

from ..errors import (
    DegenerateGeometryError,
    MeshValidationError,
    NonManifoldError,
    OrientationError,
)


def _ids(a, limit=5) -> str:
    a = np.asarray(a).ravel()
    head = ", ".join(str(int(x)) for x in a[:limit])
    return head + (f", ... ({a.size} in all)" if a.size > limit else "")


def as_mesh_arrays(V, F) -> tuple[np.ndarray, np.ndarray]:
    """``(V, F)`` as C-contiguous float64 ``(n, 3)`` and int64 ``(m, 3)`` NumPy arrays."""
    V = np.ascontiguousarray(np.asarray(V, dtype=np.float64))
    F_in = np.asarray(F)
    if V.ndim != 2 or V.shape[1] != 3:
        raise MeshValidationError(f"vertices must have shape (n, 3), got {V.shape}")
    if F_in.ndim != 2 or F_in.shape[1] != 3:
        raise MeshValidationError(
            f"faces must be triangles of shape (m, 3), got {F_in.shape}; triangulate polygons first"
        )
    if F_in.size and not np.issubdtype(F_in.dtype, np.integer):
        if not np.all(F_in == np.round(F_in)):
            raise MeshValidationError("face indices must be integers")
    return V, np.ascontiguousarray(F_in.astype(np.int64))


def _prefix(what: str | None) -> str:
    return f"{what}: " if what else ""


def check_mesh_arrays(V, F, *, what: str | None = "mesh") -> tuple[np.ndarray, np.ndarray]:
    """The cheap part of :func:`validate_mesh`, linear in the mesh's size: shapes, integer
    indices in range, finite coordinates. Run before any native (libigl) call, which can crash
    the process on out-of-range indices."""
    try:
        V, F = as_mesh_arrays(V, F)
    except (TypeError, ValueError) as exc:
        if isinstance(exc, MeshValidationError):
            raise
        raise MeshValidationError(f"{_prefix(what)}vertices and faces must be numeric arrays ({exc})") from exc
    if F.shape[0] == 0:
        raise MeshValidationError(f"{what or 'the mesh'} has no faces")
    if F.min() < 0 or F.max() >= V.shape[0]:
        bad = np.flatnonzero((F < 0).any(1) | (F >= V.shape[0]).any(1))
        raise MeshValidationError(f"{_prefix(what)}faces {_ids(bad)} index vertices outside 0..{V.shape[0] - 1}")
    finite = np.isfinite(V).all(axis=1)
    if not finite.all():
        raise MeshValidationError(f"{_prefix(what)}vertices {_ids(np.flatnonzero(~finite))} have NaN or inf "
                                  "coordinates")
    return V, F


def check_faces_not_degenerate(V, F, face_ids=None, *, what: str | None = "mesh") -> None:
    """Raise :class:`DegenerateGeometryError` if a face (of ``face_ids``) repeats a vertex or has
    zero area (relative to the mesh's size)."""
    sub = F if face_ids is None else F[face_ids]
    ids = np.arange(F.shape[0]) if face_ids is None else np.asarray(face_ids)
    repeated = (sub[:, 0] == sub[:, 1]) | (sub[:, 1] == sub[:, 2]) | (sub[:, 2] == sub[:, 0])
    if repeated.any():
        raise DegenerateGeometryError(f"{_prefix(what)}faces {_ids(ids[repeated])} repeat a vertex")
    # The cross product column by column: the same values as np.cross on (m, 3) rows, at 40%
    # of its time on a 2.3M-face base.
    x = [np.ascontiguousarray(V[:, k]) for k in range(3)]
    u = [x[k][sub[:, 1]] - x[k][sub[:, 0]] for k in range(3)]
    w = [x[k][sub[:, 2]] - x[k][sub[:, 0]] for k in range(3)]
    double_area = np.sqrt((u[1] * w[2] - u[2] * w[1]) ** 2 + (u[2] * w[0] - u[0] * w[2]) ** 2
                          + (u[0] * w[1] - u[1] * w[0]) ** 2)
    scale = max(float(np.ptp(V, axis=0).max()), np.finfo(float).tiny)
    zero = double_area <= 1e-14 * scale * scale
    if zero.any():
        raise DegenerateGeometryError(f"{_prefix(what)}faces {_ids(ids[zero])} have zero area")


def validate_mesh(V, F, *, allow_unreferenced: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Check that ``(V, F)`` is a mesh gttjax can work with, and return it as NumPy arrays.

    Checks, in order: triangle faces, indices in range, finite coordinates, no face that
    repeats a vertex, no zero-area face, no duplicate face, every vertex used, every edge
    shared by at most two faces, consistent orientation, manifold vertices.

    Raises
    ------
    MeshValidationError
        Wrong shapes, out-of-range indices, non-finite coordinates, unreferenced vertices.
    DegenerateGeometryError
        A face repeats a vertex, has zero area, or duplicates another face.
    NonManifoldError
        An edge in three or more faces, or a vertex whose faces form several fans.
    OrientationError
        Two faces traverse a shared edge in the same direction.
    """
    V, F, _ = validated_mesh(V, F, allow_unreferenced=allow_unreferenced)
    return V, F


def validated_mesh(V, F, *, allow_unreferenced: bool = False) -> tuple[np.ndarray, np.ndarray, int]:
    """:func:`validate_mesh`, and the number of boundary edges it found on the way (0: the mesh
    is closed), so that a caller who needs both sorts the half-edges once."""
    V, F = check_mesh_arrays(V, F, what=None)
    check_faces_not_degenerate(V, F, what=None)
    edges = _Edges(F, V.shape[0])
    if _may_repeat_a_face(edges, F.shape[0]):
        _check_no_repeated_faces(F, V.shape[0])
    used = np.zeros(V.shape[0], dtype=bool)
    used[F.ravel()] = True
    if not allow_unreferenced and not used.all():
        raise MeshValidationError(
            f"vertices {_ids(np.flatnonzero(~used))} belong to no face; remove them "
            "(load_mesh does so by default)"
        )
    _check_edges(F, V.shape[0], edges)
    _check_vertex_fans(F, V.shape[0], used, edges)
    return V, F, int(edges.lone.size)


def _may_repeat_a_face(e: "_Edges", m: int) -> bool:
    """Whether a face of the half-edges ``e`` (of ``m`` faces, none repeating a vertex) can
    appear twice: a face and its copy share all three edges, so each of them is in three
    or more faces, or traversed twice the same way (the copy in the same orientation), or
    the two faces meet across all three edges and nothing else (the copy flipped: a closed
    two-face pillow). False proves that no face repeats, without sorting the faces."""
    if e.overfull.any() or e.same_way.any():
        return True
    across = np.full(3 * m, -1, dtype=np.int64)  # the face on the other side of each half-edge
    across[e.h1], across[e.h2] = e.h2 // 3, e.h1 // 3
    across = across.reshape(m, 3)
    return bool(((across[:, 0] >= 0) & (across[:, 0] == across[:, 1]) & (across[:, 1] == across[:, 2])).any())


def _check_no_repeated_faces(F: np.ndarray, n: int) -> None:
    """Raise :class:`DegenerateGeometryError` naming the faces that appear more than once."""
    canon = np.sort(F, axis=1)
    # One integer per face (exact while n³ fits in int64) sorts far faster than rows.
    keys = (canon[:, 0] * n + canon[:, 1]) * n + canon[:, 2] if n < 2_000_000 else canon
    # (Stable: faster on a mesh's face order, as in _Edges.)
    sorted_keys = np.sort(keys, kind="stable") if keys.ndim == 1 else keys[np.lexsort(keys.T[::-1])]
    repeat = sorted_keys[1:] == sorted_keys[:-1]
    if (repeat if repeat.ndim == 1 else repeat.all(axis=1)).any():  # only then find which (a slower sort)
        _, first, counts = np.unique(keys, axis=0 if keys.ndim == 2 else None, return_index=True, return_counts=True)
        raise DegenerateGeometryError(f"faces {_ids(first[counts > 1])} appear more than once")


class _Edges:
    """The half-edges of ``F`` sorted by their undirected edge, once for every check.

    Half-edge ``h = 3f + k`` runs from ``F[f, k]`` to ``F[f, (k + 1) % 3]``. ``order`` sorts
    them by undirected edge; ``h1, h2`` are the two half-edges of each edge shared by
    two faces, ``lone`` those of the boundary edges. One sort of the 3m half-edges serves the
    edge, orientation, fan and watertightness checks (each used to sort them again).
    """

    def __init__(self, F: np.ndarray, nv: int):
        self.src = F.ravel()
        self.dst = F[:, [1, 2, 0]].ravel()
        und = np.minimum(self.src, self.dst).astype(np.int64) * nv + np.maximum(self.src, self.dst)
        # A stable sort: NumPy's (timsort for 64-bit keys) takes the runs of a mesh's face order
        # (one-off timing at 1.15M vertices, 3.5M half-edges: 0.22 s against 0.58 s for the
        # default introsort; with the faces shuffled 0.67 s against 0.77 s).
        self.order = np.argsort(und, kind="stable")
        su = und[self.order]
        starts = np.flatnonzero(np.concatenate([[True], su[1:] != su[:-1]])) if su.size else np.zeros(0, np.int64)
        self.counts = np.diff(np.append(starts, su.size))
        self.keys = su[starts]
        two = starts[self.counts == 2]
        self.h1, self.h2 = self.order[two], self.order[two + 1]
        self.lone = self.order[starts[self.counts == 1]]

    @functools.cached_property
    def overfull(self) -> np.ndarray:
        """Per edge: shared by more than two faces."""
        return self.counts > 2

    @functools.cached_property
    def same_way(self) -> np.ndarray:
        """Per edge of two faces (``h1, h2``): both faces traverse it the same way."""
        return self.src[self.h1] == self.src[self.h2]


def _check_edges(F: np.ndarray, nv: int, edges: _Edges | None = None) -> _Edges:
    """Every edge in at most two faces, traversed once each way; the sorted half-edges."""
    e = _Edges(F, nv) if edges is None else edges
    if e.overfull.any():
        k = e.keys[e.overfull]
        raise NonManifoldError(
            f"edges {', '.join(f'({x // nv}, {x % nv})' for x in k[:5])} are shared by more than "
            f"two faces ({k.size} such edges)"
        )
    same = e.same_way
    if same.any():
        pairs = zip(e.src[e.h1[same]].tolist(), e.dst[e.h1[same]].tolist())
        raise OrientationError(
            f"faces are not consistently oriented: edges {', '.join(f'({a}, {b})' for a, b in list(pairs)[:5])} "
            "are traversed twice in the same direction"
        )
    return e


def _check_vertex_fans(F: np.ndarray, nv: int, used: np.ndarray, edges: _Edges | None = None) -> None:
    """Every vertex's faces form one fan (run after :func:`_check_edges`)."""
    bad = non_manifold_vertices(F, nv, used, edges)
    if bad.size:
        raise NonManifoldError(f"vertices {_ids(bad)} are not manifold: their faces form several fans")


def non_manifold_vertices(F: np.ndarray, nv: int, used: np.ndarray, edges: _Edges | None = None) -> np.ndarray:
    """The used vertices whose faces form more than one fan, sorted (``F`` must have passed
    :func:`_check_edges`: every edge in at most two faces, consistently oriented).

    Each corner (face, vertex) links across its outgoing edge to the corner of the same
    vertex in the face on the other side (none on a boundary edge). Every corner has at most
    one link out and one in, so a vertex's corners form paths (their heads: corners no link
    enters) and cycles, and each path or cycle is one fan. A vertex is manifold when one walk
    along the links, from its path's head or, where it has none, from any corner, visits all
    its corners: two heads are two fans, and a walk that ends early left a cycle out.
    Vectorised over the vertices, one step of every walk at a time (``igl.is_vertex_manifold``
    walks the fans one vertex at a time: 3.4 s on 1.5M faces).
    """
    e = _Edges(F, nv) if edges is None else edges
    m = F.shape[0]
    src = e.src
    h1, h2 = e.h1, e.h2  # the two half-edges of an interior edge

    # Half-edge h = 3f + k leaves corner 3f + k; its twin enters that vertex, in the face on the
    # other side, at the twin's end corner.
    def end(h):
        return h + np.where(h % 3 == 2, -2, 1)

    nxt = np.full(3 * m, -1, dtype=np.int64)
    nxt[h1], nxt[h2] = end(h2), end(h1)
    entered = np.zeros(3 * m, dtype=bool)
    entered[nxt[nxt >= 0]] = True
    heads = np.flatnonzero(~entered)
    bad = np.bincount(src[heads], minlength=nv) > 1
    corners = np.bincount(src, minlength=nv)
    start = np.full(nv, -1, dtype=np.int64)
    start[src[::-1]] = np.arange(3 * m - 1, -1, -1)  # each vertex's first corner ...
    start[src[heads]] = heads  # ... or its path's head
    vertex = np.flatnonzero((start >= 0) & ~bad)
    first = start[vertex]
    at, seen = first.copy(), np.ones(vertex.size, dtype=np.int64)
    while vertex.size:
        at = nxt[at]
        going = (at >= 0) & (at != first)
        seen += going
        done = ~going
        if done.any():
            ended = vertex[done]
            bad[ended[seen[done] != corners[ended]]] = True
            vertex, first, at, seen = vertex[going], first[going], at[going], seen[going]
    return np.flatnonzero(bad & used[:nv])
