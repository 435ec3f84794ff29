"""Sparse symmetric positive definite factorisations behind one interface, two backends.

gttjax factors one SPD matrix per problem (the Gauss-Newton preconditioner
``(I - W)ᵀ(I - W) + 2λ SᵀS``, the normal matrices of LAP and NCC) and then solves many
right-hand sides with it. Which library factors it is a choice of licence and speed:

=========== ============================================ ====================== ==========
backend     library                                      licence                when
=========== ============================================ ====================== ==========
``superlu`` SuperLU through ``scipy.sparse.linalg.splu`` BSD-3 (ships in SciPy)  default
``cholmod`` CHOLMOD, supernodal, from ``cvxopt``          GPL-3 (and CHOLMOD's    when
            (``pip install "gttjax[cholmod]"``)          Supernodal: GPL-2+)    installed
=========== ============================================ ====================== ==========

``backend="auto"`` (the default everywhere) takes ``cholmod`` when cvxopt is importable and
``superlu`` otherwise; the environment variable ``GTTJAX_FACTORIZATION`` (``superlu`` or
``cholmod``) overrides it. gttjax itself depends only on permissively licensed packages;
installing the GPL extra is the user's choice. On 2 cores at 300² the CHOLMOD factor is 4-6x
faster (0.51 s against 3.01 s in the latest run of ``benchmarks/factorization.py``, 3.8-4.7x in
two earlier ones) and its solves are as fast as SuperLU's; that script also measures qdldl
(Apache-2.0; slower than SuperLU here), cholespy and sparsax (BSD-3 wrappers whose wheels bundle
CHOLMOD, GPL Supernodal module included) and pypardiso (Intel MKL, proprietary licence).

SuperLU orders a matrix of 3-vectors coupled vertex to vertex (``block=3``: the Gauss-Newton
matrix of MVE) by METIS's nested dissection of the vertex graph (``pymetis``, MIT; METIS itself
is Apache-2.0), a scalar matrix of ``ND_MIN_SCALAR_ROWS`` rows or more (the flat-texture
matrix of a texture from about 245² on) by METIS's order of its own graph, and smaller ones by
its own minimum degree; CHOLMOD is given the same order for the matrices of 3-vectors (it keeps
its own AMD order where that would fill less) and orders every scalar matrix itself. A
preconditioner refresh after a solve's first reuses the analysis of the factor it replaces
(:meth:`SparseCholesky.refactored`). ``benchmarks/factorization.py`` on the
Gauss-Newton matrix of the quarter-cylinder gravel (2 cores, latest run): SuperLU in double
3.26 s in METIS's order against 5.75 s in its own at 150², 8.21 s against 13.9 s at 200²;
CHOLMOD 1.18 s against 1.33 s in its own AMD order at 150² (2.38 s against 2.64 s at 200²), and
refactored 0.51 s against 0.90 s (1.11 s against 2.06 s). On the scalar flat-texture matrix
``benchmarks/ordering.py`` times both orders, METIS's call included: between 25k and 52k rows
(160²-230²) neither was ahead in every run, SuperLU's own order was the faster below, and
METIS's from 66k rows (260²) on in every run (its section of ``benchmarks/RESULTS.md``);
CHOLMOD's AMD order was the faster at every size there once METIS's call is counted.

A factor that only preconditions an iterative solve need not be exact: ``precision="single"``
factors in float32 with SuperLU (half the memory) and solves in float32, returning float64.
Its speed depends on the matrix and has varied from run to run of
``benchmarks/factorization.py``: an earlier run factored those Gauss-Newton matrices slower in
single than in double (4.44 s against 3.23 s at 150²) and the flat-texture matrix of a 300²
texture 4x slower (10.4 s against 2.53 s), the latest faster (2.39 s against 3.26 s; 1.46 s
against 3.01 s); the whole rough solves with their refresh in single were the faster in both
(latest: 6.74 s against 7.49 s at 150², 9.83 s against 13.6 s at 200²; see
``gauss_newton.REFRESH_PRECISION``). It is checked on a probe — ``z`` from a fixed
seed, ``x = A⁻¹(A z)`` — and factored again in double precision when ``||x - z|| / ||z||``
exceeds :data:`SINGLE_PROBE_TOL` (a preconditioner that far from ``A⁻¹`` would cost more CG
iterations than it saves) or when the float32 elimination fails. ``precision`` says which was
kept. CHOLMOD (cvxopt) factors in double only.
"""

