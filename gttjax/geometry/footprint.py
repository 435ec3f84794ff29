"""Height-map meshes whose outline and boundary vertices match a patch's boundary.

A height map is a rectangle of pixels, a patch is (usually) round. Gluing a square grid's
boundary onto a round patch boundary bends the grid's corners into folds, and gluing a
fine texture boundary onto a coarse patch boundary forces slivers into the base along the
seam. :func:`footprint_mesh` avoids both: it builds the texture mesh on a footprint (the
inscribed disk, or the whole square) with **exactly one boundary vertex per patch boundary
vertex**, spaced along the footprint's outline as the patch's are along its boundary (by
arc length), and grades from that spacing to the pixel grid through a few rings of
well-shaped triangles. The pixel grid inside keeps its one-vertex-per-pixel layout; the
base mesh need not be split at all.

All of this happens in the texture's plane (``z`` = height comes last, by bilinear
interpolation of the map), so every triangle's shape is controlled and checked in 2D.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import map_coordinates

from ..errors import GTTError, TextureError
from .grid import heightmap_mesh
from .topology import boundary_loops

FOOTPRINTS = ("disk", "square")

# Width of the gap between two rings, as a fraction of the coarser ring's spacing: with
# the coarse-to-fine ratio at most 2, triangles of this height keep angles above ~25°.
_GAP = 0.55
# How many times wider an angle than the edges beside it a strip's diagonal may span (_zip_loops).
_STEP_REACH = 1.5

NOTCH_DEPTH = 0.06  # of the outline's radius (cornered_circle)


def footprint_radius(shape, footprint: str) -> float:
    """Half the shorter side of a ``(rows, cols)`` map whose longer side is 1."""
    rows, cols = shape
    h = 1.0 / (max(rows, cols) - 1)
    return 0.5 * h * (min(rows, cols) - 1)


def footprint_perimeter(shape, footprint: str) -> float:
    """Length of the footprint's outline in the map's units (longer side = 1)."""
    R = footprint_radius(shape, footprint)
    return 2 * np.pi * R if footprint == "disk" else 8 * R


def footprint_area(shape, footprint: str) -> float:
    """Area of the footprint in the map's units (longer side = 1)."""
    R = footprint_radius(shape, footprint)
    return np.pi * R**2 if footprint == "disk" else 4 * R**2


def _outline_radius(phi, R, footprint):
    """Polar radius of the outline at angle ``phi`` (both footprints are star-shaped)."""
    if footprint == "disk":
        return np.full(np.shape(phi), R)
    return R / np.maximum(np.abs(np.cos(phi)), np.abs(np.sin(phi)))


def outline_points(fractions, R, footprint):
    """Points on the outline at arc-length fractions (the first at angle 0, counter-clockwise)."""
    s = np.asarray(fractions, dtype=np.float64)
    if footprint == "disk":
        phi = 2 * np.pi * s
        return R * np.stack([np.cos(phi), np.sin(phi)], axis=1)
    # Square of half-side R, walked from (R, 0) counter-clockwise through its corners: 8R in all.
    knots = np.array([0.0, 1.0, 3.0, 5.0, 7.0, 8.0]) / 8.0
    corners = R * np.array([[1.0, 0.0], [1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0], [1.0, 0.0]])
    return np.stack([np.interp(s, knots, corners[:, 0]), np.interp(s, knots, corners[:, 1])], axis=1)


def _unwrapped_angles(P, start):
    """Angles of the points of a loop around the origin, increasing from ``start``."""
    phi = np.arctan2(P[:, 1], P[:, 0])
    phi = start + np.mod(phi - start, 2 * np.pi)
    return phi


def inward_distance(XY, R: float, footprint: str) -> np.ndarray:
    """How far each point lies inside the outline (negative outside): ``R - |p|`` for the
    disk, ``R - max(|x|, |y|)`` for the square, with the footprint centred at the origin."""
    XY = np.asarray(XY, dtype=np.float64)
    if footprint == "disk":
        return R - np.hypot(XY[..., 0], XY[..., 1])
    return R - np.abs(XY).max(axis=-1)


