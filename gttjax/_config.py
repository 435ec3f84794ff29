"""float64 set-up.

gttjax needs float64: the MVE exactness check ``F(V_S) = V_S`` and the Jacobian checks
hold to round-off only in double precision, and the Gauss-Newton stopping rule (43) is
meaningless near float32 epsilon. JAX defaults to float32, so **importing gttjax turns on
``jax_enable_x64``** (JAX's global flag), and logs that it did. Set the environment variable
``GTTJAX_ENABLE_X64=0`` before importing to leave the flag alone; gttjax's entry points then
raise :class:`~gttjax.errors.PrecisionError` instead of computing in float32.
"""

from __future__ import annotations

import logging
import os

import jax

from .errors import PrecisionError

_log = logging.getLogger("gttjax")


def enable_x64_on_import() -> None:
    """Turn on ``jax_enable_x64`` unless ``GTTJAX_ENABLE_X64=0`` says not to."""
    if os.environ.get("GTTJAX_ENABLE_X64", "1") == "0":
        return
    if not jax.config.jax_enable_x64:
        jax.config.update("jax_enable_x64", True)
        _log.info("gttjax enabled jax_enable_x64 (set GTTJAX_ENABLE_X64=0 to opt out)")


def require_x64() -> None:
    """Raise :class:`PrecisionError` when JAX computes in float32."""
    if not jax.config.jax_enable_x64:
        raise PrecisionError(
            "gttjax needs float64 but jax_enable_x64 is off; unset GTTJAX_ENABLE_X64=0 or call "
            "jax.config.update('jax_enable_x64', True) before using gttjax"
        )
