"""Geometric textures: height-map images become grid meshes; detail meshes are taken as they are."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import MeshIOError, TextureError
from ..geometry.grid import heightmap_mesh
from ..geometry.io import MESH_SUFFIXES, load_mesh
from ..geometry.topology import boundary_loops, euler_characteristic

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")


@dataclass(frozen=True)
class Texture:
    """A geometric texture ``M_S``: an open disk mesh with one boundary loop.

    Attributes
    ----------
    V, F : arrays
        Vertices and faces (counter-clockwise seen from the side the relief points to).
    kind : str
        ``"heightmap"`` (handles by eq. 27, displacement ``ε = z``) or ``"mesh"`` (a 3D detail
        mesh, handles by eq. 30 with a local displacement vector).
    boundary : (b,) int64
        The boundary loop, oriented as the faces imply.
    """

    V: np.ndarray
    F: np.ndarray
    kind: str
    boundary: np.ndarray

    @property
    def n_vertices(self) -> int:
        return int(self.V.shape[0])


def read_heightmap(path) -> np.ndarray:
    """Read grey values from an image (8/16-bit, grey or colour) or a ``.npy`` array.

    Colour images are converted to luminance (ITU-R 601 weights). Values are returned as
    they are stored: :func:`heightmap_texture` normalises by the map's own range, so the bit
    depth does not matter.
    """
    path = Path(path)
    if not path.is_file():
        raise MeshIOError(f"height map not found: {path}")
    suffix = path.suffix.lower()
    if suffix == ".npy":
        try:
            return np.asarray(np.load(path, allow_pickle=False), dtype=np.float64)
        except Exception as exc:
            raise MeshIOError(f"cannot read {path}: {exc}") from exc
    if suffix not in IMAGE_SUFFIXES:
        raise MeshIOError(f"unsupported height-map format {suffix!r}; use .npy or one of {IMAGE_SUFFIXES}")
    from PIL import Image

    try:
        with Image.open(path) as img:
            arr = np.asarray(img)
    except Exception as exc:
        raise MeshIOError(f"cannot read image {path}: {exc}") from exc
    if arr.ndim == 3:
        return arr[..., :3].astype(np.float64) @ np.array([0.299, 0.587, 0.114])
    return arr.astype(np.float64)


def _resample(h: np.ndarray, resolution: int) -> np.ndarray:
    from PIL import Image

    rows, cols = h.shape
    scale = resolution / max(rows, cols)
    size = (max(3, round(cols * scale)), max(3, round(rows * scale)))
    img = Image.fromarray(h.astype(np.float32), mode="F")
    return np.asarray(img.resize(size, Image.Resampling.BICUBIC if scale > 1 else Image.Resampling.BOX), dtype=np.float64)


def heightmap_texture(heights, *, height: float = 0.05, resolution: int | None = None) -> Texture:
    """A grid texture from a height map, one vertex per pixel centre.

    Parameters
    ----------
    heights : (rows, cols) array
        Grey values (any real range); they are normalised to ``[0, 1]`` by their own min and
        max, so ``height`` alone sets the relief.
    height : float
        Relief amplitude as a fraction of the texture's longer side (which is 1): heights
        span ``[0, height]``. The whole texture is later scaled to the patch, relief included.
    resolution : int, optional
        Resample (box filter down, bicubic up) so that the longer side has this many pixels;
        the aspect ratio is kept.
    """
    h = np.asarray(heights, dtype=np.float64)
    if h.ndim != 2:
        raise TextureError(f"a height map must be 2D, got shape {h.shape}")
    if not np.isfinite(h).all():
        bad = np.argwhere(~np.isfinite(h))[0]
        raise TextureError(f"height map has NaN or inf values (first at row {bad[0]}, column {bad[1]})")
    if not np.isfinite(height):
        raise TextureError(f"height must be finite, got {height}")
    if resolution is not None:
        if resolution < 3:
            raise TextureError(f"resolution must be at least 3, got {resolution}")
        h = _resample(h, int(resolution))
    if min(h.shape) < 3:
        raise TextureError(f"a height map needs at least 3x3 pixels, got {h.shape}")
    span = float(h.max() - h.min())
    h = (h - h.min()) / span if span > 0 else np.zeros_like(h)
    V, F = heightmap_mesh(h * height, 1.0 / (max(h.shape) - 1))
    V[:, 2] = h.ravel() * height
    return Texture(V, F, "heightmap", boundary_loops(F, len(V))[0])


def mesh_texture(V, F) -> Texture:
    """A 3D detail mesh as a texture; it must be an open disk with one boundary loop."""
    from ..geometry.validation import validate_mesh

    V, F = validate_mesh(V, F)
    loops = boundary_loops(F, len(V))
    if len(loops) != 1:
        raise TextureError(
            f"a detail-mesh texture needs exactly one boundary loop, found {len(loops)}"
            + (" (it is closed)" if not loops else "")
        )
    if euler_characteristic(F, len(V)) != 1:
        raise TextureError("a detail-mesh texture must be a topological disk (it has a handle)")
    return Texture(V, F, "mesh", loops[0])


def load_texture(path, *, height: float = 0.05, resolution: int | None = None) -> Texture:
    """A texture from a file: an image or ``.npy`` height map, or an OBJ/PLY/OFF/STL mesh."""
    suffix = Path(path).suffix.lower()
    if suffix in MESH_SUFFIXES:
        return mesh_texture(*load_mesh(path))
    return heightmap_texture(read_heightmap(path), height=height, resolution=resolution)