def grid_xy(shape) -> np.ndarray:
    """Pixel centres ``(rows*cols, 2)`` of a map whose longer side is 1, centred at the origin
    (the layout of :func:`~gttjax.geometry.grid.heightmap_mesh`, shifted)."""
    rows, cols = shape
    h = 1.0 / (max(rows, cols) - 1)
    XY = heightmap_mesh(np.zeros(shape), h)[0][:, :2]
    return XY - 0.5 * h * np.array([cols - 1, rows - 1])


def _inner_region(shape, R, inset, footprint, outline=None):
    """Faces of the grid cells whose centre lies at least ``inset`` inside the outline.

    Cells keep both triangles of :func:`~gttjax.geometry.grid.heightmap_mesh` (alternating
    diagonals). For a disk this can never pinch: of two cells meeting diagonally, one of
    the two cells beside them has its centre no farther out than theirs.
    """
    rows, cols = shape
    F = heightmap_mesh(np.zeros(shape))[1]  # cell k owns faces k and k + n_cells
    idx = np.arange(rows * cols).reshape(rows, cols)
    XY = grid_xy(shape)
    centre = 0.25 * (XY[idx[:-1, :-1]] + XY[idx[:-1, 1:]] + XY[idx[1:, :-1]] + XY[idx[1:, 1:]]).reshape(-1, 2)
    if outline is None:
        depth = inward_distance(centre, R, footprint)
    else:
        # From the largest circle inside the outline: a pixel staircase is star-shaped around
        # the centre along a circle, not along every star-shaped curve; the rings between
        # the outline and it take up the difference.
        inner = float(_polygon_radius(np.linspace(0, 2 * np.pi, 720, endpoint=False), outline).min())
        depth = inner - np.hypot(centre[:, 0], centre[:, 1])
    keep = depth >= inset
    return F[np.tile(keep, 2)]


def _zip_loops(XY, a_ids, b_ids):
    """Triangulate the strip between an outer loop ``a`` and an inner loop ``b``.

    Both loops run counter-clockwise around the origin, star-shaped, and start near angle 0
    (at or after it). Each step adds one of the two triangles that can follow (the next edge
    of ``a`` with the current vertex of ``b``, or the reverse): the one with the shorter new
    diagonal (the classic contour stitching rule), unless it is clockwise or out of step and
    the other one is neither. Out of step: the new diagonal spans an angle more than
    ``_STEP_REACH`` times the wider of the two edges beside it, one loop running ahead of the
    other. Without that test a staircase loop's radial step (a clockwise candidate) sent the
    rule once round the other loop, fanning 129 triangles from one vertex across the
    footprint (camelhead disk 10438, a 64² map). Where neither candidate qualifies, the one
    in step, or the one lagging less, is taken.
    """
    na, nb = a_ids.size, b_ids.size
    phi_a = _unwrapped_angles(XY[a_ids], 0.0)
    phi_b = _unwrapped_angles(XY[b_ids], 0.0)
    # Angle of loop position k (0..n, position n is vertex 0 once round).
    ang_a = np.append(phi_a, phi_a[0] + 2 * np.pi)
    ang_b = np.append(phi_b, phi_b[0] + 2 * np.pi)
    tris = []
    i = j = 0
    while i < na or j < nb:
        ai, bj = a_ids[i % na], b_ids[j % nb]
        an, bn = a_ids[(i + 1) % na], b_ids[(j + 1) % nb]
        # Shortest diagonal first, unless that triangle would be clockwise or out of step
        # and the other one is neither.
        take_a = j >= nb or (i < na and np.hypot(*(XY[an] - XY[bj])) <= np.hypot(*(XY[bn] - XY[ai])))
        if i < na and j < nb:
            reach = _STEP_REACH * max(ang_a[i + 1] - ang_a[i], ang_b[j + 1] - ang_b[j])
            lag_a, lag_b = abs(ang_a[i + 1] - ang_b[j]), abs(ang_b[j + 1] - ang_a[i])
            ok_a = _area2(XY[ai], XY[an], XY[bj]) > 0 and lag_a <= reach
            ok_b = _area2(XY[bj], XY[ai], XY[bn]) > 0 and lag_b <= reach
            if ok_a != ok_b:
                take_a = ok_a
            elif not ok_a and max(lag_a, lag_b) > reach:
                take_a = lag_a <= lag_b
        if take_a:
            tris.append((ai, an, bj))
            i += 1
        else:
            tris.append((bj, ai, bn))
            j += 1
    return np.asarray(tris, dtype=np.int64)


