"""Patches: a topological disk of faces on a base mesh (step 1 of Algorithm 1)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..errors import PatchError
from .topology import boundary_loops, euler_characteristic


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
    face_ids = np.unique(np.asarray(face_ids, dtype=np.int64).ravel())
    if face_ids.size == 0:
        raise PatchError("the patch has no faces")
    if face_ids[0] < 0 or face_ids[-1] >= F_base.shape[0]:
        raise PatchError(f"patch face ids must lie in 0..{F_base.shape[0] - 1}")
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
    vid = np.asarray(vertex_ids, dtype=np.int64).ravel()
    if vid.size and (vid.min() < 0 or vid.max() >= inside.size):
        raise PatchError(f"patch vertex ids must lie in 0..{inside.size - 1}")
    inside[vid] = True
    faces = np.flatnonzero(inside[F_base].all(axis=1))
    if faces.size == 0:
        raise PatchError("no face has all three vertices in the given vertex set")
    return patch_from_faces(F_base, faces)


def geodesic_disk_patch(V_base, F_base, center, radius: float) -> Patch:
    """The faces within geodesic distance ``radius`` of ``center`` (a vertex id or a point).

    Distances are exact polyhedral geodesics from the nearest vertex (``igl.exact_geodesic``);
    a face belongs to the patch when all three vertices are within ``radius``. Holes that this
    leaves (faces outside enclosed by the patch) are filled so that the patch is a disk.
    """
    import igl

    V = np.asarray(V_base, dtype=np.float64)
    F = np.asarray(F_base, dtype=np.int64)
    if np.ndim(center) == 0:
        source = int(center)
        if not 0 <= source < V.shape[0]:
            raise PatchError(f"centre vertex {source} is not in 0..{V.shape[0] - 1}")
    else:
        c = np.asarray(center, dtype=np.float64).reshape(3)
        if not np.isfinite(c).all():
            raise PatchError(f"the patch centre must be a finite point, got {c.tolist()}")
        gaps = np.linalg.norm(V - c, axis=1)
        source = int(np.argmin(gaps))
        if radius > 0 and gaps[source] > radius:
            raise PatchError(f"the patch centre {c.tolist()} is {gaps[source]:.4g} from the nearest vertex, farther "
                             f"than the radius {radius}: it is not on the surface")
    if not radius > 0:
        raise PatchError(f"the patch radius must be positive, got {radius}")
    dist = igl.exact_geodesic(V, F, np.array([source]), np.array([], dtype=np.int64),
                              np.arange(V.shape[0]), np.array([], dtype=np.int64))
    inside = np.asarray(dist).ravel() <= radius
    faces = np.flatnonzero(inside[F].all(axis=1))
    if faces.size == 0:
        raise PatchError(f"no face lies within geodesic distance {radius} of vertex {source}; increase the radius")
    # Keep the component around the centre: a radius can also catch far-away pieces.
    touching = (F[faces] == source).any(axis=1)
    if touching.any():
        comp = _face_components(F[faces])
        faces = faces[comp == comp[np.flatnonzero(touching)[0]]]
    return patch_from_faces(F, _fill_holes(F, faces))


def _fill_holes(F: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Add the outside face components not touching the largest outside region."""
    outside = np.setdiff1d(np.arange(F.shape[0]), faces)
    if outside.size == 0:
        return faces
    comp = _face_components(F[outside]) if outside.size > 1 else np.zeros(1, dtype=int)
    sizes = np.bincount(comp)
    keep_out = outside[comp == np.argmax(sizes)]
    return np.setdiff1d(np.arange(F.shape[0]), keep_out)
