"""Host-side sparse factors as preconditioners of jitted solves: one mechanism, no shared slot.

A jitted Krylov loop applies ``M⁻¹ r`` through a host call (:mod:`gttjax.solvers.host_call`:
an XLA FFI target on CPU, so that JAX caches the compiled step on disk; ``jax.pure_callback``
elsewhere). The factor lives on the host (:class:`~gttjax.solvers.cholesky.SparseCholesky`),
and the compiled program must not close over it — that would compile once per problem.
Instead the program carries a **token**, an ``int64`` scalar naming the factor in a registry;
the host function looks the token up.
Concurrent solves (threads, or the members of a ``vmap``) hold different tokens, so they
never see each other's factors: two solves in two threads give the answers they give one
after the other (``tests/test_solvers.py``).

Two ways to get a token:

* :func:`registered` — a context manager around a solve whose factor is known on the host
  (the optimistix path);
* :func:`factor_token` — inside a jitted function whose matrix is traced data (the
  differentiable path, a preconditioner refresh): the factorisation itself runs in a host
  call and returns the token. Its ``build`` is a module-level function made a
  :func:`factor_builder` (a host call names its function, it does not close over it).

Under ``vmap`` every host call is made once for the whole batch (``vmap_method=
"broadcast_all"``): one host call per CG iteration serves all members, and members sharing a
factor are solved as one multi-right-hand-side solve.
"""

from __future__ import annotations

import itertools
import threading
from collections import OrderedDict
from contextlib import contextmanager
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from .._arrays import device_array
from ..errors import GTTError
from . import host_call

# Factors made by factor_token() stay until this many newer ones exist (least recently used
# first out); registered() factors are released when their block ends.
CAPACITY = 64

_lock = threading.Lock()
_factors: OrderedDict[int, tuple[Callable, int, bool]] = OrderedDict()
_ids = itertools.count(1)


def register(solve: Callable, n: int, *, pinned: bool = True) -> int:
    """Add ``solve`` (applies ``M⁻¹`` to an ``(n, k)`` block) and return its token."""
    with _lock:
        token = next(_ids)
        _factors[token] = (solve, int(n), pinned)
        unpinned = [t for t, (_, _, p) in _factors.items() if not p]
        for t in unpinned[: max(0, len(unpinned) - CAPACITY)]:
            del _factors[t]
    return token


def release(token: int) -> None:
    with _lock:
        _factors.pop(int(token), None)


def discard(token: int) -> None:
    """Release ``token`` unless it is pinned (a :func:`registered` factor) or unknown."""
    take(token)


def take(token: int) -> Callable | None:
    """Release ``token`` unless it is pinned or unknown (as :func:`discard`), and return its
    solve function (``None`` where nothing was released)."""
    with _lock:
        entry = _factors.get(int(token))
        if entry is None or entry[2]:
            return None
        del _factors[int(token)]
    return entry[0]


@contextmanager
def registered(solve: Callable, n: int):
    """``with registered(factor.solve, n) as token:`` — a JAX token for :func:`apply`."""
    token = register(solve, n)
    try:
        yield device_array(token, dtype=np.int64)
    finally:
        release(token)


def _lookup(token: int):
    with _lock:
        entry = _factors.get(int(token))
        if entry is not None:
            _factors.move_to_end(int(token))
    if entry is None:
        raise GTTError(f"preconditioner token {int(token)} is not registered (released, or evicted after "
                       f"{CAPACITY} newer factors)")
    return entry


@host_call.host_function("preconditioner_apply")
def _apply_host(token, r):
    token = np.asarray(token)
    r = np.asarray(r)
    out = r.copy()
    if token.ndim == 0:
        solve, n, _ = _lookup(token)
        out[:n] = solve(r[:n].reshape(n, -1)).reshape(r[:n].shape)
        return out
    # A batch (vmap): flatten its dimensions, then one solve per distinct factor.
    flat_t = token.reshape(-1)
    flat_r = r.reshape((flat_t.size,) + r.shape[token.ndim:])
    flat_o = out.reshape(flat_r.shape)
    for t in np.unique(flat_t):
        members = np.flatnonzero(flat_t == t)
        solve, n, _ = _lookup(t)
        block = flat_r[members, :n].reshape(members.size, n, -1)  # (members, n, k)
        k = block.shape[2]
        rhs = np.moveaxis(block, 0, 1).reshape(n, members.size * k)
        sol = np.asarray(solve(rhs)).reshape(n, members.size, k)
        flat_o[members, :n] = np.moveaxis(sol, 1, 0).reshape(flat_r[members, :n].shape)
    return flat_o.reshape(r.shape)


def apply(token, r):
    """``M⁻¹ r`` on the first ``n`` rows of ``r`` with the factor named by ``token`` (identity on
    the padding rows below). Jittable and vmappable."""
    return host_call.call(_apply_host, jax.ShapeDtypeStruct(r.shape, r.dtype), token, r)


def _token_of(built) -> int:
    return int(built) if isinstance(built, (int, np.integer)) else register(*built, pinned=False)


def factor_builder(name: str):
    """Decorator: make ``build`` (see :func:`factor_token`) a host function named ``name``.

    The host side takes the arguments' per-member ranks first: under ``vmap`` its arrays come
    with the batch's axes in front (the ranks array too, which so carries the batch's shape),
    and it factors once per member."""

    def decorate(build: Callable) -> Callable:
        def host(ranks, *arrays):
            batch = ranks.shape[:-1]
            ranks = ranks.reshape(-1, ranks.shape[-1])[0]
            if batch == ():
                return np.asarray(_token_of(build(*arrays)), dtype=np.int64)
            out = np.empty(batch, dtype=np.int64)
            for idx in np.ndindex(*batch):
                out[idx] = _token_of(build(*[a[idx] if a.ndim > s else a for a, s in zip(arrays, ranks)]))
            return out

        host.__name__ = host.__qualname__ = f"factor_{name}"
        build.factor_host = host_call.host_function(f"factor_{name}")(host)
        return build

    return decorate


def factor_token(build: Callable, *arrays):
    """Factor on the host from (traced) ``arrays`` and return the token of the factor.

    ``build(*numpy_arrays)`` (a :func:`factor_builder`) returns ``(solve, n)``, or an ``int``:
    an existing token, handed back as it is (the build declined to factor). Jittable and
    vmappable (one factor per batch member, in one host call).
    """
    host = getattr(build, "factor_host", None)
    if host is None:
        raise ValueError(f"{build!r} is not a factor_builder")
    ranks = jnp.asarray([np.ndim(a) for a in arrays], dtype=jnp.int64)
    return host_call.call(host, jax.ShapeDtypeStruct((), jnp.int64), ranks, *arrays)
