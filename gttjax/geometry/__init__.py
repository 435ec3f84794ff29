"""Preprocessing tier (NumPy, SciPy, libigl): IO, validation, one-ring topology, grids."""

from .grid import heightmap_mesh
from .patch import Patch, geodesic_disk_patch, patch_from_faces, patch_from_vertices, smooth_patch_boundary
from .io import MESH_SUFFIXES, atomic_write_bytes, load_mesh, save_mesh
from .topology import boundary_loops, build_one_rings, fixed_bucket, size_bucket, valence_bucket
from .validation import as_mesh_arrays, validate_mesh

__all__ = [
    "heightmap_mesh", "load_mesh", "save_mesh", "atomic_write_bytes", "MESH_SUFFIXES",
    "build_one_rings", "boundary_loops", "fixed_bucket", "size_bucket", "valence_bucket",
    "validate_mesh", "as_mesh_arrays",
    "Patch", "patch_from_faces", "patch_from_vertices", "geodesic_disk_patch", "smooth_patch_boundary",
]
