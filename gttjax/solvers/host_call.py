"""Python functions called from compiled programs, in a form JAX can cache on disk.

The preconditioners of gttjax's jitted solves are host sparse factors (SuperLU, CHOLMOD), so
the compiled Gauss-Newton step calls back into Python. ``jax.pure_callback`` does that by
baking a pointer to the Python callable into the program, and JAX therefore never writes such
a program to its persistent compilation cache (``jax._src.compiler``: "uses host callbacks"):
every process compiled the step anew, the costliest compilation of a transfer.

Here a host function is registered once, at import, as an XLA FFI custom-call target with a
fixed name (``gttjax_<name>``), its handler a ``ctypes`` function that reads XLA's call frame
(the stable C API of ``xla/ffi/api/c_api.h``, shipped with jaxlib), calls the Python
function on NumPy copies of the argument buffers and writes its results into XLA's. The program then names its callee instead of pointing
at it, so it is cached like any other, and a later process that imports gttjax finds the same
target under the same name. :func:`call` chooses at lowering time
(``jax.lax.platform_dependent``): the FFI target on CPU, ``jax.pure_callback`` on any other
platform, so the code stays device-agnostic. The first host call of a process checks that the
handler can read this jaxlib's FFI (the API version of the headers jaxlib ships, then a probe
program through a target); where it cannot, every host call is a ``pure_callback`` and a
``RuntimeWarning`` says so.

Both forms behave alike: the function gets NumPy copies of its arguments (under ``vmap`` with
``vmap_method="broadcast_all"`` the whole batch at once), returns arrays of the declared shapes
and dtypes, and is treated as pure. An exception in the function fails the program with its
type and message; :func:`reraise_host_errors` turns that failure back into the original
exception (with its traceback) where a caller runs the program itself.
"""

from __future__ import annotations

import ctypes as C
import itertools
import re
import threading
import time
import warnings
from collections import OrderedDict
from contextlib import contextmanager
from pathlib import Path
from typing import Callable

import jax
import numpy as np


# --------------------------------------------------------------- the C API (c_api.h), in part
class _ExtensionBase(C.Structure):
    pass


_ExtensionBase._fields_ = [("struct_size", C.c_size_t), ("type", C.c_int), ("next", C.POINTER(_ExtensionBase))]


class _ApiVersion(C.Structure):
    _fields_ = [("struct_size", C.c_size_t), ("extension_start", C.c_void_p), ("major_version", C.c_int),
                ("minor_version", C.c_int)]


class _Metadata(C.Structure):
    _fields_ = [("struct_size", C.c_size_t), ("api_version", _ApiVersion), ("traits", C.c_uint32),
                ("state_type_id", C.c_int64)]


class _MetadataExtension(C.Structure):
    _fields_ = [("extension_base", _ExtensionBase), ("metadata", C.POINTER(_Metadata))]


class _Buffer(C.Structure):
    _fields_ = [("struct_size", C.c_size_t), ("extension_start", C.c_void_p), ("dtype", C.c_int),
                ("data", C.c_void_p), ("rank", C.c_int64), ("dims", C.POINTER(C.c_int64))]


class _Buffers(C.Structure):  # XLA_FFI_Args and XLA_FFI_Rets have the same layout
    _fields_ = [("struct_size", C.c_size_t), ("extension_start", C.c_void_p), ("size", C.c_int64),
                ("types", C.POINTER(C.c_int)), ("buffers", C.POINTER(C.c_void_p))]


class _Attrs(C.Structure):
    _fields_ = [("struct_size", C.c_size_t), ("extension_start", C.c_void_p), ("size", C.c_int64),
                ("types", C.c_void_p), ("names", C.c_void_p), ("attrs", C.c_void_p)]


class _ErrorCreateArgs(C.Structure):
    _fields_ = [("struct_size", C.c_size_t), ("extension_start", C.c_void_p), ("message", C.c_char_p),
                ("errc", C.c_int)]


_ErrorCreate = C.CFUNCTYPE(C.c_void_p, C.POINTER(_ErrorCreateArgs))


class _Api(C.Structure):  # only the fields up to XLA_FFI_Error_Create
    _fields_ = [("struct_size", C.c_size_t), ("extension_start", C.c_void_p), ("api_version", _ApiVersion),
                ("internal_api", C.c_void_p), ("error_create", _ErrorCreate)]


class _CallFrame(C.Structure):
    _fields_ = [("struct_size", C.c_size_t), ("extension_start", C.POINTER(_ExtensionBase)),
                ("api", C.POINTER(_Api)), ("ctx", C.c_void_p), ("stage", C.c_int), ("args", _Buffers),
                ("rets", _Buffers), ("attrs", _Attrs), ("future", C.c_void_p)]


