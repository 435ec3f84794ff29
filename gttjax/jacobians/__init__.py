"""JAX tier: MVE Jacobians (autodiff and Prop. 6.1) and block-sparse operators."""

from .blocks import (
    ASSEMBLIES,
    JACOBIANS,
    autodiff_blocks,
    block_diagonal,
    full_analytic_blocks,
    jacobian_blocks,
    prop61_blocks,
)
from .operator import BlockSparseJacobian

__all__ = [
    "JACOBIANS", "ASSEMBLIES", "full_analytic_blocks", "autodiff_blocks", "block_diagonal", "jacobian_blocks", "prop61_blocks",
    "BlockSparseJacobian",
]
