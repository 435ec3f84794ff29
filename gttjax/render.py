"""Pictures of results (needs the ``viz`` extra: pyvista, off-screen)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def render_mesh(path, V, F, *, highlight=None, camera=None, size=(900, 700), title=None) -> Path:
    """Render a mesh to a PNG off-screen; ``highlight`` marks vertices (e.g. the texture) in colour.

    The file is written atomically. Returns the path.
    """
    from .geometry.io import atomic_write_bytes

    path = Path(path)
    atomic_write_bytes(path, render_png(V, F, highlight=highlight, camera=camera, size=size, title=title))
    return path


def polydata(V, F):
    """A triangle mesh ``(V, F)`` as a ``pyvista.PolyData`` (needs the ``viz`` extra)."""
    import pyvista as pv

    return pv.PolyData(np.asarray(V, dtype=np.float64), np.hstack([np.full((len(F), 1), 3), np.asarray(F)]).ravel())


def render_png(V, F, *, highlight=None, camera=None, size=(900, 700), title=None) -> bytes:
    """The PNG bytes of :func:`render_mesh`'s picture."""
    try:
        import pyvista as pv
    except ImportError as exc:  # pragma: no cover - depends on the extra
        raise ImportError("rendering needs the viz extra: pip install 'gttjax[viz]'") from exc
    pv.OFF_SCREEN = True
    mesh = polydata(V, F)
    plotter = pv.Plotter(off_screen=True, window_size=list(size))
    plotter.set_background("white")
    if highlight is not None:
        scalars = np.zeros(len(V))
        scalars[np.asarray(highlight)] = 1.0
        mesh.point_data["texture"] = scalars
        plotter.add_mesh(mesh, scalars="texture", cmap=["#d9d9d9", "#e3a857"], show_scalar_bar=False,
                         smooth_shading=True, specular=0.3)
    else:
        plotter.add_mesh(mesh, color="#d9d9d9", smooth_shading=True, specular=0.3)
    if title:
        plotter.add_text(title, font_size=10, color="black")
    if camera is not None:
        plotter.camera_position = camera
    else:
        plotter.view_isometric()
    image = plotter.screenshot(return_img=True)
    plotter.close()
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG")
    return buf.getvalue()


def focus_camera(V, center, normal, distance: float):
    """A camera looking at ``center`` from ``center + distance * normal``."""
    center = np.asarray(center, dtype=float)
    normal = np.asarray(normal, dtype=float)
    normal = normal / np.linalg.norm(normal)
    up = np.array([0.0, 0.0, 1.0]) if abs(normal[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    return [tuple(center + distance * normal), tuple(center), tuple(up)]
