"""The disk-map correspondence between the texture and the base patch (§5.2).

Both the patch and the texture are mapped to the unit disk with the same angles for glued
boundary vertices; a texture vertex corresponds to the point of the patch whose disk image
it shares. This is the correspondence the handles (27) are built on, and the reference of
the quality figures (folds against the base normal, relief against the base surface) and
of exact displacement mapping (eq. 1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Correspondence:
    """For each texture vertex: where it sits on the base patch.

    Attributes
    ----------
    output_ids : (n_S,) int64 or None
        The texture vertex's id in the output mesh (None before stitching).
    base_faces : (n_S,) int64
        The face of the base mesh (as given, before any boundary splitting) it maps to.
    barycentric : (n_S, 3) float64
        Its barycentric coordinates in that face (corners in the face's vertex order).
    base_points : (n_S, 3) float64
        The corresponding point of the base surface.
    base_normals : (n_S, 3) float64
        The base's unit normal there (area-weighted vertex normals, interpolated).
    offsets : (n_S,) float64 or None
        The offsets along the normal that were asked for (a height map's ε of eq. 27, mesh
        units); None for a detail mesh.
    """

    output_ids: np.ndarray
    base_faces: np.ndarray
    barycentric: np.ndarray
    base_points: np.ndarray
    base_normals: np.ndarray
    offsets: np.ndarray | None = None

    def displaced(self, offsets=None) -> np.ndarray:
        """Exact displacement mapping (eq. 1): ``p + ε n`` for each texture vertex, with the
        requested offsets unless others are given (the GTT-DM reference of §7)."""
        eps = self.offsets if offsets is None else offsets
        if eps is None:
            raise ValueError("no offsets: a detail-mesh texture has none; pass them")
        return self.base_points + np.asarray(eps, dtype=np.float64)[:, None] * self.base_normals

    def offsets_of(self, X) -> np.ndarray:
        """Each texture vertex's offset from the base along its normal at positions ``X``
        ``(n_S, 3)``: ``(x - p) · n``, the inverse of :meth:`displaced` (the relief achieved, as
        the quality figures measure it)."""
        return np.sum((np.asarray(X, dtype=np.float64) - self.base_points) * self.base_normals, axis=1)


def disk_correspondence(texture_uv, patch_uv, patch, V_base, base_normals, output_ids=None) -> Correspondence:
    """Locate each texture vertex's disk image in the patch's disk map.

    Points just outside the patch's polygonal disk (the texture's boundary vertices lie on
    the unit circle, the patch's polygon inside it) go to the nearest point of the polygon.
    """
    import igl

    uv3 = np.column_stack([np.asarray(patch_uv, dtype=np.float64), np.zeros(len(patch_uv))])
    q3 = np.column_stack([np.asarray(texture_uv, dtype=np.float64), np.zeros(len(texture_uv))])
    faces = np.ascontiguousarray(patch.faces, dtype=np.int64)
    _, face, closest = igl.point_mesh_squared_distance(q3, uv3, faces)
    face = np.asarray(face, dtype=np.int64)
    corners = faces[face]
    bary = igl.barycentric_coordinates(closest, uv3[corners[:, 0]], uv3[corners[:, 1]], uv3[corners[:, 2]])
    bary = np.clip(np.asarray(bary), 0.0, 1.0)
    bary /= bary.sum(axis=1, keepdims=True)
    ids = patch.vertex_ids[corners]
    points = np.einsum("nk,nkc->nc", bary, np.asarray(V_base)[ids])
    normals = np.einsum("nk,nkc->nc", bary, np.asarray(base_normals)[ids])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
    ids_out = None if output_ids is None else np.asarray(output_ids, dtype=np.int64)
    return Correspondence(ids_out, patch.face_ids[face], bary, points, normals)
