"""Algorithm 1: textures, boundary setting, disk maps, soft constraints, stitching, transfer()."""

from .texture import Texture, heightmap_texture, load_texture, mesh_texture, read_heightmap
from .transfer import DEFAULT_LAMBDA, METHODS, TransferResult, transfer

__all__ = [
    "Texture", "heightmap_texture", "load_texture", "mesh_texture", "read_heightmap",
    "TransferResult", "transfer", "METHODS", "DEFAULT_LAMBDA",
]
