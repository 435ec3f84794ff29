"""Host functions called from compiled programs (gttjax.solvers.host_call)."""

from __future__ import annotations

import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import gttjax
from gttjax.errors import FactorizationError
from gttjax.examples import cylinder_problem
from gttjax.models import build_problem, solve_mve
from gttjax.solvers import gauss_newton, host_call


@host_call.host_function("test_affine")
def _affine(x, k):
    if np.any(x < -100):
        raise FactorizationError(f"test_affine refuses {int(np.sum(x < -100))} entries")
    return 2.0 * x + k[..., None], (x.shape[-1] * np.ones(x.shape[:-1])).astype(np.int32)


def _use(x, k):
    out = (jax.ShapeDtypeStruct(x.shape, x.dtype), jax.ShapeDtypeStruct(x.shape[:-1], jnp.int32))
    return host_call.call(_affine, out, x, k)


_use_jit = jax.jit(_use)
_use_vmap = jax.jit(jax.vmap(_use, in_axes=(0, None)))


def test_a_host_function_gets_its_arguments_and_returns_its_results_jitted_and_under_vmap():
    x = jnp.arange(12.0).reshape(2, 6)
    y, count = _use_jit(x, jnp.asarray([1.0, -1.0]))
    assert np.array_equal(np.asarray(y), 2 * np.arange(12.0).reshape(2, 6) + np.array([[1.0], [-1.0]]))
    assert count.dtype == jnp.int32 and np.array_equal(np.asarray(count), [6, 6])
    # vmap: one host call for the batch, the unbatched argument broadcast (vmap_method="broadcast_all")
    xb = jnp.arange(30.0).reshape(3, 2, 5)
    yb, cb = _use_vmap(xb, jnp.asarray([0.5, 0.0]))
    assert np.array_equal(np.asarray(yb), 2 * np.asarray(xb) + np.array([[0.5], [0.0]]))
    assert cb.shape == (3, 2) and np.all(np.asarray(cb) == 5)


def test_an_exception_in_a_host_function_comes_back_as_itself():
    x = jnp.full((2, 3), -1000.0)
    with pytest.raises(Exception, match="gttjax host call .*FactorizationError: test_affine refuses 6 entries"):
        jax.block_until_ready(_use_jit(x, jnp.zeros(2)))  # the runtime's error names it
    with pytest.raises(FactorizationError, match="^test_affine refuses 6 entries$"):
        with host_call.reraise_host_errors():  # and where gttjax runs the program, it is itself
            jax.block_until_ready(_use_jit(x, jnp.zeros(2)))


def _cylinder(n, amplitude, gravel=False):
    heights = None
    if gravel:
        from gttjax.pipeline.texture import _resample, read_heightmap

        h = _resample(read_heightmap(Path(gttjax.__file__).parent / "data" / "gravel_160.png"), n)
        heights = amplitude * (h - h.mean()) / np.abs(h - h.mean()).max()
    P = cylinder_problem(n, amplitude=amplitude, heights=heights)
    return build_problem(P.V_source, P.F_source, P.fixed_ids, P.fixed_positions, P.handle_ids, P.handle_targets,
                         lam=1.0)


def test_a_refresh_that_fails_inside_the_compiled_step_raises_its_own_error(monkeypatch):
    # The preconditioner refresh runs on the host from inside the compiled Gauss-Newton step;
    # its failure ends the solve with the FactorizationError itself, not a runtime error.
    def refuse(M, replaced=None, precision="double"):
        raise FactorizationError(f"refused a {M.shape[0]}-row Gauss-Newton matrix")

    monkeypatch.setattr(gauss_newton, "refresh_factor", refuse)
    with pytest.raises(FactorizationError, match="^refused a 2700-row Gauss-Newton matrix$"):
        solve_mve(_cylinder(32, 0.3, gravel=True), tol=1e-8, max_iterations=20)


def test_where_no_ffi_target_serves_pure_callback_does_the_same(monkeypatch):
    # Off CPU (or where the target could not be registered) a host call is a pure_callback.
    monkeypatch.setattr(host_call, "_targets", host_call._targets - {"test_affine"})
    use = jax.jit(lambda x, k: _use(x, k))  # traced afresh (jit shares the traces of one function)
    x = jnp.arange(6.0).reshape(2, 3)
    assert "python_cpu_callback" in use.lower(x, jnp.zeros(2)).as_text()
    y, count = use(x, jnp.asarray([1.0, 2.0]))
    assert np.array_equal(np.asarray(y), 2 * np.asarray(x) + np.array([[1.0], [2.0]]))
    assert np.array_equal(np.asarray(count), [3, 3])
    with pytest.raises(FactorizationError, match="^test_affine refuses 6 entries$"):
        with host_call.reraise_host_errors():
            jax.block_until_ready(use(jnp.full((2, 3), -1000.0), jnp.zeros(2)))


def test_a_jaxlib_whose_ffi_the_handler_cannot_read_falls_back_to_pure_callback_with_a_warning(monkeypatch):
    # The first host call of a process checks the FFI (the header's API version, a probe
    # program); where that fails, every host call is a pure_callback, and the user is told.
    assert host_call._check_ffi() is None  # this jaxlib passes
    monkeypatch.setattr(host_call, "_usable", None)
    monkeypatch.setattr(host_call, "_check_ffi", lambda: "jaxlib's XLA FFI API is 1.x, gttjax reads 0.x")
    use = jax.jit(lambda x, k: _use(x, k))
    x = jnp.arange(6.0).reshape(2, 3)
    with pytest.warns(RuntimeWarning, match=r"fall back to jax.pure_callback \(jaxlib's XLA FFI API is 1.x"):
        text = use.lower(x, jnp.zeros(2)).as_text()
    assert "python_cpu_callback" in text and "gttjax_test_affine" not in text
    assert np.array_equal(np.asarray(use(x, jnp.ones(2))[0]), 2 * np.asarray(x) + 1)


def test_a_host_function_must_be_registered_once():
    with pytest.raises(ValueError, match="not a registered host function"):
        host_call.call(lambda x: x, jax.ShapeDtypeStruct((1,), jnp.float64), jnp.zeros(1))
    with pytest.raises(ValueError, match="registered already"):
        host_call.host_function("test_affine")(lambda x: x)


def test_programs_with_host_calls_are_cacheable_and_the_gauss_newton_step_is_cached():
    # jax.pure_callback bakes a pointer to the Python callable into the program, and JAX never
    # writes such a program to its persistent cache; a host call names an FFI target instead.
    text = _use_jit.lower(jnp.zeros((2, 3)), jnp.zeros(2)).as_text()
    assert "gttjax_test_affine" in text and "python_cpu_callback" not in text
    # The suite's compilation cache (tests/conftest.py) holds every program that took 0.2 s or
    # more to compile: the Gauss-Newton step of this solve among them.
    assert solve_mve(_cylinder(12, 0.05), tol=1e-8).converged
    cache = Path(os.environ["JAX_COMPILATION_CACHE_DIR"])
    assert any(p.name.startswith("jit__step-") for p in cache.iterdir())