def neighbour_mean(X, F) -> np.ndarray:
    """Each vertex's mean of its edge neighbours in the faces ``F`` (itself where it has none);
    ``X`` has any number of columns (2D layouts, 3D positions)."""
    return _NeighbourMean(F, X.shape[0])(X)


class _NeighbourMean:
    """:func:`neighbour_mean` over one face list, for repeated use (the edges gathered once).

    Sums by ``np.bincount`` over each face's three edges in both directions, in the order
    ``np.add.at`` took them one edge slot at a time (so each vertex's sum adds the same terms
    in the same order: the same bits), several times faster than ``np.add.at``.
    """

    def __init__(self, F, n_vertices: int):
        F = np.asarray(F, dtype=np.int64)
        dst, src = [], []
        for a, b in ((0, 1), (1, 2), (2, 0)):
            dst += [F[:, a], F[:, b]]
            src += [F[:, b], F[:, a]]
        self.dst, self.src, self.n = np.concatenate(dst), np.concatenate(src), int(n_vertices)
        self.deg = np.bincount(self.dst, minlength=self.n).astype(np.float64)
        self.has = self.deg > 0

    def __call__(self, X) -> np.ndarray:
        X = np.asarray(X)
        gathered = X[self.src]
        nbr_sum = np.stack([np.bincount(self.dst, weights=gathered[:, c], minlength=self.n)
                            for c in range(X.shape[1])], axis=1)
        out = X.copy()
        out[self.has] = nbr_sum[self.has] / self.deg[self.has, None]
        return out


def _improve_transition(XY, F, free, movable_faces, sweeps: int = 8):
    """Smooth the transition rings' vertices and flip edges towards Delaunay, in 2D.

    ``free`` marks vertices that may move (the rings strictly between the outline and the
    pixel grid); each moves to the mean of its neighbours, which evens the rings out. Then
    Lawson flips over the edges of ``movable_faces``' triangles: an interior edge whose two
    opposite angles add up to more than π is flipped when the flip keeps both triangles
    counter-clockwise. The outline and the grid's own positions never move.
    """
    F = F.copy()
    mean = _NeighbourMean(F, XY.shape[0])
    for _ in range(sweeps):
        cand = XY.copy()
        cand[free] = mean(XY)[free]
        a, b, c = cand[F[:, 0]], cand[F[:, 1]], cand[F[:, 2]]
        area2 = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
        if np.all(area2 > 0):
            XY = cand
    faces = set(int(k) for k in np.flatnonzero(movable_faces))
    for _ in range(20):
        edge_face = {}
        for f in faces:
            for k in range(3):
                edge_face[(int(F[f, k]), int(F[f, (k + 1) % 3]))] = (f, k)
        entries = list(edge_face.items())
        # The flip test's angle sum of every interior edge at the pass's start, vectorised:
        # an edge whose sum is below pi by far more than round-off keeps its faces (the exact
        # test below, one edge at a time, would say the same), unless a flip in this pass
        # has changed one of them. Only the others take the exact test.
        clearly_kept = _clearly_delaunay(XY, F, entries, edge_face)
        touched = set()
        flipped = 0
        for i, ((u, v), (f, k)) in enumerate(entries):
            if u > v or (v, u) not in edge_face:
                continue
            g, m = edge_face[(v, u)]
            if clearly_kept[i] and f not in touched and g not in touched:
                continue
            p = int(F[f, (k + 2) % 3])  # opposite u -> v in f
            q = int(F[g, (m + 2) % 3])
            if p == q:
                continue
            ang_p = _corner(XY[p], XY[u], XY[v])
            ang_q = _corner(XY[q], XY[v], XY[u])
            if ang_p + ang_q <= np.pi + 1e-12:
                continue
            if _area2(XY[p], XY[u], XY[q]) <= 0 or _area2(XY[q], XY[v], XY[p]) <= 0:
                continue
            F[f] = (p, u, q)
            F[g] = (q, v, p)
            touched.update((f, g))
            flipped += 1
            for h in (f, g):
                for kk in range(3):
                    edge_face.pop((int(F[h, kk]), int(F[h, (kk + 1) % 3])), None)
        if flipped == 0:
            break
    return XY, F


