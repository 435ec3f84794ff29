"""Grid meshes: the geometric texture of a height map (one vertex per pixel centre)."""

from __future__ import annotations

import numpy as np

from ..errors import TextureError


def heightmap_mesh(heights, pixel_size: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A triangulated grid with one vertex per pixel centre, ``z`` = height.

    Parameters
    ----------
    heights : (rows, cols) array
        Heights in the same length unit as ``pixel_size``; must be finite, at least 3x3.
    pixel_size : float
        Distance between neighbouring pixel centres; the aspect ratio is kept.

    Returns
    -------
    V : (rows*cols, 3) float64
        Vertex ``r*cols + c`` sits at ``(c * pixel_size, (rows-1-r) * pixel_size, heights[r, c])``
        so that image row 0 is at the top, as it is displayed.
    F : (2*(rows-1)*(cols-1), 3) int64
        Counter-clockwise seen from ``+z``; each pixel square is split along alternating
        diagonals so that the grid has no preferred direction.
    """
    h = np.asarray(heights, dtype=np.float64)
    if h.ndim != 2 or min(h.shape) < 3:
        raise TextureError(f"a height map must be a 2D array of at least 3x3, got shape {h.shape}")
    if not np.isfinite(h).all():
        bad = np.argwhere(~np.isfinite(h))[0]
        raise TextureError(f"height map has NaN or inf values (first at row {bad[0]}, column {bad[1]})")
    rows, cols = h.shape
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    V = np.stack([c * pixel_size, (rows - 1 - r) * pixel_size, h], axis=-1).reshape(-1, 3)
    idx = np.arange(rows * cols).reshape(rows, cols)
    tl, tr = idx[:-1, :-1], idx[:-1, 1:]
    bl, br = idx[1:, :-1], idx[1:, 1:]
    flip = ((r[:-1, :-1] + c[:-1, :-1]) % 2).astype(bool)
    # bl -> br -> tr -> tl runs counter-clockwise seen from +z (rows go down in y).
    t1 = np.where(flip[..., None], np.stack([bl, br, tl], -1), np.stack([bl, br, tr], -1))
    t2 = np.where(flip[..., None], np.stack([br, tr, tl], -1), np.stack([bl, tr, tl], -1))
    F = np.concatenate([t1.reshape(-1, 3), t2.reshape(-1, 3)])
    return V, F.astype(np.int64)
