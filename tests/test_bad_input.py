"""Bad input, class by class: each gets a library error that names the problem, before any work.

The classes are those of issue 10 (docs: README, "Bad input and its errors"): native crashes,
outputs, silent acceptance, resource limits, honest convergence, typed errors.
"""

from __future__ import annotations

import os
import time

import numpy as np
import pytest
from PIL import Image

import gttjax
from gttjax.cli import DEMO_CENTER, DEMO_RADIUS, main
from gttjax.errors import (
    ArgumentError,
    DegenerateGeometryError,
    GTTError,
    MeshValidationError,
    PatchError,
    ResourceError,
    TextureError,
)
from gttjax.examples import bumpy_heights, cylinder_problem
from gttjax.geometry import geodesic_disk_patch, heightmap_mesh, patch_from_faces
from gttjax.metrics import hausdorff_surfaces
from gttjax.models import BaseSurface, build_problem, initial_guess, mve_model
from gttjax.pipeline import heightmap_texture, read_heightmap, transfer

from .conftest import DATA, load


@pytest.fixture(scope="module")
def spot():
    V, F = load("spot.obj")
    return V, F, geodesic_disk_patch(V, F, np.array(DEMO_CENTER), DEMO_RADIUS)


@pytest.fixture(scope="module")
def grid():
    return heightmap_mesh(bumpy_heights(10, amplitude=0.1, seed=0), 1 / 9)


def _quick(seconds=3.0):
    """Context: the block must finish within ``seconds`` (errors come before any work)."""
    class Timer:
        def __enter__(self):
            self.t = time.perf_counter()

        def __exit__(self, *exc):
            assert time.perf_counter() - self.t < seconds, "the error came late: work was done first"
            return False
    return Timer()


# ------------------------------------------------------------------ native crashes
def test_meshes_are_checked_before_native_code(grid):
    V, F = grid
    bad = F.copy()
    bad[3, 1] = 10 ** 6  # would crash libigl
    neg = F.copy()
    neg[0, 0] = -1
    for faces in (bad, neg):
        with pytest.raises(MeshValidationError, match="index vertices outside"):
            geodesic_disk_patch(V, faces, 40, 0.3)
        with pytest.raises(MeshValidationError, match="index vertices outside"):
            gttjax.validate_mesh(V, faces)
        with pytest.raises(MeshValidationError, match="index vertices outside"):
            hausdorff_surfaces(V, faces, V, F, n_points=100)
        with pytest.raises(MeshValidationError, match="index vertices outside"):
            transfer((V, faces), np.arange(10), bumpy_heights(16))
    with pytest.raises(MeshValidationError, match="NaN or inf"):
        geodesic_disk_patch(np.where(np.arange(len(V))[:, None] == 7, np.nan, V), F, 40, 0.3)
    with pytest.raises(MeshValidationError, match="triangles"):
        geodesic_disk_patch(V, F[:, :2], 40, 0.3)


def test_zero_area_faces_near_the_centre_are_refused_fast(grid):
    # libigl's exact geodesics ran for minutes on zero-area faces, then threw bad_alloc.
    V, F = grid
    V = V.copy()
    a, b, c = F[40]
    V[c] = 0.5 * (V[a] + V[b])  # face 40 collapses onto a line
    with _quick(), pytest.raises(DegenerateGeometryError, match="zero area"):
        geodesic_disk_patch(V, F, int(a), 0.3)
    with pytest.raises(DegenerateGeometryError):
        transfer((V, F), np.arange(len(F)), bumpy_heights(16))


# ------------------------------------------------------------------ outputs
def _cli_transfer(tmp_path, *extra):
    heights = tmp_path / "h.npy"
    np.save(heights, bumpy_heights(48, amplitude=1.0, seed=0))
    return ["transfer", str(DATA / "bunny.off"), "--texture", str(heights), "--patch-center", "-0.03", "0.13",
            "0.05", "--patch-radius", "0.03", "-q", *extra]


@pytest.fixture
def no_transfer(monkeypatch):
    """Fail the test if the CLI gets as far as the transfer."""
    import gttjax.pipeline

    def refuse(*a, **k):
        raise AssertionError("the transfer ran although an output path was bad")
    monkeypatch.setattr(gttjax.pipeline, "transfer", refuse)