def _clearly_delaunay(XY, F, entries, edge_face) -> np.ndarray:
    """For each ``((u, v), (f, k))`` of ``entries`` (directed edges of faces ``F``): whether it
    is an interior edge whose two opposite angles add up to less than pi by a margin far above
    round-off (``1e-9``), so that :func:`_improve_transition`'s exact test keeps it unflipped.
    Other edges (boundary edges included) are ``False``: the exact test decides."""
    out = np.zeros(len(entries), dtype=bool)
    idx, opp_f, opp_g, us, vs = [], [], [], [], []
    for i, ((u, v), (f, k)) in enumerate(entries):
        twin = edge_face.get((v, u))
        if u < v and twin is not None:
            idx.append(i)
            us.append(u)
            vs.append(v)
            opp_f.append(F[f, (k + 2) % 3])
            opp_g.append(F[twin[0], (twin[1] + 2) % 3])
    if not idx:
        return out
    from ..quality import corner_angle

    u, v, p, q = (np.asarray(a, dtype=np.int64) for a in (us, vs, opp_f, opp_g))
    P = np.column_stack([XY, np.zeros(XY.shape[0])])  # the layout in the plane z = 0
    total = corner_angle(P[p], P[u], P[v]) + corner_angle(P[q], P[v], P[u])
    out[np.asarray(idx)] = (p != q) & (total < np.pi - 1e-9)
    return out


def _corner(P, Q, R):
    """Angle at ``P`` of the triangle PQR (radians)."""
    u, w = Q - P, R - P
    return float(np.arctan2(abs(u[0] * w[1] - u[1] * w[0]), u @ w))


def _area2(P, Q, R):
    return float((Q[0] - P[0]) * (R[1] - P[1]) - (Q[1] - P[1]) * (R[0] - P[0]))


def _interp_periodic(s_query, s_knots, values, period):
    """Piecewise-linear interpolation of a monotone function of ``s`` on [0, 1)."""
    s_ext = np.concatenate([s_knots, [1.0]])
    v_ext = np.concatenate([values, [values[0] + period]])
    return np.interp(s_query, s_ext, v_ext)


def developed_outline(V, F, boundary) -> np.ndarray | None:
    """The patch boundary laid flat: its vertices ``(n, 2)`` in the patch's least-squares
    conformal map (LSCM, ``igl.lscm``, free boundary, two boundary vertices pinned).

    A conformal map keeps angles, so a staircase corner of 90° on the surface stays a corner
    of about 90° in the plane, where the round outline would straighten it out and squeeze
    the texture's first ring, glued along it, into slivers there; the patch's curvature goes
    into a smooth change of scale instead.

    Centred at its area centroid, vertex 0 on the ``+x`` axis, counter-clockwise (it need
    not be star-shaped around the centroid, which the footprint rings need:
    :func:`star_shaped`). ``None`` where the map is degenerate.
    """
    import igl

    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    b = np.asarray(boundary, dtype=np.int64)
    n = b.size
    if n < 3:
        return None
    far = int(np.argmax(np.linalg.norm(V[b] - V[b[0]], axis=1)))
    pins = np.array([b[0], b[far]], dtype=np.int64)
    bc = np.array([[0.0, 0.0], [float(np.linalg.norm(V[b[far]] - V[b[0]])), 0.0]])
    uv = igl.lscm(V, F, pins, bc)
    uv = np.asarray(uv[0] if isinstance(uv, tuple) else uv)
    if not np.isfinite(uv).all():
        return None
    P = uv[b]
    Q = np.roll(P, -1, axis=0)
    cr = P[:, 0] * Q[:, 1] - Q[:, 0] * P[:, 1]
    area = 0.5 * cr.sum()
    if area < 0:  # the map can come out mirrored
        P[:, 1] *= -1
        Q[:, 1] *= -1
        cr, area = -cr, -area
    if not area > 0:
        return None
    P = P - ((P + Q) * cr[:, None]).sum(axis=0) / (6 * area)
    a0 = np.arctan2(P[0, 1], P[0, 0])
    c, s = np.cos(-a0), np.sin(-a0)
    P = P @ np.array([[c, -s], [s, c]]).T
    return P