from __future__ import annotations

import atexit
import os
import queue
import threading
import weakref

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import FactorizationError, GTTError

BACKENDS = ("superlu", "cholmod")
ENV = "GTTJAX_FACTORIZATION"
PRECISIONS = ("double", "single")
# A single-precision factor is kept when it inverts a probe to this relative error (CG then
# needs 2 iterations to 1e-8 where the double factor needs 1: benchmarks/factorization.py).
SINGLE_PROBE_TOL = 0.05


# SciPy keeps SuperLU's allocations in a per-thread register: a factor made in one thread and
# freed in another never returns its memory (scipy/scipy#15921, open in SciPy 1.17.1). The
# preconditioner refreshes factor inside XLA's callback threads and the last reference goes
# wherever it goes: a rough solve that refreshed at every step grew by ~40 MB per refresh, to
# 12 GB on one 64² transfer. Every SuperLU factor is therefore made on one long-lived thread
# and handed back to it to be freed (:class:`_OwnedSuperLU`); its solves may run anywhere.
# Factorisations from concurrent solves queue for that thread (they are serialised).
_SUPERLU_TASKS: queue.SimpleQueue = queue.SimpleQueue()
_SUPERLU_START = threading.Lock()
_SUPERLU_THREAD: list = []
_LIVE_SUPERLU: weakref.WeakSet = weakref.WeakSet()  # every _OwnedSuperLU not yet released


def _superlu_worker():
    while True:
        task = _SUPERLU_TASKS.get()
        task()
        del task  # (a release's last reference goes here, on this thread)


def _on_superlu_thread(fn):
    """``fn()`` run on the SuperLU thread (started on first use); its result, or its error
    re-raised here."""
    with _SUPERLU_START:
        if not _SUPERLU_THREAD:
            thread = threading.Thread(target=_superlu_worker, name="gttjax-superlu", daemon=True)
            thread.start()
            _SUPERLU_THREAD.append(thread)
    done, out = threading.Event(), {}

    def task():
        try:
            out["value"] = fn()
        except BaseException as exc:  # handed to the caller, raised there
            out["error"] = exc
        finally:
            done.set()

    _SUPERLU_TASKS.put(task)
    done.wait()
    if "error" in out:
        raise out.pop("error")
    return out.pop("value")


class _OwnedSuperLU:
    """A SciPy ``SuperLU`` factor made on the SuperLU thread, and freed there."""

    __slots__ = ("_lu", "__weakref__")

    def __init__(self, lu):
        self._lu = lu
        _LIVE_SUPERLU.add(self)

    def solve(self, B):
        return self._lu.solve(B)

    def __del__(self, _tasks=_SUPERLU_TASKS):
        # SimpleQueue.put takes no lock that this thread could already hold, so this is safe
        # wherever the collector runs it (the Python docs say so for __del__ methods). The
        # queue is bound as a default: at interpreter exit the module's globals may be None.
        if self._lu is None:  # released at exit (_release_at_exit)
            return
        box = [self._lu]  # the only reference left once the slot is cleared
        self._lu = None
        _tasks.put(box.clear)


def _release_at_exit():
    """Free every live SuperLU factor on the SuperLU thread before the interpreter shuts down.

    Left to the interpreter's teardown, a factor was freed on the main thread (the SuperLU
    thread is a daemon, stopped by then), which SciPy's per-thread allocation register does
    not survive: a script that had factored with SuperLU exited with status 120 after
    "TypeError: an integer is required" on flushing stdout."""
    if not _SUPERLU_THREAD:
        return
    held = []
    for owned in list(_LIVE_SUPERLU):
        held.append(owned._lu)
        owned._lu = None
    _on_superlu_thread(held.clear)


atexit.register(_release_at_exit)


