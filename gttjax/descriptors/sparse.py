"""Descriptor matrices ``L_w`` (eq. 4) and ``N_w`` (eq. 8) as SciPy sparse matrices."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .rings import OneRings


def weight_matrix(topo: OneRings, weights) -> sp.csr_matrix:
    """The ``(n_interior, n_vertices)`` matrix with unit diagonal and ``-w_ij`` off it.

    Row ``r`` belongs to vertex ``topo.interior[r]``; boundary vertices have no row (they are
    Dirichlet data). Applied to ``V`` it gives the descriptor rows ``v_i - Σ_j w_ij v_j``.
    """
    n = topo.n_interior
    return weight_matrix_from_arrays(topo.interior, topo.numpy["neighbors"][:n], topo.numpy["mask"][:n],
                                     np.asarray(weights)[:n], topo.n_vertices)


def weight_matrix_from_arrays(centers, neighbors, mask, weights, n_columns: int) -> sp.csr_matrix:
    """:func:`weight_matrix` from raw (unpadded) ring arrays: row ``r`` is ``e_{centers[r]} - Σ_k w_rk e_{nbr[r,k]}``."""
    w = np.asarray(weights, dtype=np.float64)
    nbr, mask = np.asarray(neighbors), np.asarray(mask, dtype=bool)
    n = nbr.shape[0]
    rows = np.broadcast_to(np.arange(n)[:, None], nbr.shape)[mask]
    data = np.concatenate([np.ones(n), -w[mask]])
    row = np.concatenate([np.arange(n), rows])
    col = np.concatenate([np.asarray(centers), nbr[mask]])
    return sp.csr_matrix((data, (row, col)), shape=(n, n_columns))
