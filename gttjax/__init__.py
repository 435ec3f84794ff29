"""gttjax: geometric texture transfer with LAP, NCC and MVE descriptors in JAX.

Importing gttjax enables JAX's float64 mode (``jax_enable_x64``); see
:mod:`gttjax._config` for why and for how to opt out.
"""

from ._config import enable_x64_on_import as _enable_x64_on_import

_enable_x64_on_import()

from . import descriptors, errors, geometry  # noqa: E402
from .descriptors import OneRings, Rings  # noqa: E402
from .errors import GTTError  # noqa: E402
from .geometry import build_one_rings, heightmap_mesh, load_mesh, save_mesh, validate_mesh  # noqa: E402

__version__ = "0.1.0"

__all__ = [
    "descriptors", "errors", "geometry",
    "OneRings", "Rings", "GTTError",
    "build_one_rings", "heightmap_mesh", "load_mesh", "save_mesh", "validate_mesh",
]