def cornered_circle(P, fractions, notch_depth: float = NOTCH_DEPTH) -> np.ndarray:
    """The unit circle with the corners of a flattened loop ``P`` (``(n, 2)``, e.g.
    :func:`developed_outline`): its vertices at their arc-length angles ``2π s`` and radius 1,
    moved by ``P``'s own local wiggle in log-polar coordinates.

    ``log |p|`` and the polar angle of ``P``'s vertices, less their Gaussian running means
    (σ a 24th of the loop, at least two vertices), move the circle's points: a slowly varying shift in log-polar
    coordinates is locally a similarity, so the loop's corners (a staircase's 90° and 270°)
    keep their angles while its overall shape (an ellipse, a bulge) is left out and the outline
    stays about round. Vertex 0 on the ``+x`` axis, largest radius 1; no point nearer the
    centre than ``1 - notch_depth`` (deeper notches are lifted to that radius, which also
    widens the corners beside them).
    """
    P = np.asarray(P, dtype=np.float64)
    s = np.asarray(fractions, dtype=np.float64)
    n = P.shape[0]
    log_r = np.log(np.maximum(np.hypot(P[:, 0], P[:, 1]), 1e-300))
    theta = 2 * np.pi * s
    dphi = np.unwrap(np.arctan2(P[:, 1], P[:, 0])) - theta
    dphi -= 2 * np.pi * np.round(dphi.mean() / (2 * np.pi))
    # A Gaussian running mean over the loop (σ: a 24th of it, at least two vertices): smooth
    # enough to leave a one-edge zigzag (a box window passes a share of it), local enough to
    # follow the overall shape.
    sigma = max(2.0, n / 24)
    m = min(int(np.ceil(3 * sigma)), n - 1)
    kernel = np.exp(-0.5 * (np.arange(-m, m + 1) / sigma) ** 2)
    kernel /= kernel.sum()

    def running_mean(x):
        return np.convolve(np.tile(x, 3)[n - m:2 * n + m], kernel, mode="valid")  # periodic

    wiggle_r = log_r - running_mean(log_r)
    angle = theta + dphi - running_mean(dphi)
    angle -= angle[0]
    # Notches no deeper than notch_depth of the radius: the footprint's pixel grid is a disk
    # inside the outline's deepest point, and a deep notch costs the texture its detail in a
    # wide band of coarse rings (benchmarks/quality.py, Fertility: 6% deep, 3961 texture
    # vertices and a flat texture 1.0-1.8% of the patch's diameter off it over seeds 0-2; 12%,
    # 3323 and 1.9-2.8%; the plain circle 4697 and 1.1%), while the seam angles came out about
    # as well at 6% as at 12% (8.2-21 degrees at 12%, 10-19.7 at 6%, on eight cases).
    r = np.maximum(np.exp(wiggle_r - wiggle_r.max()), 1.0 - notch_depth)
    return r[:, None] * np.column_stack([np.cos(angle), np.sin(angle)])


def star_shaped(P) -> bool:
    """Whether the polygon ``P`` (``(n, 2)``, vertex 0 on the ``+x`` axis) winds once
    counter-clockwise around the origin with its vertices' angles increasing."""
    phi = np.arctan2(P[:, 1], P[:, 0]) % (2 * np.pi)
    if abs(phi[0]) > 1e-9 and abs(phi[0] - 2 * np.pi) > 1e-9:
        return False
    phi[0] = 0.0
    return bool(np.all(np.diff(phi) > 1e-9))


def _polygon_radius(phi, P):
    """Distance from the origin to a star-shaped polygon ``P`` along the rays at ``phi``."""
    phi_v = np.mod(np.arctan2(P[:, 1], P[:, 0]), 2 * np.pi)
    start = int(np.argmin(phi_v))
    P = np.roll(P, -start, axis=0)
    phi_v = np.roll(phi_v, -start)
    q = np.mod(np.asarray(phi, dtype=np.float64), 2 * np.pi)
    j = np.searchsorted(phi_v, q, side="right") - 1  # the edge from vertex j to j + 1 (-1: the last)
    a = P[j % len(P)]
    e = P[(j + 1) % len(P)] - a
    d = np.stack([np.cos(q), np.sin(q)], axis=-1)
    cross = lambda u, v: u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]  # noqa: E731
    t = -cross(d, a) / cross(d, e)
    return np.hypot(*(a + t[..., None] * e).T)


