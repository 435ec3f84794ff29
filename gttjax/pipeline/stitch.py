"""Stitching (step 4 of Algorithm 1): the base outside the patch plus the solved texture."""

from __future__ import annotations

import numpy as np


def stitch(V_base, F_base, patch_faces, patch_interior, texture_F, texture_boundary, boundary_targets,
           texture_V):
    """One mesh from the base without the patch and the texture in its place.

    Parameters
    ----------
    V_base, F_base : base mesh (already refined along the patch boundary).
    patch_faces : (k,) int
        Faces of ``F_base`` to remove.
    patch_interior : (p,) int
        Base vertices strictly inside the patch (removed).
    texture_F : (t, 3) int
        Texture faces (texture vertex ids).
    texture_boundary : (b,) int
        Texture boundary vertex ids; ``texture_boundary[i]`` is glued to base vertex
        ``boundary_targets[i]``.
    texture_V : (n_S, 3) float
        Texture vertex positions (solved); boundary rows are ignored (the base's are kept).

    Returns
    -------
    V, F, base_index, texture_index
        The stitched mesh; for every output vertex that is a base vertex, its base id
        (``-1`` for texture interior vertices); and for every texture vertex, its output id.
        Base vertices are copied bit for bit.
    """
    V_base = np.asarray(V_base)
    n_base = V_base.shape[0]
    keep_face = np.ones(F_base.shape[0], dtype=bool)
    keep_face[patch_faces] = False
    keep_vertex = np.ones(n_base, dtype=bool)
    keep_vertex[patch_interior] = False
    base_map = -np.ones(n_base, dtype=np.int64)
    base_ids = np.flatnonzero(keep_vertex)
    base_map[base_ids] = np.arange(base_ids.size)
    n_S = texture_V.shape[0]
    is_bnd = np.zeros(n_S, dtype=bool)
    is_bnd[texture_boundary] = True
    tex_interior = np.flatnonzero(~is_bnd)
    tex_map = np.empty(n_S, dtype=np.int64)
    tex_map[tex_interior] = base_ids.size + np.arange(tex_interior.size)
    tex_map[texture_boundary] = base_map[boundary_targets]
    V = np.vstack([V_base[base_ids], np.asarray(texture_V)[tex_interior]])
    F = np.vstack([base_map[F_base[keep_face]], tex_map[np.asarray(texture_F)]])
    base_index = np.concatenate([base_ids, -np.ones(tex_interior.size, dtype=np.int64)])
    return V, F, base_index, tex_map
