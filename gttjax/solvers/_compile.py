"""Ahead-of-time compilation with a cache we can count and time.

``jax.jit`` caches too, but it does not say when it compiles or for how long. Solvers call
:func:`compiled` with module-level jitted functions; a cache miss lowers and compiles once
per (function, static arguments, argument shapes and dtypes), adds the seconds to
:data:`COMPILE_STATS`, and later calls reuse the executable — so a second solve of the same
size bucket provably does not recompile.
"""

from __future__ import annotations

import time

import jax

COMPILE_STATS = {"count": 0, "seconds": 0.0}
_CACHE: dict = {}


def _signature(args):
    leaves, tree = jax.tree.flatten(args)
    return tree, tuple((getattr(x, "shape", ()), str(getattr(x, "dtype", type(x)))) for x in leaves)


def compiled(fn, *args, **static):
    """The compiled executable of ``fn(*args, **static)`` (``static`` are static arguments)."""
    key = (fn, tuple(sorted(static.items())), _signature(args))
    exe = _CACHE.get(key)
    if exe is None:
        start = time.perf_counter()
        exe = fn.lower(*args, **static).compile()
        COMPILE_STATS["count"] += 1
        COMPILE_STATS["seconds"] += time.perf_counter() - start
        _CACHE[key] = exe
    return exe


def call(fn, *args, **static):
    """Run ``fn(*args, **static)`` through :func:`compiled`."""
    return compiled(fn, *args, **static)(*args)


class CompileTimer:
    """Context manager: seconds spent compiling inside the ``with`` block."""

    def __enter__(self):
        self._start = COMPILE_STATS["seconds"]
        self.seconds = 0.0
        return self

    def so_far(self) -> float:
        """Compile seconds since the block was entered (usable inside it)."""
        return COMPILE_STATS["seconds"] - self._start

    def __exit__(self, *exc):
        self.seconds = self.so_far()
        return False