def footprint_mesh(heights01, footprint: str, boundary_fractions, outline=None):
    """The texture mesh of a height map on a footprint, with a prescribed boundary.

    See :func:`_footprint_mesh_once`. An irregular boundary spacing (a patch boundary with
    edges of very different lengths) can leave inverted triangles or slivers in the
    transition; then the rings are rebuilt with as many rings as the outline's longest and
    shortest edges need (``by_edges``), then wider (``_ATTEMPTS``). The first try whose
    smallest angle reaches ``_ACCEPT_ANGLE`` is taken, else the best-shaped one; a
    :class:`TextureError` if every try inverts a triangle or has no room on the map. Rings by
    the counts alone come first: where they work they keep more of the pixel grid (by the
    edges, the quality.py patches lost 2-14% of their texture vertices at 96²).
    """
    best, best_angle, failure, refusal = None, -1.0, None, None
    for by_edges, widen in _ATTEMPTS:
        try:
            built = _footprint_mesh_once(heights01, footprint, boundary_fractions, widen, outline, by_edges)
        except _Inverted as exc:
            failure = exc
            continue
        except TextureError as exc:  # more or wider rings than the map has room for
            refusal = refusal or exc
            continue
        angle = _smallest_flat_angle(built[0], built[1])
        if angle >= _ACCEPT_ANGLE:
            return built
        if angle > best_angle:
            best, best_angle = built, angle
    if best is not None:
        return best
    if failure is None:
        raise refusal
    raise TextureError(
        f"cannot grade the texture's boundary to the patch boundary's spacing ({failure}); the patch boundary's "
        "edges differ too much in length, or the texture is too coarse for it: raise the resolution or choose "
        "another patch"
    )


# (by_edges, widen) of each try. Widening the rings by the counts alone, which the by-edges
# rings make needless where they work, came first before: on the camelhead disk at 10438
# (64²) it gave a smallest angle of 5.1° where the by-edges rings give 14°.
_ATTEMPTS = ((False, 1.0), (True, 1.0), (True, 1.6), (True, 2.5), (False, 1.6), (False, 2.5))


# A try whose smallest angle (in the plane) reaches this is taken; otherwise the best-shaped
# of all tries (the seam target of issue 8).
_ACCEPT_ANGLE = 10.0


def _smallest_flat_angle(V, F) -> float:
    """Smallest corner angle (degrees) of the triangles ``F`` of ``V``'s ``x, y``."""
    from ..quality import smallest_angles

    flat = np.column_stack([V[:, :2], np.zeros(V.shape[0])])
    return float(np.degrees(smallest_angles(flat[F]).min()))


class _Inverted(Exception):
    """The transition rings left inverted triangles."""