def _owned_splu(A, **options) -> _OwnedSuperLU:
    """``scipy.sparse.linalg.splu(A, **options)`` made on the SuperLU thread."""
    return _on_superlu_thread(lambda: _OwnedSuperLU(spla.splu(A, **options)))


def available_backends() -> tuple[str, ...]:
    """The backends importable here."""
    out = []
    for name in BACKENDS:
        try:
            _import(name)
        except ImportError:
            continue
        out.append(name)
    return tuple(out)


def _import(name):
    if name == "cholmod":
        from cvxopt import cholmod

        return cholmod
    return spla


def resolve_backend(backend: str | None = "auto") -> str:
    """The backend ``"auto"`` (or ``None``) stands for, or ``backend`` itself, checked."""
    if backend is None or backend == "auto":
        backend = os.environ.get(ENV, "auto") or "auto"
        if backend == "auto":
            return "cholmod" if "cholmod" in available_backends() else "superlu"
    if backend not in BACKENDS:
        raise ValueError(f"factorisation backend must be 'auto' or one of {BACKENDS}, got {backend!r}")
    try:
        _import(backend)
    except ImportError as exc:
        raise GTTError(f"factorisation backend {backend!r} is not installed: pip install "
                       f"\"gttjax[{backend}]\" ({exc})") from exc
    return backend


# Below this many rows SuperLU's own ordering is as good and METIS's call costs more than it saves:
# for matrices of 3-vectors (block 3), and for scalar ones (benchmarks/ordering.py).
ND_MIN_ROWS = 2000
ND_MIN_SCALAR_ROWS = 60000


def nested_dissection(A: sp.spmatrix, block: int = 1) -> np.ndarray | None:
    """A fill-reducing order (new position -> old row) of a symmetric matrix ``A`` whose rows
    are ``block`` coordinates of ``n = rows / block`` vertices, coordinate-major (all first
    coordinates, then all second ...), coupled vertex to vertex: METIS's nested dissection of
    the vertex graph (``block²`` times smaller than ``A``'s), each vertex's coordinates kept
    together (``block=1``: a scalar matrix, the graph of its own off-diagonal entries). ``None``
    for a small ``A`` (under ``ND_MIN_ROWS`` rows, ``ND_MIN_SCALAR_ROWS`` for a scalar one: see
    the module), or without pymetis.
    """
    N = A.shape[0]
    if block < 1 or N < (ND_MIN_ROWS if block > 1 else ND_MIN_SCALAR_ROWS) or N % block:
        return None
    try:
        import pymetis
    except ImportError:
        return None
    n = N // block
    C = sp.coo_matrix(A)
    r, c = C.row % n, C.col % n
    off = r != c
    G = sp.csr_matrix((np.ones(int(off.sum()), dtype=np.int8), (r[off], c[off])), shape=(n, n))
    G = (G + G.T).tocsr()
    G.sort_indices()
    if G.nnz == 0:
        return None
    order = np.asarray(pymetis.nested_dissection(pymetis.CSRAdjacency(G.indptr, G.indices))[0], dtype=np.int64)
    return (order[:, None] + n * np.arange(block)[None, :]).ravel()


def fill_order(backend: str, A: sp.spmatrix, block: int = 1) -> np.ndarray | None:
    """The fill-reducing order ``backend`` is given for ``A`` (``None``: its own): METIS's
    (:func:`nested_dissection`) for SuperLU, and for CHOLMOD only on a matrix of 3-vectors
    (``block > 1``; it orders a scalar matrix faster itself, see the module)."""
    if backend == "cholmod" and block < 2:
        return None
    return nested_dissection(A, block)


def _canonical_csc(A) -> sp.csc_matrix:
    """``A`` as a float64 CSC matrix with sorted indices and no duplicates (its pattern then
    names the matrix's structure, for :meth:`SparseCholesky.refactored`)."""
    A = sp.csc_matrix(A, dtype=np.float64)
    if not A.has_canonical_format:
        A = A.copy()  # (sum_duplicates works in place, and the arrays may be the caller's)
        A.sum_duplicates()
    return A


