"""Shared fixtures. Tests run in float64 (turned on here, as a user would) with warnings as errors."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from pathlib import Path

import jax
import numpy as np
import pytest

jax.config.update("jax_enable_x64", True)

# Compile-time over run-time for the tests: most of the suite's time is XLA compiling small
# programs once each, and LLVM's optimisation passes are a good part of that (compare the
# suite's time with XLA_FLAGS=--xla_backend_optimization_level=3 set, which this leaves alone).
# Without them the programs are the same HLO and follow the same IEEE arithmetic (XLA's CPU
# fast-math is off), in less optimised machine code. Set before the backend starts; the
# command-line and notebook subprocesses inherit it.
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0").strip()

# XLA:CPU's older loop emitters instead of its MLIR fusion emitters: the Gauss-Newton step
# (jit(_step)) compiles markedly faster with them (a scratch timing of a 32² transfer's step).
# Results may differ from the fusion emitters' in the last
# bits (a reduction's order, a transcendental function's code), as they may between
# optimisation levels; no test compares across the two, and the tests whose solve paths
# depend on round-off (the fold guard's careful steps) pass with either
# (GTTJAX_TESTS_XLA_EMITTERS=0 keeps the fusion emitters).
# Older jaxlibs lack the flag (XLA refuses an unknown flag outright), so it is tried once in a
# subprocess; the workers and subprocesses inherit the result through the environment.
_EMITTERS = "--xla_cpu_use_fusion_emitters=false"
if "GTTJAX_TESTS_XLA_EMITTERS" not in os.environ and "xla_cpu_use_fusion_emitters" not in os.environ["XLA_FLAGS"]:
    import subprocess
    import sys

    probe = subprocess.run([sys.executable, "-c", "import jax.numpy as jnp; jnp.zeros(1).block_until_ready()"],
                           env={**os.environ, "XLA_FLAGS": os.environ["XLA_FLAGS"] + " " + _EMITTERS},
                           capture_output=True, timeout=300)
    os.environ["GTTJAX_TESTS_XLA_EMITTERS"] = "1" if probe.returncode == 0 else "0"
    if probe.returncode == 0:
        os.environ["XLA_FLAGS"] += " " + _EMITTERS

# A compilation cache for this test session only (empty at the start, deleted at the end).
# Many tests build their own closures around the same solver loops: XLA then sees identical
# programs and the cache hands back the executable instead of compiling it again (the
# subprocesses of the command-line tests share it through the environment). It changes no
# computed value: a hit returns the executable the same program compiled to.
# With pytest-xdist the workers inherit the controller's cache (through the environment), so a
# program compiled by one worker is a cache hit for the other; the controller deletes it.
_XLA_CACHE = os.environ.get("GTTJAX_TESTS_XLA_CACHE")
if not _XLA_CACHE:
    _XLA_CACHE = tempfile.mkdtemp(prefix="gttjax-tests-xla-")
    os.environ["GTTJAX_TESTS_XLA_CACHE"] = _XLA_CACHE
    atexit.register(shutil.rmtree, _XLA_CACHE, ignore_errors=True)
os.environ["JAX_COMPILATION_CACHE_DIR"] = _XLA_CACHE
os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0.2"
jax.config.update("jax_compilation_cache_dir", _XLA_CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)

import gttjax
from gttjax.examples import bumpy_heights

DATA = Path(__file__).parent / "data"
REAL_MESHES = ("spot.obj", "bunny.off", "teddy.obj")


@pytest.fixture(scope="session")
def meshes():
    """The real test meshes, loaded once: name -> (V, F)."""
    return {name: gttjax.load_mesh(DATA / name) for name in REAL_MESHES}


@pytest.fixture(scope="session")
def grid():
    """A 40x40 height-map texture (smooth bumps, 0.05 amplitude on the unit square)."""
    return gttjax.heightmap_mesh(bumpy_heights(40, amplitude=0.05, seed=3), 1.0 / 39)


def load(name):
    return gttjax.load_mesh(DATA / name)


def random_rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q
