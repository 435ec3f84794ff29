"""float64 check.

gttjax needs float64: the MVE exactness check ``F(V_S) = V_S`` and the Jacobian checks hold
to round-off only in double precision, and the Gauss-Newton stopping tests are meaningless
near float32 epsilon. Following the JAX ecosystem's convention (optimistix, lineax, diffrax),
**importing gttjax changes no global JAX setting**: every public entry point checks that
``jax_enable_x64`` is on and raises :class:`~gttjax.errors.PrecisionError`, naming the
one-line fix, when it is not. The command line (``gttjax ...``) turns float64 on itself.
"""

from __future__ import annotations

import functools

import jax

from .errors import PrecisionError

FIX = 'jax.config.update("jax_enable_x64", True)'


def require_x64(where: str = "gttjax") -> None:
    """Raise :class:`PrecisionError` when JAX computes in float32."""
    if not jax.config.jax_enable_x64:
        raise PrecisionError(
            f"{where} needs float64 but JAX is in float32 mode (jax_enable_x64 is off); run "
            f"{FIX} once, before creating any JAX array (or set JAX_ENABLE_X64=1 in the environment)"
        )


def needs_x64(fn):
    """Decorate a public entry point so that it calls :func:`require_x64` first.

    The check is a Python-level test of a config flag: under ``jax.jit`` it runs once, at
    trace time, and costs nothing afterwards.
    """
    name = f"gttjax {fn.__module__.removeprefix('gttjax.')}.{fn.__qualname__}"

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        require_x64(name)
        return fn(*args, **kwargs)

    return wrapper


def jitted_entry(*, static_argnames=()):
    """:func:`needs_x64` plus one module-level ``jax.jit``: an eager call (a notebook, a test)
    runs one compiled program per shape instead of dispatching every operation on its own.
    Inside a caller's ``jit`` it is inlined as usual. ``static_argnames`` are Python options
    (flags, names) that select the program."""

    def decorate(fn):
        return needs_x64(jax.jit(fn, static_argnames=static_argnames))  # jax.jit keeps the name and docs

    return decorate