def test_output_paths_are_checked_before_any_work(tmp_path, capsys, no_transfer):
    out = tmp_path / "o.ply"
    folder = tmp_path / "a_folder"
    folder.mkdir()
    cases = {
        "name the same file": ["-o", str(out), "--report", str(out)],
        "is a folder": ["-o", str(folder)],
        "does not exist": ["-o", str(tmp_path / "no" / "such" / "o.ply")],
        "unsupported file type": ["-o", str(tmp_path / "o.xyz")],
        "unsupported file type '.jpg'": ["-o", str(out), "--render", str(tmp_path / "r.jpg")],
        "is the input file": ["-o", str(DATA / "bunny.off")],
    }
    _cli_transfer(tmp_path)  # writes the height map
    for message, argv in cases.items():
        before = sorted(os.listdir(tmp_path))
        with _quick():
            code = main(_cli_transfer(tmp_path, *argv))
        err = capsys.readouterr().err
        assert code == 2 and message in err, (message, err)
        assert sorted(os.listdir(tmp_path)) == before  # nothing new was written
    (tmp_path / "taken").write_text("x")
    assert main(["demo", "-o", str(tmp_path / "taken"), "-q"]) == 2
    assert "is an existing file" in capsys.readouterr().err
    assert (tmp_path / "taken").read_text() == "x"


def test_a_failed_write_leaves_no_file(tmp_path, monkeypatch):
    from gttjax.geometry import io

    files = {tmp_path / "a.txt": b"first", tmp_path / "b.txt": b"second"}
    real_replace = os.replace
    calls = []

    def flaky(src, dst):
        calls.append(dst)
        if len(calls) == 1:
            raise OSError(28, "No space left on device", str(dst))
        return real_replace(src, dst)
    monkeypatch.setattr(io.os, "replace", flaky)
    with pytest.raises(OSError):
        io.write_all_or_nothing(files)
    assert os.listdir(tmp_path) == []  # neither file nor temporaries
    monkeypatch.setattr(io.os, "replace", real_replace)
    io.write_all_or_nothing(files)
    assert sorted(os.listdir(tmp_path)) == ["a.txt", "b.txt"]


# ------------------------------------------------------------------ silent acceptance
def test_patch_centres_off_the_surface_are_refused(spot):
    V, F, _ = spot
    for centre, message in (((np.nan, 0, 0), "finite"), ((50.0, 50.0, 50.0), "not on the surface"),
                            (len(V) + 3, "not in 0"), (-1, "not in 0"), (2.5, "vertex id"),
                            ("top", "vertex id")):
        with pytest.raises(PatchError, match=message):
            geodesic_disk_patch(V, F, centre, 0.2)


def test_ids_are_integers_in_range_never_truncated_or_wrapped(spot):
    V, F, patch = spot
    ids = patch.face_ids
    assert np.array_equal(patch_from_faces(F, ids.astype(float)).face_ids, ids)  # whole floats: exact
    with pytest.raises(PatchError, match="non-integer value 2.5"):
        patch_from_faces(F, [2.5, 3.0])
    with pytest.raises(PatchError, match="boolean array"):
        patch_from_faces(F, np.zeros(len(F), bool))
    with pytest.raises(PatchError, match=r"must lie in \[0, "):
        patch_from_faces(F, [-1, 0, 1])
    P = cylinder_problem(10)
    args = (P.V_source, P.F_source, P.fixed_ids, P.fixed_positions)
    for handles in ([-1], [len(P.V_source)], [0.5]):
        with pytest.raises(PatchError, match="handle_ids"):
            build_problem(*args, handles, np.zeros((1, 3)))
    with pytest.raises(PatchError, match="fixed_ids"):
        build_problem(P.V_source, P.F_source, np.r_[P.fixed_ids[:-1], -1])


