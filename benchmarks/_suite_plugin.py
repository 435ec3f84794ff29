"""pytest plugin of ``benchmarks/suite_time.py``: each test's wall time, and JAX's compile
events (tracing, lowering, XLA's compilation) by test and by compiled function.

Loaded with ``-p _suite_plugin`` (``benchmarks/`` on ``PYTHONPATH``); writes one JSON file per
process (each pytest-xdist worker, and the controller) into ``$GTTJAX_SUITE_STATS``.
"""

from __future__ import annotations

import collections
import json
import os
import time

import jax.monitoring
import pytest

# JAX's duration events of one compilation (jax/_src/dispatch.py), each with the function's name.
EVENTS = {"/jax/core/compile/jaxpr_trace_duration": "trace",
          "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
          "/jax/core/compile/backend_compile_duration": "compile"}

_current = {"test": None}
_tests = collections.defaultdict(lambda: {"wall": 0.0, "trace": 0.0, "lower": 0.0, "compile": 0.0})
_functions = collections.defaultdict(lambda: {"count": 0, "trace": 0.0, "lower": 0.0, "compile": 0.0})


def _listen(event, seconds, **kwargs):
    kind = EVENTS.get(event)
    if kind is None:
        return
    name = str(kwargs.get("fun_name", "?")).removeprefix("jit(").removesuffix(")")
    entry = _functions[name]
    entry[kind] += seconds
    if kind == "compile":
        entry["count"] += 1
    if _current["test"] is not None:
        _tests[_current["test"]][kind] += seconds


jax.monitoring.register_event_duration_secs_listener(_listen)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    _current["test"] = item.nodeid
    start = time.perf_counter()
    yield
    _tests[item.nodeid]["wall"] += time.perf_counter() - start
    _current["test"] = None


def pytest_sessionfinish(session):
    folder = os.environ.get("GTTJAX_SUITE_STATS")
    if not folder:
        return
    worker = os.environ.get("PYTEST_XDIST_WORKER", "controller")
    with open(os.path.join(folder, f"{worker}.json"), "w") as f:
        json.dump({"tests": _tests, "functions": _functions}, f)
