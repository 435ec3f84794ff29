"""Exceptions raised by gttjax.

Every problem with user input raises a subclass of :class:`GTTError`, whose message
names the problem and where it is (file, face ids, vertex ids), so that callers can
catch one type and users can read what to fix.
"""

from __future__ import annotations

__all__ = [
    "GTTError",
    "MeshIOError",
    "MeshValidationError",
    "NonManifoldError",
    "DegenerateGeometryError",
    "OrientationError",
    "PatchError",
    "TextureError",
    "ConvergenceError",
    "PrecisionError",
    "QualityError",
    "ArgumentError",
    "ResourceError",
    "FactorizationError",
]


class GTTError(Exception):
    """Base class of all gttjax errors."""


class MeshIOError(GTTError, OSError):
    """A mesh or image file is missing, unreadable, or of an unsupported format."""


class MeshValidationError(GTTError, ValueError):
    """A mesh breaks one of the requirements of gttjax (triangles, finite coordinates, ...)."""


class NonManifoldError(MeshValidationError):
    """An edge is shared by more than two faces, or a vertex's faces form several fans."""


class DegenerateGeometryError(MeshValidationError):
    """Zero-area faces, duplicate faces, zero-length edges, or a degenerate one-ring."""


class OrientationError(MeshValidationError):
    """Faces are not consistently oriented (an edge is traversed twice in the same direction)."""


class PatchError(GTTError, ValueError):
    """A patch is not one connected topological disk with one boundary loop."""


class TextureError(GTTError, ValueError):
    """A height map or detail mesh cannot serve as a geometric texture."""


class ConvergenceError(GTTError, RuntimeError):
    """An iterative solver stopped without meeting its stopping rule (raised on request)."""


class PrecisionError(GTTError, RuntimeError):
    """JAX is running in float32 but gttjax needs float64."""


class QualityError(GTTError, RuntimeError):
    """An output failed its quality checks: folds, self-intersections, slivers or a blow-up."""


class ArgumentError(GTTError, ValueError):
    """An argument has the wrong type or an invalid value; the message names both."""


class ResourceError(GTTError, MemoryError):
    """A job would exceed a stated size limit or the memory this machine has available."""


class FactorizationError(GTTError, ArithmeticError):
    """A sparse factorisation failed: the matrix is singular or not positive definite."""
