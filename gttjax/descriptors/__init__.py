"""JAX tier: the LAP, NCC and MVE descriptors as pure, jittable functions of padded arrays."""

from .checks import check_mve_encoding, check_ring_normals, check_weights
from .laplacian import (
    cotangent_row_sums,
    cotangent_weights,
    laplacian_coordinates,
    laplacian_weights,
    uniform_weights,
)
from .mean_value import mean_value_weights, project_on_plane, ring_difference, weighted_ring_sum
from .mve import (
    bent_mve_heights,
    edge_normal_cosines,
    mve_coordinates,
    mve_encoding,
    mve_normals,
    mve_reconstruction,
    mve_residual,
    ring_centroids,
    ring_normal,
    ring_reconstruction,
)
from .ncc import ncc_coordinates, ncc_weights, vertex_normals
from .rings import OneRings, Rings, gather_ring
from .sparse import weight_matrix, weight_matrix_from_arrays

__all__ = [
    "OneRings", "Rings", "gather_ring",
    "cotangent_weights", "cotangent_row_sums", "uniform_weights", "laplacian_weights", "laplacian_coordinates",
    "vertex_normals", "ncc_weights", "ncc_coordinates",
    "mean_value_weights", "project_on_plane", "ring_difference", "weighted_ring_sum",
    "ring_centroids", "ring_normal", "ring_reconstruction", "mve_normals", "edge_normal_cosines", "mve_encoding", "bent_mve_heights", "mve_coordinates",
    "mve_reconstruction", "mve_residual",
    "check_mve_encoding", "check_ring_normals", "check_weights",
    "weight_matrix", "weight_matrix_from_arrays",
]
