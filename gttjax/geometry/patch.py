"""Patches: a topological disk of faces on a base mesh (step 1 of Algorithm 1)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .._args import index_array, real
from ..errors import NonManifoldError, PatchError
from .topology import boundary_loops, euler_characteristic, isin_sorted
from .validation import _Edges, check_faces_not_degenerate, check_mesh_arrays


@dataclass(frozen=True)
class Patch:
    """A disk-shaped set of faces of a base mesh.

    Attributes
    ----------
    face_ids : (k,) int64
        Faces of the base mesh in the patch (ascending).
    vertex_ids : (p,) int64
        Base vertices used by those faces (ascending); the patch's local vertex ``i`` is
        base vertex ``vertex_ids[i]``.
    faces : (k, 3) int64
        The patch faces in local vertex ids, same orientation as the base.
    boundary : (b,) int64
        The boundary loop in local ids, oriented as the faces imply (counter-clockwise seen
        from the normal side).
    """

    face_ids: np.ndarray
    vertex_ids: np.ndarray
    faces: np.ndarray
    boundary: np.ndarray

    @property
    def n_vertices(self) -> int:
        return int(self.vertex_ids.size)

    @property
    def interior(self) -> np.ndarray:
        """Local ids of the patch's interior vertices."""
        mask = np.ones(self.n_vertices, dtype=bool)
        mask[self.boundary] = False
        return np.flatnonzero(mask)

    def vertices(self, V_base) -> np.ndarray:
        return np.asarray(V_base)[self.vertex_ids]


def _face_components(F: np.ndarray) -> np.ndarray:
    """Connected components of faces through shared edges."""
    m = F.shape[0]
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    key = np.minimum(e[:, 0], e[:, 1]) * (F.max() + 1) + np.maximum(e[:, 0], e[:, 1])
    face = np.tile(np.arange(m), 3)
    order = np.argsort(key, kind="stable")
    k, f = key[order], face[order]
    same = np.flatnonzero(k[1:] == k[:-1])
    adj = sp.coo_matrix((np.ones(same.size), (f[same], f[same + 1])), shape=(m, m))
    return sp.csgraph.connected_components(adj, directed=False)[1]


def patch_from_faces(F_base, face_ids) -> Patch:
    """The patch made of ``face_ids``, validated as one disk with an interior vertex.

    Raises
    ------
    PatchError
        Empty or out-of-range ids; several components; no boundary (the whole closed
        surface); several boundary loops (an annulus, or holes); a handle (genus > 0); a
        vertex pinching the patch; or no interior vertex.
    """
    F_base = np.asarray(F_base, dtype=np.int64)
    face_ids = np.unique(index_array("patch face ids", face_ids, F_base.shape[0], what="face ids", error=PatchError))
    if face_ids.size == 0:
        raise PatchError("the patch has no faces")
    vertex_ids, local = np.unique(F_base[face_ids], return_inverse=True)
    faces = local.reshape(-1, 3)
    n_comp = int(_face_components(faces).max()) + 1
    if n_comp > 1:
        raise PatchError(f"the patch is not connected: its faces form {n_comp} components")
    loops = boundary_loops(faces, vertex_ids.size)
    if not loops:
        raise PatchError("the patch has no boundary: it is the whole closed surface (or a closed component)")
    if len(loops) > 1:
        raise PatchError(
            f"the patch has {len(loops)} boundary loops (of {', '.join(str(len(l)) for l in loops)} "
            "vertices); it must be a disk with one boundary loop (fill its holes)"
        )
    euler = euler_characteristic(faces, vertex_ids.size)
    if euler != 1:
        raise PatchError(
            f"the patch is not a topological disk: Euler characteristic {euler} with one boundary "
            f"loop means genus {(1 - euler) // 2} (it contains a handle)"
        )
    boundary = loops[0]
    if boundary.size == vertex_ids.size:
        raise PatchError("the patch has no interior vertex; grow it so that at least one vertex is inside")
    return Patch(face_ids, vertex_ids, faces, boundary)


