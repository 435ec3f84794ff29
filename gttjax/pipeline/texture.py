"""Geometric textures: height-map images become grid meshes; detail meshes are taken as they are."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from .._args import choice, integer, real
from .._memory import available_memory
from ..errors import GTTError, MeshIOError, ResourceError, TextureError
from ..geometry.footprint import footprint_area, footprint_mesh, footprint_perimeter
from ..geometry.io import MESH_SUFFIXES, load_mesh
from ..geometry.topology import boundary_loops, euler_characteristic

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")


def texture_scale(scale_by: str, patch_area: float, patch_length: float, texture_area: float,
                  texture_length: float) -> float:
    """The uniform factor that sizes a texture (its planar area and outline length) onto a patch.

    ``"area"``: the texture covers the patch's surface area. ``"boundary"``: its outline is as
    long as the patch boundary (the paper's rule, ``|b_P| / |b_S|``). GTT-MVE reproduces the
    texture up to a local similarity, so a texture sized larger than the area it must cover
    shrinks in the solve, its relief with it: a patch boundary made of mesh edges zigzags and
    is longer than a smooth outline around the same area (16 % on a disk of a planar grid),
    and by the boundary rule the relief came out 3-30 % short (``benchmarks/quality.py``).
    """
    if scale_by == "area":
        return float(np.sqrt(patch_area / texture_area))
    return float(patch_length / texture_length)


class Texture:
    """A geometric texture ``M_S``: an open disk mesh with one boundary loop.

    Attributes
    ----------
    V, F : arrays
        Vertices and faces (counter-clockwise seen from the side the relief points to). For a
        height map this is the texture on its own (footprint outline sampled at the pixel
        spacing, relief ``height`` times the footprint's diameter), built when first read:
        :func:`transfer` never reads it, it builds the texture with one boundary vertex per
        patch boundary vertex instead (:meth:`fitted`).
    kind : str
        ``"heightmap"`` (handles by eq. 27, displacement ``ε = z``) or ``"mesh"`` (a 3D detail
        mesh, handles by eq. 30 with a local displacement vector).
    boundary : (b,) int64
        The boundary loop, oriented as the faces imply.
    heights : (rows, cols) float, optional
        Height maps only: the map normalised to ``[0, 1]`` over the footprint, the falloff
        applied.
    footprint : ``"disk"`` | ``"square"``, optional
        Height maps only: the part of the map that is glued to the patch (see
        :func:`heightmap_texture`).
    height, relief : float
        Height maps only: the relief asked for, as a fraction of the patch's diameter
        (``height``), or in mesh units (``relief``, which wins when given).
    """

    def __init__(self, V, F, kind: str, boundary, heights: np.ndarray | None = None, footprint: str | None = None,
                 height: float = 0.05, relief: float | None = None):
        if V is None and kind != "heightmap":
            raise TextureError("only a height-map texture builds its own mesh")
        self._mesh = None if V is None else (V, F, boundary)
        self.kind, self.heights, self.footprint = kind, heights, footprint
        self.height, self.relief = height, relief

    def _own_mesh(self):
        if self._mesh is None:
            from ..geometry.footprint import footprint_radius

            h = self.heights
            n_b = max(8, int(round(footprint_perimeter(h.shape, self.footprint) * (max(h.shape) - 1))))
            V, F, boundary = footprint_mesh(h, self.footprint, np.arange(n_b) / n_b)
            V[:, 2] *= (self.relief if self.relief is not None
                        else self.height * 2 * footprint_radius(h.shape, self.footprint))
            self._mesh = (V, F, boundary)
        return self._mesh

    @property
    def V(self) -> np.ndarray:
        return self._own_mesh()[0]

    @property
    def F(self) -> np.ndarray:
        return self._own_mesh()[1]

    @property
    def boundary(self) -> np.ndarray:
        return self._own_mesh()[2]

    @property
    def n_vertices(self) -> int:
        return int(self.V.shape[0])

    def relief_for(self, patch_diameter: float) -> float:
        """The relief in mesh units on a patch of this diameter (boundary length / π)."""
        return float(self.relief) if self.relief is not None else float(self.height) * float(patch_diameter)

    def scale_on(self, patch_area: float, boundary_length: float, scale_by: str = "area", outline=None) -> float:
        """The factor from the map's units (longer side 1) to mesh units on a patch of this
        surface area and boundary length (:func:`texture_scale`); ``outline``: the polygon
        the texture is cut to instead of the footprint's own outline (:meth:`fitted`)."""
        shape = self.heights.shape
        if outline is None:
            return texture_scale(scale_by, patch_area, boundary_length, footprint_area(shape, self.footprint),
                                 footprint_perimeter(shape, self.footprint))
        Q = np.roll(outline, -1, axis=0)
        area = 0.5 * float(np.sum(outline[:, 0] * Q[:, 1] - Q[:, 0] * outline[:, 1]))
        return texture_scale(scale_by, patch_area, boundary_length, area, float(np.linalg.norm(Q - outline, axis=1).sum()))

    def outline(self, boundary_fractions, scale: float) -> np.ndarray:
        """Points ``(n, 3)`` on the footprint's outline (``z = 0``) at arc-length fractions, in
        mesh units at this scale (:meth:`scale_on`)."""
        from ..geometry.footprint import footprint_radius, outline_points

        xy = outline_points(boundary_fractions, footprint_radius(self.heights.shape, self.footprint), self.footprint)
        return np.column_stack([xy * scale, np.zeros(len(xy))])

    def fitted(self, boundary_fractions, scale: float, patch_diameter: float, outline=None):
        """The height-map texture in mesh units, fitted to a patch boundary.

        Parameters
        ----------
        boundary_fractions : (n,) float
            Arc-length fractions of the patch boundary's vertices, from the start vertex.
        scale : float
            The planar factor from the map's units to mesh units (:meth:`scale_on`).
        patch_diameter : float
            The patch's diameter (boundary length / π), which ``height`` is a fraction of.
        outline : (n, 2) float, optional
            Places for the boundary vertices (map units, inside the footprint): the texture is
            cut to this polygon instead of the footprint's outline
            (:func:`~gttjax.geometry.footprint.footprint_mesh`).

        Returns
        -------
        V, F, boundary
            ``V`` in mesh units (``z`` the relief), ``boundary[k]`` at
            ``boundary_fractions[k]`` of the footprint's outline.
        """
        if self.kind != "heightmap":
            raise TextureError("only height-map textures are fitted to a patch boundary")
        V, F, boundary = footprint_mesh(self.heights, self.footprint, boundary_fractions, outline)
        V[:, :2] *= scale
        V[:, 2] *= self.relief_for(patch_diameter)
        return V, F, boundary


# Size limits, checked before any work (a too-large job is refused, never started):
MAX_IMAGE_PIXELS = 64_000_000  # an image file larger than 8000 x 8000 is not decoded
MAX_TEXTURE_VERTICES = 1024 * 1024  # a texture mesh: 1024² pixels of a square footprint
# Peak memory of a transfer grows with the texture: `python benchmarks/memory.py` (2 cores,
# SuperLU, Spot, GTT-MVE) measured 0.60 / 1.28 / 4.93 GB at 6k / 23k / 91k texture vertices on
# the former host loop, and 0.85 / 1.66 GB at 6k / 23k on the one Gauss-Newton (whose
# preconditioner refresh is refused when its factor would not fit: see
# gttjax.solvers.gauss_newton.refresh_bytes; benchmarks/RESULTS.md). The estimate below lies
# above every one of them.
BASE_BYTES = 560e6
BYTES_PER_TEXTURE_VERTEX = 52e3


def check_texture_size(n_vertices: int, what: str = "the texture") -> None:
    """Refuse a texture of more than :data:`MAX_TEXTURE_VERTICES` vertices, or one whose
    transfer would need more memory than is available (estimate: ``BASE_BYTES +
    BYTES_PER_TEXTURE_VERTEX * n``). Set ``GTTJAX_MEMORY_CHECK=0`` to skip the memory test."""
    import os

    if n_vertices > MAX_TEXTURE_VERTICES:
        raise ResourceError(
            f"{what} has {n_vertices:,} vertices, over gttjax's limit of {MAX_TEXTURE_VERTICES:,} (1024² "
            f"pixels); resample it with resolution= (CLI: --resolution), e.g. 512")
    if os.environ.get("GTTJAX_MEMORY_CHECK", "1") == "0":
        return
    need = BASE_BYTES + BYTES_PER_TEXTURE_VERTEX * n_vertices
    avail = available_memory()
    if avail is not None and need > 0.9 * avail:
        fits = max(0, int((0.9 * avail - BASE_BYTES) / BYTES_PER_TEXTURE_VERTEX))
        raise ResourceError(
            f"{what} has {n_vertices:,} vertices; its transfer needs about {need / 1e9:.1f} GB of memory and "
            f"{avail / 1e9:.1f} GB are available. Use a lower resolution (about {fits:,} vertices fit, e.g. "
            f"resolution={int(np.sqrt(fits / 0.785))} for a disk footprint) or set GTTJAX_MEMORY_CHECK=0")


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
            arr = np.load(path, allow_pickle=False)
        except Exception as exc:
            raise MeshIOError(f"cannot read {path}: {exc}") from exc
        if arr.size > MAX_IMAGE_PIXELS:
            raise ResourceError(f"{path}: {arr.size:,} values, over gttjax's limit of {MAX_IMAGE_PIXELS:,}")
        if arr.dtype == bool or not np.issubdtype(arr.dtype, np.number) or np.iscomplexobj(arr):
            raise TextureError(f"{path}: a height map must hold real numbers, got dtype {arr.dtype}")
        return np.asarray(arr, dtype=np.float64)
    if suffix not in IMAGE_SUFFIXES:
        raise MeshIOError(f"unsupported height-map format {suffix!r}; use .npy or one of {IMAGE_SUFFIXES}")
    from PIL import Image

    try:
        with Image.open(path) as img:
            if img.width * img.height > MAX_IMAGE_PIXELS:
                raise ResourceError(f"{path}: {img.width} x {img.height} pixels, over gttjax's limit of "
                                    f"{MAX_IMAGE_PIXELS:,} pixels; downsample it first")
            return _image_heights(img, path)
    except GTTError:
        raise
    except Exception as exc:
        raise MeshIOError(f"cannot read image {path}: {exc}") from exc


def _image_heights(img, path) -> np.ndarray:
    """Grey values of a PIL image in any mode: palettes are looked up, alpha is dropped (with a
    warning when it is not opaque), colour becomes ITU-R 601 luminance."""
    mode = img.mode
    if mode in ("P", "PA"):  # palette indices mean nothing as heights: look the colours up
        img = img.convert("RGBA")
        mode = "RGBA"
    elif mode in ("CMYK", "YCbCr", "LAB", "HSV"):
        img = img.convert("RGB")
        mode = "RGB"
    if mode in ("LA", "La", "RGBA", "RGBa"):
        alpha = np.asarray(img.getchannel("A"))
        if alpha.min() < 255:  # not fully opaque
            warnings.warn(f"{path}: the image's alpha channel is ignored (only grey values are heights)",
                          UserWarning, stacklevel=4)
        img = img.getchannel("L") if mode in ("LA", "La") else img.convert("RGB")
        mode = img.mode
    arr = np.asarray(img)
    if arr.ndim == 3:
        if arr.shape[2] < 3:
            raise TextureError(f"{path}: unsupported image layout {arr.shape} (mode {mode})")
        return arr[..., :3].astype(np.float64) @ np.array([0.299, 0.587, 0.114])
    if arr.ndim != 2:
        raise TextureError(f"{path}: unsupported image layout {arr.shape} (mode {mode})")
    return arr.astype(np.float64)


def _resample(h: np.ndarray, resolution: int) -> np.ndarray:
    from PIL import Image

    rows, cols = h.shape
    scale = resolution / max(rows, cols)
    size = (max(3, round(cols * scale)), max(3, round(rows * scale)))
    img = Image.fromarray(h.astype(np.float32), mode="F")
    return np.asarray(img.resize(size, Image.Resampling.BICUBIC if scale > 1 else Image.Resampling.BOX), dtype=np.float64)


def heightmap_texture(heights, *, height: float = 0.05, relief: float | None = None, resolution: int | None = None,
                      footprint: str = "disk", falloff: float = 0.0) -> Texture:
    """A texture from a height map: the map's pixel grid on a footprint, one vertex per pixel.

    Parameters
    ----------
    heights : (rows, cols) array
        Grey values (any real range); they are normalised to ``[0, 1]`` by their min and max
        over the footprint, so ``height`` (or ``relief``) alone sets the relief.
    height : float
        The relief (peak to valley) as a fraction of the patch's diameter, taken as the
        patch boundary's length / π (exactly the diameter for a round patch). Default 0.05.
    relief : float, optional
        The relief in mesh units; overrides ``height``.
    resolution : int, optional
        Resample (box filter down, bicubic up) so that the longer side has this many pixels;
        the aspect ratio is kept.
    footprint : ``"disk"`` | ``"square"``
        The part of the map that is glued to the patch. ``"disk"`` (default): the inscribed
        disk, for the round patches :func:`~gttjax.geometry.geodesic_disk_patch` makes; a
        square map glued to a round patch folds near its corners. ``"square"``: the
        inscribed square, for square patches chosen by faces.
    falloff : float
        Width, as a fraction of the footprint's radius, of a smooth ramp that takes the relief
        to zero at the boundary (which is glued onto the base surface). 0 (default): none.
    """
    from ..geometry.footprint import FOOTPRINTS, footprint_mask, footprint_radius

    h = np.asarray(heights)
    if h.ndim != 2:
        raise TextureError(f"a height map must be 2D, got shape {h.shape}")
    if resolution is None:  # the size check comes first: before any per-pixel work
        check_texture_size(_footprint_vertices(h.shape, footprint), f"the {h.shape[0]} x {h.shape[1]} height map")
    if not np.isrealobj(h) or not np.issubdtype(h.dtype, np.number) or h.dtype == bool:
        raise TextureError(f"a height map must hold real numbers, got dtype {h.dtype}")
    h = h.astype(np.float64)
    if not np.isfinite(h).all():
        bad = np.argwhere(~np.isfinite(h))[0]
        raise TextureError(f"height map has NaN or inf values (first at row {bad[0]}, column {bad[1]})")
    height = real("height", height, low=0.0, error=TextureError)
    relief = real("relief", relief, low=0.0, none=True, error=TextureError)
    falloff = real("falloff (a fraction of the footprint's radius)", falloff, low=0.0, high=1.0, error=TextureError)
    choice("footprint", footprint, FOOTPRINTS, error=TextureError)
    if integer("resolution", resolution, low=3, none=True, error=TextureError) is not None:
        rows, cols = h.shape
        scale = resolution / max(rows, cols)
        check_texture_size(_footprint_vertices((rows * scale, cols * scale), footprint),
                           f"the height map at resolution {resolution}")
        h = _resample(h, int(resolution))
    if min(h.shape) < 3:
        raise TextureError(f"a height map needs at least 3x3 pixels, got {h.shape}")
    inside = footprint_mask(h.shape, footprint)
    lo, hi = h[inside].min(), h[inside].max()
    h = np.clip((h - lo) / (hi - lo), 0.0, 1.0) if hi > lo else np.zeros_like(h)
    if falloff > 0:
        h = h * _falloff_weights(h.shape, footprint, falloff * footprint_radius(h.shape, footprint))
    # The texture on its own (its outline sampled at about the pixel spacing) is built when
    # first read (Texture.V).
    return Texture(None, None, "heightmap", None, heights=h, footprint=footprint, height=float(height),
                   relief=None if relief is None else float(relief))


def _footprint_vertices(shape, footprint) -> int:
    """About how many vertices a footprint mesh of a ``shape`` map has (before building it)."""
    side = float(min(shape))  # both footprints are inscribed in the map
    return int(np.pi / 4 * side * side) if footprint == "disk" else int(side * side)


def _falloff_weights(shape, footprint, width):
    """A C¹ ramp (smoothstep) from 0 on the footprint's outline to 1 at ``width`` inside it."""
    from ..geometry.footprint import footprint_radius, grid_xy, inward_distance

    radius = footprint_radius(shape, footprint)
    d = inward_distance(grid_xy(shape), radius, footprint)
    if width <= 1e-9 * radius:  # narrower than any pixel: a step (only the outline itself is flat)
        return (d > 0).astype(np.float64).reshape(shape)
    t = np.clip(d / width, 0.0, 1.0)
    return (t * t * (3 - 2 * t)).reshape(shape)


def mesh_texture(V, F) -> Texture:
    """A 3D detail mesh as a texture; it must be an open disk with one boundary loop."""
    from ..geometry.validation import validate_mesh

    V, F = validate_mesh(V, F)
    check_texture_size(len(V), "the detail mesh")
    loops = boundary_loops(F, len(V))
    if len(loops) != 1:
        raise TextureError(
            f"a detail-mesh texture needs exactly one boundary loop, found {len(loops)}"
            + (" (it is closed)" if not loops else "")
        )
    if euler_characteristic(F, len(V)) != 1:
        raise TextureError("a detail-mesh texture must be a topological disk (it has a handle)")
    return Texture(V, F, "mesh", loops[0])


def load_texture(path, **heightmap_options) -> Texture:
    """A texture from a file: an image or ``.npy`` height map (options as for
    :func:`heightmap_texture`), or an OBJ/PLY/OFF/STL detail mesh."""
    suffix = Path(path).suffix.lower()
    if suffix in MESH_SUFFIXES:
        return mesh_texture(*load_mesh(path))
    return heightmap_texture(read_heightmap(path), **heightmap_options)