def _footprint_mesh_once(heights01, footprint: str, boundary_fractions, widen: float, outline=None,
                         by_edges: bool = False):
    """The texture mesh of a height map on a footprint, with a prescribed boundary.

    Parameters
    ----------
    heights01 : (rows, cols) float
        Heights already scaled to the wanted unit (any finite values).
    footprint : ``"disk"`` | ``"square"``
        The inscribed disk of the map, or the inscribed square (the whole map when it is
        square).
    boundary_fractions : (n,) float
        Arc-length fractions in ``[0, 1)``, increasing, starting at 0: boundary vertex ``k``
        sits on the outline at this fraction of its length, counter-clockwise from angle 0
        (the map's ``+x`` direction, to the right). Pass the patch boundary's own fractions.
    outline : (n, 2) float, optional
        The boundary vertices' own places instead (map units, centred at the origin, inside
        the footprint, vertex 0 on the ``+x`` axis): a star-shaped polygon such as
        :func:`cornered_circle` of the patch's :func:`developed_outline`, scaled. The rings grade from it to the pixel grid as from
        the round outline.
    widen : float
        Factor on every ring's width.
    by_edges : bool
        Count the rings from the ratio of the outline's longest and shortest edge to the pixel
        spacing too, not only from the ratio of the two loops' vertex counts.

    Returns
    -------
    V : (n_v, 3) float64
        ``(x, y, height)`` with the footprint centred at the origin and the map's longer
        side of length 1 (pixel ``(r, c)`` of the grid part at ``x = c h - …``,
        ``y = (rows - 1 - r) h - …`` as in :func:`~gttjax.geometry.grid.heightmap_mesh`).
    F : (m, 3) int64
        Counter-clockwise seen from ``+z``.
    boundary : (n,) int64
        The boundary loop; ``boundary[k]`` is at ``boundary_fractions[k]``.

    Raises
    ------
    TextureError
        The map is too small for the footprint's inner grid, or the fractions are invalid.
    """
    if footprint not in FOOTPRINTS:
        raise TextureError(f"unknown footprint {footprint!r}; use one of {FOOTPRINTS}")
    H = np.asarray(heights01, dtype=np.float64)
    rows, cols = H.shape
    s_out = np.asarray(boundary_fractions, dtype=np.float64)
    if s_out.ndim != 1 or s_out.size < 3 or s_out[0] != 0 or np.any(np.diff(s_out) <= 0) or s_out[-1] >= 1:
        raise TextureError("boundary fractions must increase from 0 and stay below 1, at least 3 of them")
    h = 1.0 / (max(rows, cols) - 1)
    R = footprint_radius(H.shape, footprint)
    n_o = s_out.size
    if outline is None:
        perimeter = footprint_perimeter(H.shape, footprint)
    else:
        outline = np.asarray(outline, dtype=np.float64)
        if outline.shape != (n_o, 2):
            raise TextureError(f"the outline must have one point per boundary fraction, shape ({n_o}, 2)")
        perimeter = float(np.linalg.norm(np.roll(outline, -1, axis=0) - outline, axis=1).sum())

    # Rings from the outer spacing to the grid's, at most doubling (or halving) each time (with
    # ``by_edges`` also where the outline's edges are longest or shortest); their widths add up
    # to the inset of the inner grid, which fixes the inner ring's size, which fixes the rings:
    # a fixed point reached in a few rounds.
    if outline is None:
        edges = np.diff(np.append(s_out, 1.0)) * perimeter
    else:
        edges = np.linalg.norm(np.roll(outline, -1, axis=0) - outline, axis=1)
    inset = 2 * h
    for _ in range(4):
        F_in = _inner_region(H.shape, R, inset, footprint, outline)
        if F_in.shape[0] < 2:
            raise TextureError(
                f"the height map ({rows}x{cols}) is too coarse for a patch boundary of {n_o} vertices; "
                "raise the resolution"
            )
        XY = grid_xy(H.shape)
        loops = boundary_loops(F_in, rows * cols)
        if len(loops) != 1:
            raise GTTError(f"internal error: the footprint's inner grid has {len(loops)} boundary loops")
        inner = loops[0]
        n_i = inner.size
        # The ratio of the two loops' spacings: of their counts, and with ``by_edges`` also of the
        # outline's longest and shortest edge to the inner loop's spacing (an uneven patch
        # boundary, edges 14x apart on a camelhead disk, needs more rings than its count says).
        ratio = max(n_o / n_i, n_i / n_o)
        if by_edges:
            ratio = max(ratio, edges.max() * n_i / perimeter, perimeter / (edges.min() * n_i))
        gaps = max(1, int(np.ceil(np.log2(ratio) - 1e-9)))
        counts = np.round(n_o * (n_i / n_o) ** (np.arange(gaps + 1) / gaps)).astype(np.int64)
        counts[0], counts[-1] = n_o, n_i
        spacing = perimeter / counts
        widths = widen * _GAP * np.maximum(spacing[:-1], spacing[1:])
        # The staircase wanders up to ~0.7 h from a smooth curve; a rebuild widens this too (a fine
        # patch boundary on a coarse map has its inner loop within a pixel of the outline).
        widths[-1] = max(widths[-1], widen * 1.2 * h)
        new_inset = widths.sum()
        if abs(new_inset - inset) < 0.25 * h:
            break
        inset = new_inset
    if inset > 0.6 * R:
        raise TextureError(
            f"a patch boundary of {n_o} vertices is too coarse for this texture: the transition from its "
            "spacing to the pixel grid would take most of the footprint; choose a larger patch or a finer base"
        )

    # Inner loop in polar form, starting at the first vertex at or after angle 0.
    Pi = XY[inner]
    phi_i = np.arctan2(Pi[:, 1], Pi[:, 0]) % (2 * np.pi)
    first = int(np.argmin(phi_i))
    inner = np.roll(inner, -first)
    Pi = XY[inner]
    phi_i = _unwrapped_angles(Pi, np.arctan2(Pi[0, 1], Pi[0, 0]) % (2 * np.pi))
    if np.any(np.diff(phi_i) <= 0):
        raise GTTError("internal error: the footprint's inner grid is not star-shaped around its centre")
    r_i = np.hypot(Pi[:, 0], Pi[:, 1])

    def inner_radius(phi):
        return np.interp(np.mod(phi - phi_i[0], 2 * np.pi) + phi_i[0],
                         np.append(phi_i, phi_i[0] + 2 * np.pi), np.append(r_i, r_i[0]))

    # Each ring is a blend, in polar coordinates, of the outline and the inner loop: its
    # radius and the angular distribution of its vertices move from the outline's (the
    # patch's own spacing) to the grid's.
    out_xy = outline_points(s_out, R, footprint) if outline is None else outline

    def outline_radius(phi):
        return _outline_radius(phi, R, footprint) if outline is None else _polygon_radius(phi, outline)

    phi_o = _unwrapped_angles(out_xy, 0.0)
    phi_o[0] = 0.0
    s_i = np.arange(n_i) / n_i
    c = np.concatenate([[0.0], np.cumsum(widths)]) / widths.sum()
    ring_xy, ring_ids = [out_xy], []
    next_id = rows * cols
    ring_ids.append(np.arange(next_id, next_id + n_o))
    next_id += n_o
    for k in range(1, gaps):
        s = np.arange(counts[k]) / counts[k]
        phi = (1 - c[k]) * _interp_periodic(s, s_out, phi_o, 2 * np.pi) + c[k] * _interp_periodic(s, s_i, phi_i, 2 * np.pi)
        rad = (1 - c[k]) * outline_radius(phi) + c[k] * inner_radius(phi)
        ring_xy.append(np.stack([rad * np.cos(phi), rad * np.sin(phi)], axis=1))
        ring_ids.append(np.arange(next_id, next_id + counts[k]))
        next_id += counts[k]
    ring_ids.append(inner)

    XY_all = np.vstack([XY] + ring_xy)
    strips = [_zip_loops(XY_all, ring_ids[k], ring_ids[k + 1]) for k in range(gaps)]
    F = np.vstack([F_in] + strips)
    free = np.zeros(XY_all.shape[0], dtype=bool)
    for ids in ring_ids[1:-1]:
        free[ids] = True
    in_transition = np.zeros(F.shape[0], dtype=bool)
    in_transition[F_in.shape[0]:] = True
    XY_all, F = _improve_transition(XY_all, F, free, in_transition)

    # Drop grid vertices outside the inner region and renumber.
    used = np.zeros(XY_all.shape[0], dtype=bool)
    used[F.ravel()] = True
    new_id = np.cumsum(used) - 1
    XY_all = XY_all[used]
    F = new_id[F]
    boundary = new_id[ring_ids[0]]

    a, b, cc = XY_all[F[:, 0]], XY_all[F[:, 1]], XY_all[F[:, 2]]
    area2 = (b[:, 0] - a[:, 0]) * (cc[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (cc[:, 0] - a[:, 0])
    if np.any(area2 <= 0):
        raise _Inverted(f"{int((area2 <= 0).sum())} inverted triangles")

    # Heights by bilinear interpolation (exact at pixel centres); x, y -> (row, col).
    col = (XY_all[:, 0] + 0.5 * h * (cols - 1)) / h
    row = (rows - 1) - (XY_all[:, 1] + 0.5 * h * (rows - 1)) / h
    z = map_coordinates(H, [np.clip(row, 0, rows - 1), np.clip(col, 0, cols - 1)], order=1, mode="nearest")
    V = np.column_stack([XY_all, z])
    return V, F, boundary


def footprint_mask(shape, footprint: str) -> np.ndarray:
    """Pixels inside the footprint (their heights are the ones the mesh samples)."""
    depth = inward_distance(grid_xy(shape), footprint_radius(shape, footprint), footprint)
    return (depth >= -1e-12).reshape(shape)
