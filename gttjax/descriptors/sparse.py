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
    w = topo.unpad_rows(np.asarray(weights, dtype=np.float64))
    nbr = topo.unpad_rows(topo.numpy["neighbors"])
    mask = topo.unpad_rows(topo.numpy["mask"])
    rows = np.broadcast_to(np.arange(topo.n_interior)[:, None], nbr.shape)[mask]
    n = topo.n_interior
    data = np.concatenate([np.ones(n), -w[mask]])
    row = np.concatenate([np.arange(n), rows])
    col = np.concatenate([topo.interior, nbr[mask]])
    return sp.csr_matrix((data, (row, col)), shape=(n, topo.n_vertices))