class SparseCholesky:
    """A factorisation of a symmetric positive definite SciPy matrix; ``solve`` applies ``A⁻¹``.

    Parameters
    ----------
    A : (n, n) sparse, symmetric positive definite
    backend : {"auto", "superlu", "cholmod"}
        See the module's table. ``"auto"`` honours ``GTTJAX_FACTORIZATION``.
    precision : {"double", "single"}
        ``"single"``: a preconditioner's factor, float32 where the backend has it (SuperLU) and
        the probe accepts it (see the module). The attribute ``precision`` is the one used.
    block : int
        ``A`` holds ``block`` coordinates per vertex, coordinate-major: SuperLU then factors in
        :func:`nested_dissection`'s order. Only the ordering uses it.
    """

    def __init__(self, A: sp.spmatrix, backend: str | None = "auto", precision: str = "double", block: int = 1,
                 *, _analysis: dict | None = None):
        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
        A = _canonical_csc(A)
        if A.shape[0] != A.shape[1]:
            raise ValueError(f"Cholesky needs a square matrix, got {A.shape}")
        if not np.isfinite(A.data).all():
            raise GTTError("sparse factorisation: the matrix has non-finite entries")
        self.n = A.shape[0]
        self.backend = resolve_backend(backend)
        self.precision = "double"
        self.probe_error = None  # a kept single-precision factor's probe error
        self.reused = _analysis is not None  # whether an earlier factor's analysis was reused
        self._pattern = (A.indptr, A.indices)
        self._perm = None
        self._symbolic = None  # CHOLMOD: the cvxopt matrix and its lower-triangle mask
        # (A reused analysis carries its order: SuperLU's permutation, CHOLMOD's symbolic factor.)
        order = None if _analysis is not None else fill_order(self.backend, A, block)
        if self.backend == "superlu":
            # SuperLU factors the matrix permuted to the order; CHOLMOD takes it as an argument
            # (and keeps its own AMD order where that fills less).
            self._perm = _analysis["perm"] if _analysis is not None else order
            if self._perm is not None:
                A = A[self._perm][:, self._perm].tocsc()
        if precision == "single" and self.backend == "superlu" and self._factor_superlu_single(A):
            return
        if self.backend == "cholmod":
            self._factor_cholmod(A, _analysis, order)
        else:
            self._factor_superlu(A)

    def refactored(self, A: sp.spmatrix, precision: str = "double", block: int = 1) -> "SparseCholesky":
        """A factor of ``A`` on this one's backend, reusing its analysis where ``A`` has its
        sparsity pattern. **This factor is consumed**: ``solve`` raises on it afterwards.

        A preconditioner refresh factors a matrix of one pattern again and again (the
        Gauss-Newton matrix at a new point). With the same pattern CHOLMOD refactors in place,
        its symbolic analysis and the cvxopt matrix refilled instead of made anew, and SuperLU
        keeps the nested-dissection order (the old factor is freed first, so that two are never
        held at once); ``benchmarks/factorization.py`` times both (150² gravel, 66k rows:
        CHOLMOD 0.51 s against 1.18 s fresh, SuperLU in single 1.83 s against 2.39 s).
        The factor is the one a fresh :class:`SparseCholesky` of ``A`` would be, bit for bit
        (both orderings are deterministic functions of the pattern). A matrix of another
        pattern gets a fresh factorisation.
        """
        C = _canonical_csc(A)
        same = (self._alive() and C.shape == (self.n, self.n)
                and np.array_equal(C.indptr, self._pattern[0]) and np.array_equal(C.indices, self._pattern[1]))
        analysis = None
        if same and self.backend == "superlu":
            analysis = {"perm": self._perm}  # (no reference to the old factor: it is freed below)
        elif same and self._symbolic is not None:
            analysis = {"symbolic": self._symbolic, "factor": self._f}  # refilled in place
        if analysis is None or self.backend == "superlu":
            self._consume()  # the old factor goes before the new one is made
        try:
            return SparseCholesky(C, backend=self.backend, precision=precision, block=block, _analysis=analysis)
        finally:
            self._consume()

    def _alive(self) -> bool:
        return getattr(self, "_f", None) is not None

    def _consume(self):
        self._f = None
        self._symbolic = None

    # -- SuperLU (SciPy): LU with a symmetric ordering and no pivoting (A is SPD) ---------
    def _splu(self, A):
        return _owned_splu(A, permc_spec="MMD_AT_PLUS_A" if self._perm is None else "NATURAL", diag_pivot_thresh=0.0,
                           options={"SymmetricMode": True})

    def _factor_superlu(self, A):
        try:
            self._f = self._splu(A)
        except RuntimeError as exc:
            raise FactorizationError(f"sparse factorisation failed: the matrix is singular ({exc})") from exc

    def _solve_superlu(self, B):
        if self.precision == "single":
            return self._f.solve(B.astype(np.float32)).astype(np.float64)
        return self._f.solve(B)

    def _factor_superlu_single(self, A) -> bool:
        """Factor ``A`` in float32 and keep it if it passes the probe (see the module)."""
        with np.errstate(over="ignore"):
            A32 = A.astype(np.float32)
        if not np.isfinite(A32.data).all():
            return False  # entries beyond float32's range
        try:
            f = self._splu(A32)
        except RuntimeError:
            return False  # a zero pivot in float32: double precision decides
        z = np.random.default_rng(0).standard_normal(self.n)
        with np.errstate(all="ignore"):
            x = f.solve((A @ z).astype(np.float32)).astype(np.float64)
            err = np.linalg.norm(x - z) / np.linalg.norm(z) if self.n else 0.0
        if not err <= SINGLE_PROBE_TOL:  # also NaN
            return False
        self._f, self.precision, self.probe_error = f, "single", float(err)
        return True

    # -- CHOLMOD (cvxopt): supernodal Cholesky --------------------------------------------
    def _factor_cholmod(self, A, reuse=None, order=None):
        from cvxopt import cholmod, matrix, spmatrix

        self._cholmod = cholmod
        if reuse is not None:
            # The same pattern: the lower triangle's values, in the cvxopt matrix's own
            # (column-major, rows sorted: a canonical CSC's) order, and the factor refilled.
            cm, lower = reuse["symbolic"]
            cm.V = matrix(A.data[lower])
            f = reuse["factor"]
        else:
            rows = A.indices
            cols = np.repeat(np.arange(A.shape[1]), np.diff(A.indptr))
            lower = rows >= cols
            cm = spmatrix(A.data[lower], rows[lower].astype(int), cols[lower].astype(int), A.shape)
            f = None
        opts = cholmod.options
        saved = dict(opts)
        opts["supernodal"] = 2
        try:
            if f is None:
                p = None if order is None else matrix(np.asarray(order, dtype=np.int64).tolist(), tc="i")
                # (cvxopt refuses p=None, hence two calls)
                f = cholmod.symbolic(cm, p=p, uplo="L") if p is not None else cholmod.symbolic(cm, uplo="L")
            cholmod.numeric(cm, f)
        except ArithmeticError as exc:
            raise FactorizationError(f"sparse Cholesky failed: the matrix is not positive definite ({exc})") from exc
        finally:
            opts.clear()
            opts.update(saved)
        self._f = f
        # Kept for refactored() when cvxopt holds exactly the lower triangle's entries.
        self._symbolic = (cm, lower) if len(cm.V) == int(lower.sum()) else None

    def _solve_cholmod(self, B):
        from cvxopt import matrix

        out = matrix(np.ascontiguousarray(B))
        self._cholmod.solve(self._f, out)
        return np.asarray(out)

    def solve(self, B) -> np.ndarray:
        """``A⁻¹ B`` for ``B`` of shape ``(n,)`` or ``(n, k)``."""
        if not self._alive():
            raise GTTError("this factor was consumed by refactored(); solve with the factor it returned")
        B = np.asarray(B, dtype=np.float64)
        flat = B.reshape(self.n, -1)
        if self._perm is None:
            X = np.asarray(getattr(self, f"_solve_{self.backend}")(flat))
        else:
            X = np.empty_like(flat)
            X[self._perm] = getattr(self, f"_solve_{self.backend}")(np.ascontiguousarray(flat[self._perm]))
        return X.reshape(B.shape)
