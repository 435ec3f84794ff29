"""Importing gttjax leaves JAX's configuration alone; its entry points refuse float32."""

from __future__ import annotations

import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent(
    """
    import jax, numpy as np
    import gttjax
    from gttjax import PrecisionError
    from gttjax.examples import cylinder_problem, bumpy_heights
    from gttjax.models import build_problem
    from gttjax.pipeline import transfer
    from gttjax.differentiable import transfer_topology
    from gttjax.descriptors import mve_encoding, laplacian_coordinates
    from gttjax.geometry import heightmap_mesh, geodesic_disk_patch

    assert not jax.config.jax_enable_x64, "importing gttjax changed jax_enable_x64"
    P = cylinder_problem(8)
    V, F = heightmap_mesh(bumpy_heights(8, amplitude=0.1, seed=0), 1 / 7)
    calls = {
        "build_one_rings": lambda: gttjax.build_one_rings(F, len(V)),
        "build_problem": lambda: build_problem(P.V_source, P.F_source, P.fixed_ids, P.fixed_positions,
                                                P.handle_ids, P.handle_targets, lam=1.0),
        "transfer_topology": lambda: transfer_topology(P.F_source, len(P.V_source), P.fixed_ids, P.handle_ids),
        "transfer": lambda: transfer((V, F), geodesic_disk_patch(V, F, 27, 0.3), bumpy_heights(8)),
    }
    for name, call in calls.items():
        try:
            call()
        except PrecisionError as exc:
            assert 'jax.config.update("jax_enable_x64", True)' in str(exc), str(exc)
            assert name in str(exc), (name, str(exc))
        else:
            raise AssertionError(f"{name} computed in float32")
    assert not jax.config.jax_enable_x64
    print("ok", len(calls))
    """
)


def test_import_changes_no_config_and_entry_points_refuse_float32():
    env = {"JAX_PLATFORMS": "cpu", "PATH": "/usr/bin:/bin"}
    res = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=300, env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    assert res.stdout.strip() == "ok 4"