def patch_from_vertices(F_base, vertex_ids) -> Patch:
    """The patch of faces whose three vertices all lie in ``vertex_ids``."""
    F_base = np.asarray(F_base, dtype=np.int64)
    inside = np.zeros(int(F_base.max()) + 1, dtype=bool)
    vid = index_array("patch vertex ids", vertex_ids, inside.size, what="vertex ids", error=PatchError)
    inside[vid] = True
    faces = np.flatnonzero(inside[F_base].all(axis=1))
    if faces.size == 0:
        raise PatchError("no face has all three vertices in the given vertex set")
    return patch_from_faces(F_base, faces)


EXACT_GEODESIC_LIMIT = 20_000  # vertices near the centre above which "auto" uses the heat method


def unmerged_note(V_base, F_base, face_ids) -> str:
    """A note for a patch error, where some vertices of the faces ``face_ids`` sit exactly
    where other vertices of the base sit: faces there do not share their vertices (a triangle
    soup, an STL's arrays as read, open UV seams), so faces that touch are not connected.
    Empty otherwise, and for ids that name no faces of ``F_base``. Sorts the whole base: for
    error paths only."""
    try:
        face_ids = index_array("patch face ids", face_ids, len(F_base), what="face ids", error=PatchError)
    except PatchError:
        return ""
    ids = np.unique(np.asarray(F_base)[face_ids])
    if ids.size == 0:
        return ""
    _, inverse, counts = np.unique(np.asarray(V_base, dtype=np.float64), axis=0, return_inverse=True,
                                   return_counts=True)
    shared = int(np.sum(counts[inverse.ravel()[ids]] > 1))
    if not shared:
        return ""
    return (f"; {shared} of its vertices sit exactly where other vertices of the base do, so faces that touch "
            "there share no vertex (a triangle soup, or open UV seams): merge duplicate vertices first "
            "(gttjax.load_mesh does, as does trimesh's merge_vertices)")


