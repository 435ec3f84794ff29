"""Differentiation-safe arithmetic (the double-``where`` trick).

A plain ``jnp.linalg.norm`` has an infinite derivative at zero and a plain division a NaN
one at a zero denominator; either turns a single degenerate slot (a padding entry, a
collapsed face) into NaN gradients everywhere. These helpers evaluate the unsafe branch
only on safe inputs, so both the value and the gradient stay finite.
"""

from __future__ import annotations

import jax.numpy as jnp


def safe_norm(x, axis=-1, keepdims=False):
    """Euclidean norm whose value and gradient are 0 at ``x = 0``."""
    sq = jnp.sum(x * x, axis=axis, keepdims=keepdims)
    positive = sq > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, sq, 1.0)), 0.0)


def safe_divide(num, den):
    """``num / den`` where ``den != 0``, else 0 (with zero gradient)."""
    nonzero = den != 0
    return jnp.where(nonzero, num / jnp.where(nonzero, den, 1.0), 0.0)


def normalize(x, axis=-1):
    """``x / ||x||`` along ``axis``; the zero vector maps to zero."""
    return safe_divide(x, safe_norm(x, axis=axis, keepdims=True))
