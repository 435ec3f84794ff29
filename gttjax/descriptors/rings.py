"""Padded one-ring arrays: the contract between the preprocessing tier and the JAX tier.

:class:`Rings` is an equinox pytree of integer and boolean arrays only, so it is passed to
jitted functions as an *argument* (its leaves are traced, never baked in as constants), and
two meshes whose sizes fall in the same bucket share one compiled function.

Conventions (fixed here, relied on everywhere):

* Row ``r`` describes the one-ring of vertex ``centers[r]``; only vertices with a closed
  one-ring (interior vertices) get a row. Boundary vertices appear only as neighbours.
* ``neighbors[r, k]`` for ``k < valence`` lists the ring in cyclic **counter-clockwise**
  order seen from the side the faces' normals point to (face ``(i, a, b)`` puts ``b`` right
  after ``a`` in the ring of ``i``).
* ``next[r, k]`` / ``prev[r, k]`` are the vertex ids of the cyclic successor / predecessor
  of ``neighbors[r, k]``; ``next_slot[r, k]`` is the slot of that successor (for kernels
  that see one ring as a local ``(D, 3)`` array: successors are ``ring[next_slot]``).
* Padding slots (``mask`` false) repeat the first neighbour in all three arrays, so every
  gathered coordinate is a real, finite vertex; their contributions are zeroed by ``mask``.
* Padding rows (``row_mask`` false) are copies of row 0, again so that nothing computed on
  them is NaN; outputs on them are meaningless and sliced away.
* Vertex arrays ``V`` handed to the JAX tier are padded to ``OneRings.vertex_bucket`` rows.
"""

from __future__ import annotations

from dataclasses import dataclass

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int


class Rings(eqx.Module):
    """Padded one-ring index arrays (a pytree of arrays; see the module docstring)."""

    centers: Int[Array, " rows"]
    neighbors: Int[Array, "rows D"]
    next: Int[Array, "rows D"]
    prev: Int[Array, "rows D"]
    next_slot: Int[Array, "rows D"]
    mask: Bool[Array, "rows D"]
    row_mask: Bool[Array, " rows"]


def gather_ring(V: Float[Array, "nv 3"], rings: Rings):
    """Return ``(v_center, v_nbr, v_next, v_prev)`` of shapes ``(rows, 3)`` and ``(rows, D, 3)``."""
    return V[rings.centers], V[rings.neighbors], V[rings.next], V[rings.prev]


@dataclass(frozen=True, eq=False)
class OneRings:
    """One-ring topology of a triangle mesh, built once in NumPy.

    Attributes
    ----------
    n_vertices : int
        Number of mesh vertices.
    interior : (n_interior,) int64
        Vertex ids that have a row (closed one-ring), in row order.
    valence : (n_interior,) int64
        Number of neighbours of each interior vertex.
    boundary_loops : tuple of (k,) int64 arrays
        Ordered boundary loops (empty for a closed mesh), oriented as the faces imply.
    vertex_bucket : int
        Row count that vertex arrays are padded to before entering the JAX tier.
    rings : Rings
        The padded index arrays (device arrays).
    numpy : dict
        The same index arrays as NumPy arrays, for the preprocessing tier.
    """

    n_vertices: int
    interior: np.ndarray
    valence: np.ndarray
    boundary_loops: tuple
    vertex_bucket: int
    rings: Rings
    numpy: dict

    @property
    def n_interior(self) -> int:
        return int(self.interior.shape[0])

    @property
    def max_valence(self) -> int:
        """The padded ring width ``D`` (a bucket, at least the true maximum valence)."""
        return int(self.numpy["neighbors"].shape[1])

    @property
    def boundary(self) -> np.ndarray:
        """All boundary vertex ids (concatenated loops)."""
        if not self.boundary_loops:
            return np.zeros(0, dtype=np.int64)
        return np.concatenate(self.boundary_loops)

    def pad_vertices(self, V) -> Float[Array, "bucket 3"]:
        """Pad an ``(n_vertices, 3)`` array with zero rows to ``vertex_bucket`` rows."""
        V = jnp.asarray(V)
        if V.ndim != 2 or V.shape[0] != self.n_vertices or V.shape[1] != 3:
            raise ValueError(
                f"expected vertices of shape ({self.n_vertices}, 3), got {tuple(V.shape)}"
            )
        return jnp.zeros((self.vertex_bucket, 3), V.dtype).at[: self.n_vertices].set(V)

    def unpad_rows(self, x):
        """Keep the rows of real interior vertices of a per-row output."""
        return x[: self.n_interior]