def geodesic_disk_patch(V_base, F_base, center, radius: float, method: str = "auto",
                        smooth: bool = True) -> Patch:
    """The faces within geodesic distance ``radius`` of ``center`` (a vertex id or a point).

    Distances are exact polyhedral geodesics from the nearest vertex (``igl.exact_geodesic``),
    computed on the faces within Euclidean reach of the centre (the disk lies in the
    Euclidean ball of the same radius), so the cost follows the patch, not the base;
    a face belongs to the patch when all three vertices are within ``radius``. Holes that this
    leaves (faces outside enclosed by the patch) are filled so that the patch is a disk.

    ``smooth`` (default): then even out the boundary's corners (:func:`smooth_patch_boundary`):
    a boundary of whole faces zigzags, with corners from 45° to 320° inside the patch (Fertility,
    radius 8%), and the texture glued along it is squeezed into slivers at those corners (its
    smallest seam angle 2.8° there). The boundary moves by at most a few edges.

    ``method``: ``"exact"`` (MMP, ``igl.exact_geodesic``), ``"heat"`` (the heat method,
    ``igl.heat_geodesics_*``: approximate, its distances within about 3% of the radius of the
    exact ones on subdivided Spot, so the boundary can move by about an edge), or ``"auto"``
    (default): exact up to 20,000 vertices near the centre, heat above (exact geodesics take
    1.6 s at 11k vertices and over 30 s at 41k; heat 0.5 s at 41k; ``benchmarks/large_base.py``).

    Raises :class:`~gttjax.errors.PatchError` where the disk is not one (it reaches round a
    handle of the base, rings a hole the filling cannot close, or is pinched at a vertex),
    naming the largest radius found around the same centre at which it is one.
    """
    if method not in ("auto", "exact", "heat"):
        raise PatchError(f"method must be 'auto', 'exact' or 'heat', got {method!r}")
    import igl

    V, F = check_mesh_arrays(V_base, F_base, what="the base mesh")
    radius = real("radius", radius, low=0.0, low_open=True)
    if np.ndim(center) == 0:
        if isinstance(center, (bool, np.bool_)) or not isinstance(center, (int, np.integer)):
            raise PatchError(f"center must be a vertex id (an integer) or a 3D point, got {center!r}")
        source = int(center)
        if not 0 <= source < V.shape[0]:
            raise PatchError(f"centre vertex {source} is not in 0..{V.shape[0] - 1}")
    else:
        try:
            c = np.asarray(center, dtype=np.float64).reshape(3)
        except (TypeError, ValueError) as exc:
            raise PatchError(f"center must be a vertex id or a 3D point, got {center!r}") from exc
        if not np.isfinite(c).all():
            raise PatchError(f"the patch centre must be a finite point, got {c.tolist()}")
        gaps = np.linalg.norm(V - c, axis=1)
        source = int(np.argmin(gaps))
        if radius > 0 and gaps[source] > radius:
            raise PatchError(f"the patch centre {c.tolist()} is {gaps[source]:.4g} from the nearest vertex, farther "
                             f"than the radius {radius}: it is not on the surface")
    if not radius > 0:
        raise PatchError(f"the patch radius must be positive, got {radius}")
    # A geodesic disk of radius r lies in the Euclidean ball of radius r around its centre,
    # and so does every shortest path to its points: exact geodesics on the faces reaching
    # into that ball give the same distances inside it, at a cost that follows the patch,
    # not the base.
    near = _faces_reaching(V, F, V[source], radius)
    sub_v, sub_f = np.unique(F[near], return_inverse=True)
    sub_f = np.ascontiguousarray(sub_f.reshape(-1, 3), dtype=np.int64)
    local = np.array([np.searchsorted(sub_v, source)], dtype=np.int64)
    none = np.array([], dtype=np.int64)
    dist = np.full(V.shape[0], np.inf)
    sub_V = np.ascontiguousarray(V[sub_v])
    check_faces_not_degenerate(V, F, near, what="the base mesh near the patch")  # libigl would hang or crash
    if method == "exact" or (method == "auto" and sub_v.size <= EXACT_GEODESIC_LIMIT):
        d = igl.exact_geodesic(sub_V, sub_f, local, none, np.arange(sub_v.size, dtype=np.int64), none)
    else:
        data = igl.HeatGeodesicsData()
        igl.heat_geodesics_precompute(sub_V, sub_f, data)
        d = igl.heat_geodesics_solve(data, local)
    dist[sub_v] = np.asarray(d).ravel()
    reach = dist[F[near]].max(axis=1)  # the radius from which each face near is in
    if not np.any(reach <= radius):
        raise PatchError(f"no face lies within geodesic distance {radius} of vertex {source}; increase the radius")
    try:
        return _disk_within(V, F, dist, radius, source, near, smooth)
    except (PatchError, NonManifoldError) as exc:
        # Not a disk (it reaches round a handle of the base, or rings a hole): say up to which
        # radius it is one. The faces change only where the radius passes a face's reach, so
        # the search runs over those.
        steps = np.unique(reach[reach < radius])
        lo, hi, best = 0, steps.size - 1, None
        while lo <= hi:
            mid = (lo + hi) // 2
            try:
                _disk_within(V, F, dist, float(steps[mid]), source, near, smooth)
            except (PatchError, NonManifoldError):
                hi = mid - 1
            else:
                best, lo = float(steps[mid]), mid + 1
        hint = (f"; around vertex {source} it is a disk up to radius {best:.6g} (largest found)" if best is not None
                else "")
        raise PatchError(f"the geodesic disk of radius {radius:.6g} around vertex {source} is not a disk: {exc}"
                         f"{hint}{unmerged_note(V, F, _faces_within(F, dist, radius))}") from exc


def _faces_within(F, dist, radius) -> np.ndarray:
    """The faces whose three vertices lie within ``dist <= radius``."""
    inside = dist <= radius
    return np.flatnonzero(inside[F[:, 0]] & inside[F[:, 1]] & inside[F[:, 2]])


def _disk_within(V, F, dist, radius, source, near, smooth) -> Patch:
    """The patch of the faces whose three vertices lie within ``dist <= radius``, holes filled."""
    faces = _faces_within(F, dist, radius)
    # Keep the component around the centre: a radius can also catch far-away pieces.
    touching = (F[faces] == source).any(axis=1)
    if touching.any():
        comp = _face_components(F[faces])
        faces = faces[comp == comp[np.flatnonzero(touching)[0]]]
    try:
        patch = patch_from_faces(F, _fill_holes_near(F, faces, near))
    except PatchError:
        # A hole reaching out of the ball (the patch rings the root of an ear, say): only the
        # whole base can tell it from the outside.
        patch = patch_from_faces(F, _fill_holes(F, faces))
    if smooth:
        patch = smooth_patch_boundary(V, F, patch, keep_vertex=source, candidates=near)
    return patch