_HANDLER = C.CFUNCTYPE(C.c_void_p, C.POINTER(_CallFrame))
_API_MAJOR, _API_MINOR = 0, 3  # the header version these structures follow
_METADATA_EXTENSION, _EXECUTE, _BUFFER = 1, 3, 1
_INTERNAL = 13  # XLA_FFI_Error_Code_INTERNAL
_DTYPES = {1: np.bool_, 2: np.int8, 3: np.int16, 4: np.int32, 5: np.int64, 6: np.uint8, 7: np.uint16,
           8: np.uint32, 9: np.uint64, 10: np.float16, 11: np.float32, 12: np.float64}


def _view(address) -> np.ndarray:
    """A NumPy view of the XLA buffer at ``address`` (valid during the call only)."""
    b = C.cast(address, C.POINTER(_Buffer)).contents
    if b.dtype not in _DTYPES:
        raise TypeError(f"host call: unsupported XLA element type {b.dtype}")
    shape = tuple(int(b.dims[i]) for i in range(b.rank))
    dtype = np.dtype(_DTYPES[b.dtype])
    size = int(np.prod(shape, dtype=np.int64))
    if size == 0:
        return np.empty(shape, dtype)
    return np.frombuffer((C.c_char * (size * dtype.itemsize)).from_address(b.data), dtype=dtype).reshape(shape)


# --------------------------------------------------------------- time spent on the host
_stats: dict[str, list] = {}
_stats_lock = threading.Lock()


def _count(name: str, start: float) -> None:
    seconds = time.perf_counter() - start
    with _stats_lock:
        entry = _stats.setdefault(name, [0, 0.0])
        entry[0] += 1
        entry[1] += seconds


def host_time() -> dict[str, tuple[int, float]]:
    """``{name: (calls, seconds)}`` of the host functions' completed calls in this process so
    far (the calls run on XLA's threads, where a Python profiler of the main thread does not
    see them); take differences around the code to measure."""
    with _stats_lock:
        return {k: (v[0], v[1]) for k, v in _stats.items()}


# --------------------------------------------------------------- errors back to the caller
# An exception raised in a host function fails the program with "gttjax host call <k>: ...";
# the exception itself waits here (a few at most) for reraise_host_errors.
_ERRORS_KEPT = 8
_errors: OrderedDict[int, BaseException] = OrderedDict()
_error_ids = itertools.count(1)
_errors_lock = threading.Lock()
_ERROR_TAG = re.compile(r"gttjax host call (\d+): ")


def _keep_error(exc: BaseException) -> int:
    with _errors_lock:
        k = next(_error_ids)
        _errors[k] = exc
        while len(_errors) > _ERRORS_KEPT:
            _errors.popitem(last=False)
    return k


def _tagged_message(exc: BaseException) -> str:
    return f"gttjax host call {_keep_error(exc)}: {type(exc).__name__}: {exc}"


def _tagging(name: str, fn: Callable) -> Callable:
    """``fn`` for ``jax.pure_callback``, its exceptions tagged as the FFI handler tags them."""

    def tagged(*args):
        start = time.perf_counter()
        try:
            out = fn(*args)
        except Exception as exc:
            raise RuntimeError(_tagged_message(exc)) from exc
        _count(name, start)
        return out

    return tagged


@contextmanager
def reraise_host_errors():
    """Around running a compiled program: a failure that a host function's exception caused is
    raised as that exception (chained to the runtime's error), not as the runtime's error."""
    try:
        yield
    except Exception as exc:
        m = _ERROR_TAG.search(str(exc))
        original = None
        if m is not None:
            with _errors_lock:
                original = _errors.pop(int(m.group(1)), None)
        if original is None:
            raise
        raise original.with_traceback(original.__traceback__) from exc


# --------------------------------------------------------------- registration
_callbacks: dict[str, Callable] = {}  # every registered name -> its function for pure_callback
_targets: set[str] = set()  # the names an FFI target serves (registration may fail)
_handlers: list = []  # the ctypes handlers must outlive every program that calls them
_register_lock = threading.Lock()


