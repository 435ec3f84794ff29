"""Index layout of a Dirichlet problem: unknown vertices first, fixed vertices after.

The solvers work on ``x`` — the unknown vertices, padded to a row bucket — and a separate
array of fixed (Dirichlet) positions. Building the rings in that local index space once
means every residual evaluation is ``V = concatenate([x, fixed])`` instead of a scatter.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ..descriptors.rings import OneRings
from .._args import index_array
from ..errors import PatchError
from .topology import build_one_rings, column_colouring, fixed_bucket, size_bucket


@dataclass(frozen=True, eq=False)
class DirichletLayout:
    """Local index space of a mesh with fixed vertices.

    Local id ``r < n_unknown`` is mesh vertex ``unknown_ids[r]``; local id ``n_rows + k`` is
    mesh vertex ``fixed_ids[k]``. Ids in between (row padding) and after
    ``n_rows + n_fixed`` (fixed padding) are referenced by no face.
    """

    n_vertices: int
    unknown_ids: np.ndarray
    fixed_ids: np.ndarray
    n_rows: int
    n_fixed_bucket: int
    topology: OneRings
    reverse_slot: np.ndarray
    to_local: np.ndarray  # local id of every mesh vertex

    @property
    def face_bucket(self) -> int:
        """Rows of a padded face array: ``2 n_rows + n_fixed_bucket``, which holds the faces of
        any disk laid out like this (``2 n_unknown + n_fixed - 2`` of them), so that the
        face count adds no size bucket of its own (each compiles the Gauss-Newton step anew)."""
        return 2 * self.n_rows + self.n_fixed_bucket

    @property
    def n_unknown(self) -> int:
        return int(self.unknown_ids.size)

    @cached_property
    def column_colours(self) -> np.ndarray:
        """:func:`~gttjax.geometry.topology.column_colouring` of the unknowns (computed once)."""
        r = self.topology.rings
        return column_colouring(r.neighbors, r.mask, r.row_mask)

    def pad_unknowns(self, X) -> np.ndarray:
        """``(n_unknown, 3)`` → ``(n_rows, 3)`` with zero padding rows."""
        out = np.zeros((self.n_rows, 3))
        out[: self.n_unknown] = X
        return out

    def pad_fixed(self, X) -> np.ndarray:
        """``(n_fixed, 3)`` → ``(n_fixed_bucket, 3)`` with zero padding rows."""
        out = np.zeros((self.n_fixed_bucket, 3))
        out[: self.fixed_ids.size] = X
        return out

    def assemble(self, x_unknown, fixed_positions) -> np.ndarray:
        """Full ``(n_vertices, 3)`` array in mesh order from unknown and fixed positions."""
        V = np.zeros((self.n_vertices, 3))
        V[self.unknown_ids] = np.asarray(x_unknown)[: self.n_unknown]
        V[self.fixed_ids] = fixed_positions
        return V


def pad_to_bucket(values, minimum: int = 16, bucket: int | None = None):
    """Zero-pad the leading axis of ``values`` to a size bucket (or to ``bucket`` rows where that
    holds them all); returns ``(padded, mask)``."""
    values = np.asarray(values)
    if bucket is None or bucket < values.shape[0]:
        bucket = size_bucket(max(values.shape[0], 1), minimum=minimum)
    out = np.zeros((bucket,) + values.shape[1:], dtype=values.dtype)
    out[: values.shape[0]] = values
    return out, np.arange(bucket) < values.shape[0]


def dirichlet_layout(F, n_vertices: int, fixed_ids) -> DirichletLayout:
    """Lay out a mesh for a Dirichlet problem (every non-fixed vertex is an unknown).

    Raises
    ------
    PatchError
        No fixed vertex, no unknown vertex, a fixed id out of range or repeated, or an
        unknown vertex on the mesh boundary (it would have no residual).
    """
    F = np.asarray(F, dtype=np.int64)
    fixed = index_array("fixed_ids", fixed_ids, n_vertices, what="vertex ids", error=PatchError)
    if fixed.size == 0:
        raise PatchError("a Dirichlet problem needs at least one fixed vertex")
    if np.unique(fixed).size != fixed.size:
        raise PatchError("fixed vertex ids repeat")
    is_fixed = np.zeros(n_vertices, dtype=bool)
    is_fixed[fixed] = True
    unknown = np.flatnonzero(~is_fixed)
    if unknown.size == 0:
        raise PatchError("every vertex is fixed: nothing to solve for")
    n_rows = size_bucket(unknown.size)
    n_fixed_bucket = fixed_bucket(fixed.size)
    to_local = np.empty(n_vertices, dtype=np.int64)
    to_local[unknown] = np.arange(unknown.size)
    to_local[fixed] = n_rows + np.arange(fixed.size)
    topo = build_one_rings(
        to_local[F],
        n_rows + n_fixed_bucket,
        centers=np.arange(unknown.size),
        vertex_bucket=n_rows + n_fixed_bucket,
    )
    return DirichletLayout(
        n_vertices=n_vertices,
        unknown_ids=unknown,
        fixed_ids=fixed,
        n_rows=n_rows,
        n_fixed_bucket=n_fixed_bucket,
        topology=topo,
        reverse_slot=_reverse_slots(topo, unknown.size),
        to_local=to_local,
    )


def _reverse_slots(topo: OneRings, n_unknown: int) -> np.ndarray:
    """``rev[j, s]``: the slot of ``j`` in the ring of its neighbour ``i = nbr[j, s]``.

    Lets ``Jᵀ u`` be a gather (block ``(i, rev[j, s])`` of row ``i``) instead of a scatter.
    Entries whose neighbour is fixed or padding are 0 (masked by the caller).
    """
    nbr = topo.numpy["neighbors"]
    rows, D = nbr.shape
    key_row = np.broadcast_to(np.arange(rows)[:, None], nbr.shape)
    valid = topo.numpy["mask"] & (key_row < n_unknown)  # real slots of real rows
    mask = valid & (nbr < n_unknown)  # ... whose neighbour is an unknown too
    # Directed half-edge (row i -> neighbour j) sits at slot k: look up (i=j', j=row).
    keys = key_row[valid].astype(np.int64) * topo.vertex_bucket + nbr[valid]
    slots = np.broadcast_to(np.arange(D)[None, :], nbr.shape)[valid]
    order = np.argsort(keys)
    keys, slots = keys[order], slots[order]
    want = nbr.astype(np.int64) * topo.vertex_bucket + key_row
    pos = np.minimum(np.searchsorted(keys, want), keys.size - 1)
    found = keys[pos] == want
    if np.any(mask & ~found):
        raise PatchError("one-ring adjacency is not symmetric; the mesh is not manifold")
    return np.where(mask, slots[pos], 0)