def test_a_patch_made_on_another_mesh_is_refused_before_any_work(spot, grid, tmp_path):
    # A Patch holds ids into the mesh it was made on. Spot saved as STL and loaded again has
    # the same faces in another vertex numbering: before this check the transfer ran on the
    # mismatched ids and stopped in the stitch with "internal error: 95 unreferenced vertices".
    import dataclasses

    import trimesh

    V, F, patch = spot
    path = tmp_path / "spot.stl"
    trimesh.Trimesh(V, F, process=False).export(path)
    V2, F2 = gttjax.load_mesh(path)
    assert not np.array_equal(F2, F)  # renumbered: the case this test is about
    heights = bumpy_heights(32, amplitude=0.05, seed=0)
    with _quick(), pytest.raises(PatchError, match="vertex ids, faces, boundary differ.*made on"):
        transfer(path, patch, heights, resolution=32)
    with _quick(), pytest.raises(PatchError, match="give no patch.*another mesh"):
        transfer(grid, patch, heights, resolution=32)  # face ids past this base's faces
    # Each part is checked: a boundary that is not the patch's own loop, local faces that
    # are not its faces.
    loop = patch.boundary.copy()
    loop[0] = patch.interior[0]
    with _quick(), pytest.raises(PatchError, match="its boundary differ"):
        transfer((V, F), dataclasses.replace(patch, boundary=loop), heights, resolution=32)
    with _quick(), pytest.raises(PatchError, match="its faces differ"):
        transfer((V, F), dataclasses.replace(patch, faces=patch.faces[:, [0, 2, 1]]), heights, resolution=32)
    # The same patch made on the loaded STL fits it.
    own = geodesic_disk_patch(V2, F2, np.array(DEMO_CENTER), DEMO_RADIUS)
    assert transfer(path, own, heights, resolution=32).quality["ok"]


def test_a_base_whose_faces_share_no_vertices_is_named_as_such(spot):
    # A triangle soup (an STL's arrays as read, before merging): every face its own three
    # vertices. Its patches are "not connected"; the error says why and what to do.
    V, F, patch = spot
    soup_V = V[F.ravel()]
    soup_F = np.arange(soup_V.shape[0]).reshape(-1, 3)
    heights = bumpy_heights(16, amplitude=0.05, seed=0)
    with _quick(), pytest.raises(PatchError, match="not connected.*sit exactly where other vertices.*merge"):
        transfer((soup_V, soup_F), patch.face_ids, heights, resolution=16)
    with pytest.raises(PatchError, match="not a disk.*not connected.*sit exactly where other vertices.*merge"):
        geodesic_disk_patch(soup_V, soup_F, np.array(DEMO_CENTER), DEMO_RADIUS)
    # On a merged base a patch of two pieces is just that: no note.
    far = int(np.argmax(np.linalg.norm(V[F].mean(axis=1) - np.array(DEMO_CENTER), axis=1)))
    with pytest.raises(PatchError, match=r"not connected: its faces form 2 components$"):
        transfer((V, F), np.r_[patch.face_ids, far], heights, resolution=16)


def test_a_base_surface_must_match_the_source():
    # The base surface that bends the MVE encoding: one finite row per source vertex, unit normals.
    P = cylinder_problem(10)
    args = (P.V_source, P.F_source, P.fixed_ids, P.fixed_positions)
    up = np.tile([0.0, 0.0, 1.0], (len(P.V_source), 1))
    nan_points = P.V_source.copy()
    nan_points[3] = np.nan
    for surface, match in ((BaseSurface(P.V_source[:-1], up[:-1]), "one row per source vertex"),
                           (BaseSurface(nan_points, up), "finite"),
                           (BaseSurface(P.V_source, 2.0 * up), "unit vectors")):
        with pytest.raises(ArgumentError, match=match):
            build_problem(*args, base_surface=surface)