def _handler(name: str, fn: Callable):
    def handler(frame_address):
        frame = frame_address.contents
        start = time.perf_counter()
        try:
            ext = frame.extension_start
            if ext and ext.contents.type == _METADATA_EXTENSION:  # XLA asks which API we speak
                md = C.cast(ext, C.POINTER(_MetadataExtension)).contents.metadata.contents
                md.api_version = _ApiVersion(C.sizeof(_ApiVersion), None, _API_MAJOR, _API_MINOR)
                md.traits = 0
                return None
            if frame.stage != _EXECUTE:
                return None
            if frame.api.contents.api_version.major_version != _API_MAJOR:
                raise RuntimeError(f"host call: XLA's FFI API {frame.api.contents.api_version.major_version}.x "
                                   f"is not the {_API_MAJOR}.x this handler reads")
            for part in (frame.args, frame.rets):
                if any(part.types[i] != _BUFFER for i in range(part.size)):
                    raise TypeError("host call: only array arguments and results are supported")
            args = [np.array(_view(frame.args.buffers[i])) for i in range(frame.args.size)]
            outs = [_view(frame.rets.buffers[i]) for i in range(frame.rets.size)]
            results = fn(*args)
            results = tuple(results) if isinstance(results, (tuple, list)) else (results,)
            if len(results) != len(outs):
                raise ValueError(f"host call: {len(results)} results returned, {len(outs)} declared")
            for out, res in zip(outs, results):
                res = np.asarray(res)
                if res.shape != out.shape:
                    raise ValueError(f"host call: a result of shape {res.shape} returned, {out.shape} declared")
                np.copyto(out, res, casting="same_kind")
            _count(name, start)
            return None
        except BaseException as exc:  # noqa: BLE001 - every failure must reach XLA, never unwind C
            msg = _tagged_message(exc).encode("utf-8", "replace")
            args = _ErrorCreateArgs(C.sizeof(_ErrorCreateArgs), None, msg, _INTERNAL)
            return frame.api.contents.error_create(C.byref(args))

    return _HANDLER(handler)


def _register(name: str, fn: Callable) -> None:
    handler = _handler(name, fn)
    new_capsule = C.pythonapi.PyCapsule_New
    new_capsule.restype, new_capsule.argtypes = C.py_object, [C.c_void_p, C.c_char_p, C.c_void_p]
    capsule = new_capsule(C.cast(handler, C.c_void_p), None, None)
    jax.ffi.register_ffi_target(_target(name), capsule, platform="cpu", api_version=1)
    _handlers.append(handler)


def _target(name: str) -> str:
    return f"gttjax_{name}"


def host_function(name: str):
    """Decorator: register ``fn`` under ``name`` (once per process; a module-level function)."""

    def register(fn):
        with _register_lock:
            if name in _callbacks:
                raise ValueError(f"host function {name!r} is registered already")
            try:
                _register(name, fn)
                _targets.add(name)
            except Exception:  # an unexpected jaxlib: pure_callback everywhere  # noqa: BLE001
                pass
            _callbacks[name] = _tagging(name, fn)
        fn.host_call_name = name
        return fn

    return register


# Whether the FFI targets work with this jaxlib: checked once, at the first host call of a
# process (the header's API version, then one small program through a probe target).
_usable: bool | None = None


@host_function("probe")
def _probe(x):
    return 2.0 * x + 1.0


def _probe_program(x):
    return jax.ffi.ffi_call(_target("probe"), jax.ShapeDtypeStruct(x.shape, x.dtype))(x)


def _check_ffi() -> str | None:
    """Why the FFI targets cannot be used here, or ``None`` when they can."""
    if "probe" not in _targets:
        return "registering an XLA FFI target failed"
    header = Path(jax.ffi.include_dir()) / "xla" / "ffi" / "api" / "c_api.h"
    try:
        major = re.search(r"#define XLA_FFI_API_MAJOR (\d+)", header.read_text())
    except OSError:
        major = None  # no headers shipped: the probe decides
    if major is not None and int(major.group(1)) != _API_MAJOR:
        return f"jaxlib's XLA FFI API is {major.group(1)}.x, gttjax reads {_API_MAJOR}.x"
    x = np.arange(4.0)
    try:
        with jax.ensure_compile_time_eval():
            y = np.asarray(jax.jit(_probe_program)(jax.device_put(x, jax.devices("cpu")[0])))
    except Exception as exc:  # noqa: BLE001
        return f"a probe through it failed ({type(exc).__name__}: {exc})"
    if not np.array_equal(y, 2.0 * x + 1.0):
        return "a probe through it returned wrong values"
    return None


def _ffi_usable() -> bool:
    global _usable
    if _usable is None:
        with _register_lock:
            if _usable is None:
                why = _check_ffi()
                if why is not None:
                    warnings.warn(f"gttjax: host calls fall back to jax.pure_callback ({why}); programs "
                                  "that call them are not kept in JAX's compilation cache", RuntimeWarning,
                                  stacklevel=3)
                _usable = why is None
    return _usable


def call(fn: Callable, result_shape_dtypes, *args, vmap_method: str = "broadcast_all"):
    """``fn(*args)`` on the host from a traced program, as ``jax.pure_callback`` would call it;
    ``fn`` must have been registered with :func:`host_function`."""
    name = getattr(fn, "host_call_name", None)
    if name is None or name not in _callbacks:
        raise ValueError(f"{fn!r} is not a registered host function (decorate it with host_function)")

    def by_callback(*a):
        return jax.pure_callback(_callbacks[name], result_shape_dtypes, *a, vmap_method=vmap_method)

    if name not in _targets or not _ffi_usable():
        return by_callback(*args)

    def by_target(*a):
        return jax.ffi.ffi_call(_target(name), result_shape_dtypes, vmap_method=vmap_method)(*a)

    return jax.lax.platform_dependent(*args, cpu=by_target, default=by_callback)
