"""Host data to JAX arrays without a compiled program per shape."""

from __future__ import annotations

import jax
import numpy as np


def device_array(x, dtype=None) -> jax.Array:
    """``x`` (host data: NumPy arrays, scalars) as a JAX array on the default device.

    ``jnp.asarray`` of a NumPy array lifts it through a primitive that, outside a trace, JAX
    (0.10) runs as a compiled identity program, one compilation per new shape and dtype
    (tens of milliseconds each: a fresh process that converts a dozen shapes pays for a dozen
    programs). ``jax.device_put`` copies the buffer without one. Use this for concrete host
    data only; inside a trace, ``jnp.asarray`` is the right call."""
    return jax.device_put(np.asarray(x, dtype=dtype))
