"""gttjax: geometric texture transfer with LAP, NCC and MVE descriptors in JAX.

gttjax computes in float64 and, like the rest of the JAX ecosystem, leaves JAX's global
configuration alone: run ``jax.config.update("jax_enable_x64", True)`` once before using it.
Its entry points raise :class:`~gttjax.errors.PrecisionError` (naming that fix) otherwise.
"""

from . import descriptors, errors, geometry
from .descriptors import OneRings, Rings
from .errors import GTTError, PrecisionError
from .geometry import build_one_rings, heightmap_mesh, load_mesh, save_mesh, validate_mesh

__version__ = "0.1.0"

__all__ = [
    "descriptors", "errors", "geometry",
    "OneRings", "Rings", "GTTError", "PrecisionError",
    "build_one_rings", "heightmap_mesh", "load_mesh", "save_mesh", "validate_mesh",
]
