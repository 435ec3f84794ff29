"""Bad input gets a clear exception naming the problem (one test per validation error)."""

from __future__ import annotations

import os

import numpy as np
import pytest

import gttjax
from gttjax.errors import (
    DegenerateGeometryError,
    GTTError,
    MeshIOError,
    MeshValidationError,
    NonManifoldError,
    OrientationError,
)
from gttjax.geometry import build_one_rings, validate_mesh

# Two triangles forming a square, consistently oriented.
SQUARE_V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=float)
SQUARE_F = np.array([[0, 1, 2], [0, 2, 3]])


def test_valid_square_passes():
    V, F = validate_mesh(SQUARE_V, SQUARE_F)
    assert V.dtype == np.float64 and F.dtype == np.int64 and F.shape == (2, 3)


def test_quads_rejected():
    with pytest.raises(MeshValidationError, match="triangles"):
        validate_mesh(SQUARE_V, np.array([[0, 1, 2, 3]]))


def test_index_out_of_range():
    with pytest.raises(MeshValidationError, match=r"faces 1 index vertices outside 0..3"):
        validate_mesh(SQUARE_V, np.array([[0, 1, 2], [0, 2, 7]]))


def test_nan_coordinates():
    V = SQUARE_V.copy()
    V[2, 1] = np.nan
    with pytest.raises(MeshValidationError, match=r"vertices 2 have NaN"):
        validate_mesh(V, SQUARE_F)


def test_repeated_vertex_in_face():
    with pytest.raises(DegenerateGeometryError, match=r"faces 1 repeat a vertex"):
        validate_mesh(SQUARE_V, np.array([[0, 1, 2], [0, 2, 2]]))


def test_zero_area_face():
    V = np.vstack([SQUARE_V, [[2, 0, 0]]])  # vertex 4 collinear with 0 and 1
    with pytest.raises(DegenerateGeometryError, match=r"faces 2 have zero area"):
        validate_mesh(V, np.array([[0, 1, 2], [0, 2, 3], [1, 0, 4]]))


def test_duplicate_face():
    with pytest.raises(DegenerateGeometryError, match="appear more than once"):
        validate_mesh(SQUARE_V, np.array([[0, 1, 2], [0, 2, 3], [1, 2, 0]]))


@pytest.mark.parametrize("copy", ["flipped, alone", "flipped, in the mesh", "same way round"])
def test_duplicate_face_found_without_sorting_the_faces_when_none_repeats(copy):
    # Faces are sorted to name the copies only where the half-edges show that one can repeat:
    # a flipped copy alone makes a closed two-face pillow whose edges look manifold.
    from gttjax.geometry.validation import _Edges, _may_repeat_a_face

    F = {"flipped, alone": [[0, 1, 2], [0, 2, 1]], "flipped, in the mesh": [[0, 1, 2], [0, 2, 3], [0, 2, 1]],
         "same way round": [[0, 1, 2], [0, 2, 3], [2, 0, 1]]}[copy]
    F = np.array(F)
    assert _may_repeat_a_face(_Edges(F, 4), F.shape[0])
    with pytest.raises(DegenerateGeometryError, match="appear more than once"):
        validate_mesh(SQUARE_V, F, allow_unreferenced=True)
    V, F = gttjax.heightmap_mesh(np.zeros((6, 7)))
    assert not _may_repeat_a_face(_Edges(F, len(V)), F.shape[0])  # a valid mesh: no sort


def test_unreferenced_vertex():
    V = np.vstack([SQUARE_V, [[5, 5, 5]]])
    with pytest.raises(MeshValidationError, match=r"vertices 4 belong to no face"):
        validate_mesh(V, SQUARE_F)


def test_non_manifold_edge():
    V = np.vstack([SQUARE_V, [[0.5, 0.5, 1.0], [0.5, 0.5, -1.0]]])
    F = np.array([[0, 1, 2], [0, 2, 3], [0, 4, 2], [2, 5, 0]])  # edge (0, 2) in four faces
    with pytest.raises(NonManifoldError, match=r"edges \(0, 2\) are shared by more than two faces"):
        validate_mesh(V, F)


def test_inconsistent_orientation():
    with pytest.raises(OrientationError, match=r"edges \(2, 0\) are traversed twice"):
        validate_mesh(SQUARE_V, np.array([[0, 1, 2], [0, 3, 2]]))


def test_non_manifold_vertex_bowtie():
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [-1, 0, 0], [-1, -1, 0]], dtype=float)
    F = np.array([[0, 1, 2], [0, 3, 4]])  # two triangles touching at vertex 0 only
    with pytest.raises(NonManifoldError, match=r"vertices 0 are not manifold"):
        validate_mesh(V, F)


@pytest.mark.parametrize("second", ["closed", "open"])
def test_vertex_fans_agree_with_libigl(second):
    # Two closed octahedra glued at one vertex (two closed fans at vertex 0), or one closed
    # and one open fan there; our vectorised fan count must flag exactly igl's vertices.
    import igl

    from gttjax.geometry.validation import _check_vertex_fans

    octa = [[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 4, 1], [5, 2, 1], [5, 3, 2], [5, 4, 3], [5, 1, 4]]
    F = np.array(octa + [[0 if v == 0 else v + 5 for v in f] for f in octa[: 8 if second == "closed" else 4]])
    n = int(F.max()) + 1
    bad_igl = np.flatnonzero(~np.asarray(igl.is_vertex_manifold(F), dtype=bool))
    assert bad_igl.tolist() == [0]
    with pytest.raises(NonManifoldError, match=r"vertices 0 are not manifold"):
        _check_vertex_fans(F, n, np.ones(n, dtype=bool))
    _check_vertex_fans(np.array(octa), 6, np.ones(6, dtype=bool))  # one octahedron: fine


