"""The block-sparse Jacobian of a Dirichlet MVE problem as a matrix-free operator.

Unknowns ``x`` are the first ``rows`` local vertices (see
:class:`gttjax.geometry.DirichletLayout`); neighbours with local id ``>= rows`` are fixed,
so their blocks drop out of ``J``. ``J = I + B`` where ``B`` holds the ring blocks.
Both products are gathers: ``J v`` reads each row's neighbours; ``Jᵀ u`` reads, for each
unknown ``j``, the block ``(i, rev[j, s])`` of every neighbour row ``i = nbr[j, s]``.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp
from jaxtyping import Array, Bool, Float, Int


class BlockSparseJacobian(eqx.Module):
    """``J = I + B`` with ``B[r, k] = ∂r_r/∂x_{nbr[r, k]}`` (zero for fixed neighbours)."""

    blocks: Float[Array, "rows D 3 3"]
    neighbors: Int[Array, "rows D"]
    reverse_slot: Int[Array, "rows D"]
    unknown_mask: Bool[Array, "rows D"]

    @classmethod
    def from_blocks(cls, blocks, rings, reverse_slot, row_mask):
        rows = blocks.shape[0]
        unknown = rings.mask & (rings.neighbors < rows) & row_mask[:, None]
        blocks = jnp.where(unknown[..., None, None], blocks, 0.0)
        nbr = jnp.where(unknown, rings.neighbors, 0)
        return cls(blocks, nbr, jnp.asarray(reverse_slot), unknown)

    def mv(self, v: Float[Array, "rows 3"]) -> Float[Array, "rows 3"]:
        """``J v``."""
        return v + jnp.einsum("rdij,rdj->ri", self.blocks, v[self.neighbors])

    def transpose_blocks(self) -> Float[Array, "rows D 3 3"]:
        """``Bᵀ`` in the same ring layout: entry ``[j, s] = B[nbr[j, s], rev[j, s]]ᵀ``."""
        t = self.blocks[self.neighbors, self.reverse_slot]
        return jnp.where(self.unknown_mask[..., None, None], jnp.swapaxes(t, -1, -2), 0.0)

    def rmv(self, u: Float[Array, "rows 3"], transposed=None) -> Float[Array, "rows 3"]:
        """``Jᵀ u`` (pass ``transposed = self.transpose_blocks()`` to reuse it)."""
        t = self.transpose_blocks() if transposed is None else transposed
        return u + jnp.einsum("rdij,rdj->ri", t, u[self.neighbors])

    def to_scipy(self, n_unknown: int) -> sp.csr_matrix:
        """Assemble the ``3n x 3n`` matrix (coordinate-major: x-block, y-block, z-block rows)."""
        blocks = np.asarray(self.blocks)[:n_unknown]
        nbr = np.asarray(self.neighbors)[:n_unknown]
        keep = np.asarray(self.unknown_mask)[:n_unknown]
        r = np.broadcast_to(np.arange(n_unknown)[:, None], nbr.shape)[keep]
        c = nbr[keep]
        vals = blocks[keep]  # (nnzb, 3, 3)
        rows, cols, data = [], [], []
        for a in range(3):
            for bb in range(3):
                rows.append(a * n_unknown + r)
                cols.append(bb * n_unknown + c)
                data.append(vals[:, a, bb])
        eye = sp.identity(3 * n_unknown, format="csr")
        B = sp.csr_matrix(
            (np.concatenate(data), (np.concatenate(rows), np.concatenate(cols))),
            shape=(3 * n_unknown, 3 * n_unknown),
        )
        return (eye + B).tocsr()


class FaceJacobian(eqx.Module):
    """The Jacobian of one scalar residual per face, each a function of its three corners.

    ``grads[f, c] = ∂q_f/∂v_{faces[f, c]}``; corners with local id ``>= rows`` are fixed and
    drop out, as in :class:`BlockSparseJacobian`. Used for the fold barrier of
    :mod:`gttjax.solvers.mve_system`, whose rows are zero on every face far from folding.
    """

    grads: Float[Array, "nf 3 3"]
    faces: Int[Array, "nf 3"]

    def _unknown(self, rows):
        return (self.faces < rows)[..., None]

    def mv(self, v: Float[Array, "rows 3"]) -> Float[Array, " nf"]:
        """``J_q v``."""
        rows = v.shape[0]
        vals = v[jnp.minimum(self.faces, rows - 1)]
        return jnp.sum(jnp.where(self._unknown(rows), self.grads * vals, 0.0), axis=(1, 2))

    def rmv(self, u: Float[Array, " nf"], rows: int) -> Float[Array, "rows 3"]:
        """``J_qᵀ u`` on the ``rows`` unknowns."""
        contrib = jnp.where(self._unknown(rows), u[:, None, None] * self.grads, 0.0)
        return jnp.zeros((rows, 3), self.grads.dtype).at[jnp.minimum(self.faces, rows - 1)].add(contrib)

    def to_scipy(self, n_unknown: int) -> sp.csr_matrix:
        """``(nf, 3n)`` in the coordinate-major layout of :meth:`BlockSparseJacobian.to_scipy`
        (rows of inactive faces are empty)."""
        grads, faces = np.asarray(self.grads), np.asarray(self.faces)
        keep = (faces < n_unknown)[..., None] & (grads != 0)
        f, c, a = np.nonzero(keep)
        cols = a * n_unknown + faces[f, c]
        return sp.csr_matrix((grads[f, c, a], (f, cols)), shape=(faces.shape[0], 3 * n_unknown))