def test_images_are_read_as_grey_values(tmp_path):
    rng = np.random.default_rng(0)
    grey = rng.integers(0, 256, (20, 20)).astype(np.uint8)
    # A palette whose index order is the reverse of its brightness: indices are not heights.
    palette = Image.fromarray(255 - grey, mode="L").convert("P")
    palette.putpalette([v for i in range(256) for v in (255 - i,) * 3])
    palette.save(tmp_path / "p.png")
    got = read_heightmap(tmp_path / "p.png")
    expected = np.asarray(palette.convert("L"), dtype=float)
    assert np.allclose(got, expected, atol=0.6)
    la = Image.fromarray(np.stack([grey, np.full_like(grey, 255)], axis=-1), mode="LA")
    la.save(tmp_path / "la.png")
    assert np.array_equal(read_heightmap(tmp_path / "la.png"), grey.astype(float))  # opaque: no warning
    translucent = Image.fromarray(np.stack([grey, np.full_like(grey, 100)], axis=-1), mode="LA")
    translucent.save(tmp_path / "la2.png")
    with pytest.warns(UserWarning, match="alpha channel is ignored"):
        assert np.array_equal(read_heightmap(tmp_path / "la2.png"), grey.astype(float))
    np.save(tmp_path / "c.npy", grey + 1j)
    with pytest.raises(TextureError, match="real numbers, got dtype complex"):
        read_heightmap(tmp_path / "c.npy")
    np.save(tmp_path / "b.npy", grey > 3)
    with pytest.raises(TextureError, match="dtype bool"):
        read_heightmap(tmp_path / "b.npy")
    with pytest.raises(TextureError, match="NaN"):
        heightmap_texture(np.where(grey > 100, np.nan, grey))


# ------------------------------------------------------------------ resource limits
def test_sizes_beyond_the_stated_limits_are_refused_before_any_work(tmp_path, spot, monkeypatch):
    from gttjax.pipeline import texture

    V, F, patch = spot
    with _quick(), pytest.raises(ResourceError, match="limit of 1,048,576"):
        transfer((V, F), patch, bumpy_heights(16), resolution=100_000)
    with _quick(), pytest.raises(ResourceError, match="limit of 1,048,576"):
        heightmap_texture(np.zeros((2000, 2000)), footprint="square")
    # A 9000 x 9000 PNG (tiny on disk) is refused from its header, before decoding.
    Image.new("1", (9000, 9000)).save(tmp_path / "big.png")
    with _quick(), pytest.raises(ResourceError, match="9000 x 9000 pixels"):
        read_heightmap(tmp_path / "big.png")
    # The memory a job needs is checked against what the machine has.
    monkeypatch.setattr(texture, "available_memory", lambda: 2e9)
    with _quick(), pytest.raises(ResourceError, match=r"needs about .* GB of memory and 2.0 GB are available"):
        transfer((V, F), patch, bumpy_heights(16), resolution=300)
    assert main(["transfer", str(DATA / "spot.obj"), "--texture", str(DATA / "brick_64.npy"), "--patch-center",
                 *map(str, DEMO_CENTER), "--patch-radius", "0.3", "--resolution", "2000",
                 "-o", str(tmp_path / "o.ply"), "-q"]) == 2
    assert not (tmp_path / "o.ply").exists()


# ------------------------------------------------------------------ honest convergence
def test_absurd_data_is_refused_and_failures_are_not_convergence(tmp_path, capsys, monkeypatch):
    P = cylinder_problem(12, rate=20)
    base = (P.V_source, P.F_source, P.fixed_ids, P.fixed_positions, P.handle_ids)
    for scale in (1e200, 1e150, 1e12):
        with pytest.raises(ArgumentError, match="handle_targets reach"):
            build_problem(*base, P.handle_targets * 0 + scale)
    prob = build_problem(*base, P.handle_targets)
    with pytest.raises(ArgumentError, match="initial guess reach"):
        initial_guess(mve_model(prob), np.full((prob.n_unknown, 3), 1e150))
    with pytest.raises(ValueError, match="finite"):
        initial_guess(mve_model(prob), np.full((prob.n_unknown, 3), np.nan))
    # A result whose energy is not finite is a failure, never a convergence (LAP's one solve too).
    from gttjax import models
    from gttjax.models import solve_lap

    lap = solve_lap(prob)
    assert lap.converged and np.isfinite(lap.energy)
    real_solve = models.DirichletLeastSquares.solve
    monkeypatch.setattr(models.DirichletLeastSquares, "solve", lambda self, *a: real_solve(self, *a) * np.nan)
    broken = solve_lap(prob)
    assert not broken.converged and broken.reason == "non_finite"
    monkeypatch.undo()
    # --max-iterations 0 is a clear error naming the option, for every method.
    for method in ("ncc", "mve", "lap"):
        code = main(_cli_transfer(tmp_path, "-o", str(tmp_path / "o.ply"), "--method", method,
                                  "--max-iterations", "0"))
        assert code == 2 and "max_iterations must be >= 1" in capsys.readouterr().err