def _fans_by_components(F, nv, used):
    # The reference: corners joined across interior edges, the weak components counted per
    # vertex (the check before the walks).
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components

    from gttjax.geometry.validation import _Edges

    e, m = _Edges(F, nv), F.shape[0]
    end = lambda h: h + np.where(h % 3 == 2, -2, 1)  # noqa: E731
    nxt = np.full(3 * m, -1)
    nxt[e.h1], nxt[e.h2] = end(e.h2), end(e.h1)
    has = nxt >= 0
    graph = csr_matrix((np.ones(has.sum()), (np.flatnonzero(has), nxt[has])), shape=(3 * m, 3 * m))
    n, label = connected_components(graph, directed=True, connection="weak")
    first = np.full(n, -1)
    first[label[::-1]] = np.arange(3 * m)[::-1]
    return np.flatnonzero((np.bincount(e.src[first], minlength=nv) > 1) & used)


@pytest.mark.parametrize("seed", range(12))
def test_vertex_fans_agree_with_connected_components(seed):
    # Pieces (closed spheres and open grids, some flipped) glued at random single vertices:
    # closed fans, open fans and mixes of the two at one vertex (or no merge: all manifold).
    import trimesh

    from gttjax.geometry.validation import _check_edges, non_manifold_vertices

    rng = np.random.default_rng(seed)
    parts, offset = [], 0
    for _ in range(rng.integers(2, 5)):
        if rng.random() < 0.5:
            s = trimesh.creation.icosphere(subdivisions=int(rng.integers(0, 2)))
            Fp = np.asarray(s.faces)
        else:
            Fp = gttjax.heightmap_mesh(np.zeros((int(rng.integers(3, 6)), int(rng.integers(3, 6)))))[1]
        if rng.random() < 0.3:
            Fp = Fp[:, ::-1]
        parts.append(Fp + offset)
        offset += int(Fp.max()) + 1
    F = np.vstack(parts)
    # Merge one vertex of each of some pieces into one, a few times; no two pieces twice (two
    # merges between the same pieces could join an edge of each), no vertex twice.
    label, joined, taken = np.arange(offset), set(), set()
    for _ in range(rng.integers(1, 4)):
        chosen = [k for k in range(len(parts)) if rng.random() < 0.7]
        pairs = {(a, b) for a in chosen for b in chosen if a < b}
        if len(chosen) < 2 or pairs & joined:
            continue
        joined |= pairs
        picks = [int(rng.choice(np.setdiff1d(np.unique(parts[k]), list(taken)))) for k in chosen]
        taken.update(picks)
        label[picks] = picks[0]
    F = label[F]
    used = np.zeros(offset, dtype=bool)
    used[F.ravel()] = True
    edges = _check_edges(F, offset)  # vertex merges across pieces leave every edge manifold
    expected = _fans_by_components(F, offset, used)
    merged = np.flatnonzero(np.bincount(label, minlength=offset) > 1)
    np.testing.assert_array_equal(expected, merged)  # each merge: one fan per piece at one vertex
    np.testing.assert_array_equal(non_manifold_vertices(F, offset, used, edges), expected)
    np.testing.assert_array_equal(non_manifold_vertices(F, offset, used), expected)


def test_topology_rejects_two_fans():
    # Two closed cones sharing their apex 0 (combinatorially: two closed fans of 4 faces).
    F = [[0, 1 + k, 1 + (k + 1) % 4] for k in range(4)] + [[0, 5 + k, 5 + (k + 1) % 4] for k in range(4)]
    with pytest.raises(NonManifoldError, match="vertex 0"):
        build_one_rings(np.array(F), 9)


def test_missing_file(tmp_path):
    with pytest.raises(MeshIOError, match="not found"):
        gttjax.load_mesh(tmp_path / "nope.obj")


def test_unsupported_suffix(tmp_path):
    p = tmp_path / "mesh.xyz"
    p.write_text("0 0 0\n")
    with pytest.raises(MeshIOError, match="unsupported mesh format"):
        gttjax.load_mesh(p)


def test_garbage_file(tmp_path):
    p = tmp_path / "mesh.off"
    p.write_text("this is not an OFF file\n")
    with pytest.raises(MeshIOError):
        gttjax.load_mesh(p)


def test_errors_share_a_base_class():
    for exc in (MeshIOError, MeshValidationError, NonManifoldError, OrientationError, DegenerateGeometryError):
        assert issubclass(exc, GTTError)


@pytest.mark.parametrize("suffix", [".obj", ".ply", ".off", ".stl"])
def test_round_trip_formats(tmp_path, suffix):
    V, F = gttjax.heightmap_mesh(np.zeros((4, 5)))
    path = tmp_path / f"grid{suffix}"
    gttjax.save_mesh(path, V, F)
    V2, F2 = gttjax.load_mesh(path)
    assert V2.shape == V.shape and F2.shape == F.shape
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask  # like any file the user writes, not 0600
    # STL stores float32 and merges by position; compare geometry, not indices.
    np.testing.assert_allclose(np.sort(V2, axis=0), np.sort(V, axis=0), atol=1e-6)


def test_spot_seams_are_merged(meshes):
    V, F = meshes["spot.obj"]
    assert V.shape[0] == 2930 and F.shape[0] == 5856  # the data README's counts
    assert build_one_rings(F, len(V)).boundary_loops == ()  # watertight after merging


def test_validated_mesh_counts_the_boundary_edges_it_sorts_anyway():
    # One pass over the half-edges serves every check and says whether the mesh is closed.
    from gttjax.geometry.validation import validated_mesh

    assert validated_mesh(SQUARE_V, SQUARE_F)[2] == 4
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
    F = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])  # a closed tetrahedron
    assert validated_mesh(V, F)[2] == 0
