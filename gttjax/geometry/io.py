"""Reading and writing meshes (OBJ, PLY, OFF, STL) with trimesh; atomic writes."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from ..errors import MeshIOError
from .validation import validate_mesh

MESH_SUFFIXES = (".obj", ".ply", ".off", ".stl")


def load_mesh(path, *, validate: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangle mesh, merge UV/normal seams, drop unused vertices, and validate it.

    Parameters
    ----------
    path : str or Path
        An ``.obj``, ``.ply``, ``.off`` or ``.stl`` file.
    validate : bool
        Run :func:`validate_mesh` (default). Polygon faces are triangulated by trimesh.

    Returns
    -------
    V : (n, 3) float64
    F : (m, 3) int64
        Faces keep their file order (face ids in the file stay valid).

    Raises
    ------
    MeshIOError
        Missing file, unknown suffix, unreadable content, or no triangles.
    """
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise MeshIOError(f"mesh file not found: {path}")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise MeshIOError(f"unsupported mesh format {path.suffix!r} for {path}; use one of {MESH_SUFFIXES}")
    try:
        mesh = trimesh.load(path, process=False, force="mesh")
    except Exception as exc:  # trimesh raises many kinds; report them as one
        raise MeshIOError(f"cannot read mesh {path}: {exc}") from exc
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise MeshIOError(f"{path} contains no triangle faces")
    # Seams duplicate positions per UV/normal; geometry must see one vertex per position.
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    mesh.remove_unreferenced_vertices()
    V = np.asarray(mesh.vertices, dtype=np.float64)
    F = np.asarray(mesh.faces, dtype=np.int64)
    return validate_mesh(V, F) if validate else (V, F)


def atomic_write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file in the same folder and a rename
    (creating the folder if need be)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_all_or_nothing({path: data})


def write_all_or_nothing(files: dict) -> None:
    """Write ``{path: bytes}``: every file appears, or (on any error) none of them changes.

    Each file goes to a temporary file beside it first; only when all are written are they
    renamed into place.
    """
    staged = []
    try:
        for path, data in files.items():
            path = Path(path)
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
            staged.append((tmp, path))
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the usual permissions
        for tmp, path in staged:
            os.replace(tmp, path)
    except BaseException:
        for tmp, _ in staged:
            Path(tmp).unlink(missing_ok=True)
        raise


def mesh_bytes(path, V, F) -> bytes:
    """The bytes :func:`save_mesh` writes to ``path`` (format from the suffix)."""
    import trimesh

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise MeshIOError(f"unsupported mesh format {suffix!r} for {path}; use one of {MESH_SUFFIXES}")
    mesh = trimesh.Trimesh(np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64), process=False)
    data = mesh.export(file_type=suffix[1:])
    return data if isinstance(data, bytes) else data.encode()


def save_mesh(path, V, F) -> None:
    """Write a triangle mesh atomically (format from the suffix); never leaves a partial file."""
    atomic_write_bytes(path, mesh_bytes(path, V, F))