def test_a_thousandfold_spike_is_flagged_not_passed(spot):
    V, F, patch = spot
    spike = np.zeros((32, 32))
    spike[16, 16] = 1.0
    from gttjax.pipeline.transfer import QualityWarning

    with pytest.warns(QualityWarning):
        result = transfer((V, F), patch, spike, height=50.0)  # 1000x the default relief
    assert not result.quality["ok"]
    # Whatever the solve makes of it (a face or two folds with one factorisation backend and
    # none with the other), a relief beyond the base's own size is named.
    assert any("more than the base's own size" in p for p in result.quality["problems"]), result.quality["problems"]
    with pytest.raises(gttjax.errors.QualityError):
        result.raise_if_bad()


# ------------------------------------------------------------------ typed errors
@pytest.mark.parametrize("kwargs, message", [
    (dict(rate="20"), "rate must be a real number"),
    (dict(rate=100), "rate must be < 100"),
    (dict(seed=1.5), "seed must be an integer"),
    (dict(seed=-1), "seed must be >= 0"),
    (dict(method=3), "method must be one of"),
    (dict(lam=-1.0), "lam must be >= 0"),
    (dict(lam=float("nan")), "lam must be finite"),
    (dict(height=[1]), "height must be a real number"),
    (dict(resolution=64.0), "resolution must be an integer"),
    (dict(footprint="round"), "footprint must be one of"),
    (dict(falloff=2.0), "falloff must be <= 1"),
    (dict(max_iterations=0), "max_iterations must be >= 1"),
    (dict(tol=0.0), "tol must be > 0"),
    (dict(start=True), "start must be"),
    (dict(progress="yes"), "progress must be callable"),
])
def test_wrong_argument_types_and_values_name_the_argument(spot, kwargs, message):
    V, F, patch = spot
    with _quick(), pytest.raises(ArgumentError, match=message):
        transfer((V, F), patch, bumpy_heights(16), **kwargs)


def test_other_entry_points_name_their_arguments(grid):
    V, F = grid
    with pytest.raises(ArgumentError, match="radius must be a real number"):
        geodesic_disk_patch(V, F, 40, "wide")
    with pytest.raises(ArgumentError, match="radius must be > 0"):
        geodesic_disk_patch(V, F, 40, -1.0)
    from gttjax.differentiable import transfer_solve, transfer_topology

    P = cylinder_problem(10)
    topo = transfer_topology(P.F_source, len(P.V_source), P.fixed_ids, P.handle_ids)
    ok = (topo, P.V_source, P.fixed_positions, P.handle_targets)
    with pytest.raises(ArgumentError, match="lam must be a finite number >= 0"):
        transfer_solve(*ok, -1.0)
    with pytest.raises(ArgumentError, match="lam must be a finite number >= 0"):
        transfer_solve(*ok, float("nan"))
    with pytest.raises(ArgumentError, match="fixed_positions must have"):
        transfer_solve(topo, P.V_source, P.fixed_positions[:-3], P.handle_targets, 1.0)
    with pytest.raises(ArgumentError, match="method must be one of"):
        transfer_solve(*ok, 1.0, method="fem")
    with pytest.raises(ArgumentError, match="topo must come from transfer_topology"):
        transfer_solve(None, P.V_source, P.fixed_positions, P.handle_targets, 1.0)
    with pytest.raises(ArgumentError, match="handle_ids"):
        transfer_topology(P.F_source, len(P.V_source), P.fixed_ids, [-1])
    with pytest.raises(ArgumentError, match="n_vertices must be an integer"):
        transfer_topology(P.F_source, float(len(P.V_source)), P.fixed_ids, P.handle_ids)


def test_every_error_is_a_library_error():
    # One family to catch: GTTError; argument problems are also ValueErrors.
    for cls in (ArgumentError, PatchError, TextureError, MeshValidationError, ResourceError):
        assert issubclass(cls, GTTError)
    assert issubclass(ArgumentError, ValueError) and issubclass(ResourceError, MemoryError)