SMOOTH_LOW, SMOOTH_HIGH = 0.2, 0.8  # share of a vertex's total angle inside the patch (72°, 288° flat)


def smooth_patch_boundary(V_base, F_base, patch: Patch, *, keep_vertex=None, candidates=None,
                          max_passes: int = 8) -> Patch:
    """Even out the sharpest corners of a patch's boundary by adding and removing faces there.

    At each boundary vertex the share of its total angle that lies inside the patch is
    measured. At a notch (over 0.8 inside: the outside comes in as a wedge of a face or two)
    those outside faces join the patch; at a spike (under 0.2: the patch reaches out as a
    wedge) its faces there leave it. A change is made only where it keeps the patch a disk
    (the wedge's inner vertices outside the patch when growing, interior when shrinking, and
    then none of them left as a notch) and never touches ``keep_vertex``; passes repeat until
    none applies (at most ``max_passes``). Vertices on the base's own boundary are left alone.

    ``candidates``: base faces the patch may grow into (default: all); passing the faces
    around the patch keeps the cost to the patch's size on a large base.
    """
    V = np.asarray(V_base, dtype=np.float64)
    F = np.asarray(F_base, dtype=np.int64)
    from ..quality import triangle_angles

    cand = np.arange(F.shape[0]) if candidates is None else np.union1d(candidates, patch.face_ids)
    Fc = F[cand]
    corner = np.radians(triangle_angles(V, Fc))
    nv = V.shape[0]
    total = np.bincount(Fc.ravel(), corner.ravel(), minlength=nv)
    n_faces_at = np.bincount(Fc.ravel(), minlength=nv)
    # A vertex's fan is closed when it has as many distinct edges as faces.
    und = _Edges(Fc, nv).keys
    closed = np.bincount(np.concatenate([und // nv, und % nv]), minlength=nv) == n_faces_at
    # Faces (rows of Fc) at each vertex.
    order = np.argsort(Fc.ravel(), kind="stable")
    start = np.concatenate([[0], np.cumsum(n_faces_at)])
    faces_at = lambda v: order[start[v]:start[v + 1]] // 3  # noqa: E731

    inside = np.isin(cand, patch.face_ids)
    in_count = np.bincount(Fc[inside].ravel(), minlength=nv)
    inside_angle = np.bincount(Fc[inside].ravel(), corner[inside].ravel(), minlength=nv)
    keep = -1 if keep_vertex is None else int(keep_vertex)
    passes = []  # the inside mask after each pass that changed something
    for _ in range(max_passes):
        changed = 0
        boundary = np.flatnonzero((in_count > 0) & (in_count < n_faces_at) & closed)
        share = inside_angle[boundary] / np.maximum(total[boundary], 1e-300)
        for v, sh in zip(boundary.tolist(), share.tolist()):
            grow = sh > SMOOTH_HIGH
            if not (grow or sh < SMOOTH_LOW) or v == keep:
                continue
            fan = faces_at(v)
            wedge = fan[~inside[fan]] if grow else fan[inside[fan]]
            others = np.setdiff1d(Fc[wedge].ravel(), [v])
            if keep in others.tolist():
                continue
            if grow:
                # The wedge's two ends are on the boundary, its inner vertices outside.
                ok = int((in_count[others] > 0).sum()) == 2
            else:
                # The wedge's inner vertices are interior (they become boundary), its two ends
                # are on the boundary; all of them stay in the patch. (A wedge of two faces or
                # more has inner vertices that stay too: counting only two that stay kept such
                # spikes, e.g. a 75° corner of a teddy disk on a saddle of 428°.)
                # (Counted over the wedge alone: a bincount over the base per spike cost
                # milliseconds each at 1.15M vertices.)
                at = Fc[wedge].ravel()[:, None] == others
                k_in = at.sum(axis=0)
                interior = in_count[others] == n_faces_at[others]
                stays = in_count[others] - k_in > 0
                ok = bool(np.all(stays)) and int((~interior).sum()) == 2
                if ok and others.size > 2:
                    # Its inner vertices become boundary vertices: none may become a notch,
                    # which the next pass would fill with the same faces again.
                    after = inside_angle[others] - corner[wedge].ravel() @ at
                    ok = bool(np.all(after <= SMOOTH_HIGH * total[others]))
            if not ok or wedge.size == 0:
                continue
            sign = 1 if grow else -1
            inside[wedge] = grow
            np.add.at(in_count, Fc[wedge].ravel(), sign)
            np.add.at(inside_angle, Fc[wedge].ravel(), sign * corner[wedge].ravel())
            changed += 1
        if not changed:
            break
        passes.append(inside.copy())
    # The local checks keep the patch a disk; the whole check runs once, on the last pass's
    # patch (each pass's check cost more than the pass: 1.1 s of 8 checks at 1.15M vertices),
    # and walks back through the passes only if it fails.
    for mask in reversed(passes):
        try:
            return patch_from_faces(F, cand[mask])
        except PatchError:
            continue
    return patch


def _faces_reaching(V, F, centre, radius) -> np.ndarray:
    """Ids of the faces that may reach into the ball of ``radius`` around ``centre``: their
    nearest corner is within ``radius`` plus their longest edge (no point of a face is farther
    than that from its corners).

    (A box test first, measuring the edges of only the faces whose bounding box meets the
    ball's, was 0.3 s faster on 2.3M faces, but it drops faces just outside the ball, and the
    heat method's distances depend on the submesh they are solved on: it moved 12 of 46k faces
    of a patch, and that patch's guarded solve took 31 Gauss-Newton iterations instead of 17.)
    """
    gap = V - centre
    d2 = np.einsum("ij,ij->i", gap, gap)
    columns = np.ascontiguousarray(F.T)
    corner = np.sqrt(np.minimum(np.minimum(d2.take(columns[0]), d2.take(columns[1])), d2.take(columns[2])))
    return np.flatnonzero(corner <= radius + _longest_edges(V, columns))


def _longest_edges(V, columns) -> np.ndarray:
    """Longest edge of each face (``columns``: the faces' corners as three contiguous rows, ``F.T``):
    no point of a face is farther than this from its corners."""
    # Three (m, 3) gathers, not one (m, 3, 3) and a copy; np.take with contiguous indices
    # gathers rows in about half the time of fancy indexing with a column of F (2.3M faces).
    A, B, C = (V.take(c, axis=0) for c in columns)

    def squared(X, Y):
        d = X - Y
        return np.einsum("ij,ij->i", d, d)

    return np.sqrt(np.maximum(np.maximum(squared(A, B), squared(B, C)), squared(C, A)))


def _fill_holes(F: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Add the outside face components not touching the largest outside region."""
    outside = np.setdiff1d(np.arange(F.shape[0]), faces)
    if outside.size == 0:
        return faces
    comp = _face_components(F[outside]) if outside.size > 1 else np.zeros(1, dtype=int)
    sizes = np.bincount(comp)
    keep_out = outside[comp == np.argmax(sizes)]
    return np.setdiff1d(np.arange(F.shape[0]), keep_out)


def _fill_holes_near(F: np.ndarray, faces: np.ndarray, near: np.ndarray) -> np.ndarray:
    """Add to ``faces`` the holes it encloses, looking only at the ``near`` faces around it.

    The near faces outside the patch split into pieces; a piece that reaches the rest of the
    base (a vertex shared with a face outside ``near``) or a boundary of the base is outside,
    every other piece is a hole. Without any such piece (``near`` is the whole closed base)
    the largest piece is the outside.
    """
    others = np.setdiff1d(near, faces)
    if others.size == 0:
        return faces
    rim = np.zeros(int(F.max()) + 1, dtype=bool)
    far = np.ones(F.shape[0], dtype=bool)
    far[near] = False
    rim[F[far].ravel()] = True
    # Boundary edges of the near faces: a directed edge without its twin (no loop walking,
    # so pinched vertices at the rim of the near set are no error here).
    Fn = F[near]
    n = rim.size
    src, dst = Fn.ravel(), Fn[:, [1, 2, 0]].ravel()
    lone = ~isin_sorted(src * n + dst, dst * n + src)
    rim[src[lone]] = True
    rim[dst[lone]] = True
    comp = _face_components(F[others]) if others.size > 1 else np.zeros(1, dtype=np.int64)
    open_pieces = np.unique(comp[rim[F[others]].any(axis=1)])
    if open_pieces.size == 0:
        open_pieces = np.array([np.argmax(np.bincount(comp))])
    return np.union1d(faces, others[~np.isin(comp, open_pieces)])
