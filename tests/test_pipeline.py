"""Algorithm 1 end to end on real meshes and primitives (issue: the GTT pipeline)."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import trimesh

import gttjax
from gttjax.errors import PatchError, TextureError
from gttjax.examples import bumpy_heights
from gttjax.geometry import geodesic_disk_patch, patch_from_faces
from gttjax.metrics import hausdorff_surfaces, point_to_surface
from gttjax.pipeline import heightmap_texture, mesh_texture, transfer

from .conftest import load

# Quality (folds, self-intersections) is asserted by the tests named for it below and in
# test_quality.py; the other tests check other properties of outputs that may fail it.
pytestmark = pytest.mark.filterwarnings("ignore::gttjax.pipeline.transfer.QualityWarning")

def _tube():
    cyl = trimesh.creation.cylinder(radius=1.0, height=3.0, sections=48)
    V, F = trimesh.remesh.subdivide_to_size(cyl.vertices, cyl.faces, max_edge=0.15)
    m = trimesh.Trimesh(V, F)
    m.merge_vertices()
    return np.asarray(m.vertices), np.asarray(m.faces)


def _primitive(name):
    if name == "sphere":
        m = trimesh.creation.icosphere(subdivisions=4)
    elif name == "torus":
        m = trimesh.creation.torus(major_radius=2.0, minor_radius=0.7, major_sections=64, minor_sections=32)
    else:
        return _tube()
    return np.asarray(m.vertices), np.asarray(m.faces)


# (mesh, patch centre: a point, or a direction whose extreme vertex is the centre, or None for
# the vertex farthest from the mesh's own boundary; geodesic radius as a fraction of the size)
CASES = {
    "spot": ("spot.obj", (0.37, -0.15, 0.30), 0.2),
    "bunny": ("bunny.off", ("extreme", (0.0, 0.0, 1.0)), 0.2),
    "teddy": ("teddy.obj", ("extreme", (0.0, 0.0, 1.0)), 0.2),
    "fertility": ("fertility.off", ("extreme", (0.0, 0.0, 1.0)), 0.08),
    "camelhead": ("camelhead.off", None, 0.15),
    "sphere": ("sphere", (0.0, 0.0, 1.0), 0.3),
    "cylinder": ("cylinder", (1.0, 0.0, 0.0), 0.2),
    "torus": ("torus", (2.7, 0.0, 0.0), 0.2),
}


@functools.lru_cache(maxsize=None)
def _case(key):
    name, centre, frac = CASES[key]
    V, F = load(name) if "." in name else gttjax.validate_mesh(*_primitive(name))
    size = float(np.ptp(V, axis=0).max())
    if centre is None:
        (loop,) = gttjax.build_one_rings(F, len(V)).boundary_loops
        centre = V[np.argmax(np.min(np.linalg.norm(V[:, None] - V[loop][None], axis=2), axis=1))]
    elif centre[0] == "extreme":
        centre = V[np.argmax(V @ np.asarray(centre[1]))]
    patch = geodesic_disk_patch(V, F, np.asarray(centre, dtype=float), frac * size)
    return V, F, patch


@functools.lru_cache(maxsize=None)
def _flat(key, method):
    V, F, patch = _case(key)
    return transfer((V, F), patch, np.zeros((48, 48)), method=method)


def _assert_output_properties(V, F, patch, result):
    out_V, out_F = result.vertices, result.faces
    base_ids = result.base_index
    # Base vertices outside the patch: present and unchanged bit for bit.
    outside = np.setdiff1d(np.arange(len(V)), patch.vertex_ids[patch.interior])
    kept = base_ids[base_ids >= 0]
    assert np.isin(outside, kept).all()
    pos = {int(b): i for i, b in enumerate(base_ids) if b >= 0}
    rows = np.array([pos[int(b)] for b in outside])
    assert np.array_equal(out_V[rows], V[outside])
    # A valid mesh: triangles, every vertex used, no duplicate vertex positions, manifold and
    # consistently oriented (validate_mesh checks all of that and raises otherwise).
    gttjax.validate_mesh(out_V, out_F)
    assert np.unique(out_V, axis=0).shape[0] == out_V.shape[0]
    base_closed = gttjax.build_one_rings(F, len(V)).boundary_loops == ()
    mesh = trimesh.Trimesh(out_V, out_F, process=False)
    assert mesh.is_watertight == base_closed
    assert result.report["watertight"] == mesh.is_watertight  # the report's, without trimesh's pass
    if base_closed:
        assert mesh.is_winding_consistent


def _sagitta(V, patch):
    """How far the patch bulges out of its boundary's best-fit plane."""
    B = V[patch.vertex_ids[patch.boundary]]
    c = B.mean(axis=0)
    normal = np.linalg.svd(B - c)[2][2]
    return np.abs((V[patch.vertex_ids] - c) @ normal).max()


# (The cylinder's patch boundary, edges 25x apart in length over 183 vertices, was refused
# by the footprint's grading until its rebuild widened the last ring too.)
@pytest.mark.parametrize("key", CASES)
def test_flat_texture_does_not_fold_or_self_intersect(key):
    q = _flat(key, "mve").report["quality"]
    assert q["flipped_faces"] == 0 and q["self_intersections"] == 0, q["problems"]


@pytest.mark.parametrize("key", CASES)
def test_flat_texture_reproduces_the_patch(key):
    V, F, patch = _case(key)
    result = _flat(key, "mve")
    assert result.report["converged"]
    _assert_output_properties(V, F, patch, result)
    assert patch.n_vertices >= 60
    tV, tF = _texture_part(result)
    dist = hausdorff_surfaces(V[patch.vertex_ids], patch.faces, tV, tF, n_points=4000)
    diameter = np.ptp(V[patch.vertex_ids], axis=0).max()
    # The bound. A flat texture encoded as it is (the paper) spans the patch like a membrane
    # pinned at the handles and misses it by up to a fifth of the patch's sagitta s (its
    # bulge out of the boundary's plane); encoded bent onto the base (the default) it must
    # lie on the patch: the symmetric point-to-surface Hausdorff distance under 0.2 s
    # (measured: 0.01-0.15 s, against 0.03-0.2 s unbent; the worst is the coarsest patch) and
    # under 8% of the diameter. On the finely meshed primitives it must be nearly exact:
    # under 1% of d.
    assert dist < 0.2 * _sagitta(V, patch)
    assert dist < 0.08 * diameter
    if key in ("sphere", "cylinder"):
        assert dist < 0.01 * diameter


def test_bent_encoding_follows_a_curved_patch_closer_than_the_flat_one():
    # The torus's outer equator: curved both ways. Bent onto the base, the flat texture lies
    # on the patch (measured Hausdorff 0.5% of the diameter); encoded flat, as the paper
    # does, it sags between the handles (1.5%).
    # The encoding's own effect, with the patch's handles alone (texture_rate=0): the default
    # texture handles hold a flat texture on the patch either way.
    V, F, patch = _case("torus")
    dist = {}
    for bend in (True, False):
        result = transfer((V, F), patch, np.zeros((48, 48)), bend=bend, texture_rate=0)
        assert result.report["converged"]
        dist[bend] = hausdorff_surfaces(V[patch.vertex_ids], patch.faces, *_texture_part(result), n_points=4000)
    assert dist[True] < 0.5 * dist[False]
    assert dist[True] < 0.01 * np.ptp(V[patch.vertex_ids], axis=0).max()


def _texture_part(result):
    # The output's last len(problem.faces) faces are the texture's, including any with all three
    # corners on the seam (a sharp corner of the outline), which have no texture vertex.
    faces = result.faces[len(result.faces) - len(result.problem.faces):]
    used, inv = np.unique(faces, return_inverse=True)
    return result.vertices[used], inv.reshape(-1, 3)


@pytest.mark.parametrize("method", ["ncc", "lap"])
@pytest.mark.parametrize("key", ["spot", "sphere"])
def test_linear_methods_give_valid_meshes(key, method):
    V, F, patch = _case(key)
    result = _flat(key, method)
    _assert_output_properties(V, F, patch, result)
    tV, tF = _texture_part(result)
    assert hausdorff_surfaces(V[patch.vertex_ids], patch.faces, tV, tF, n_points=4000) < 0.3 * _sagitta(V, patch)


def test_relief_is_transferred_along_the_normal():
    V, F, patch = _case("sphere")
    h = bumpy_heights(40, amplitude=1.0, seed=2)
    result = transfer((V, F), patch, h, height=0.05)
    tex = np.flatnonzero(result.base_index < 0)
    # On the unit sphere the radial offset is the relief: it must span about the requested
    # relief (5% of the patch's diameter, boundary length / π).
    radial = np.linalg.norm(result.vertices[tex], axis=1) - 1.0
    relief = result.quality["relief_requested"]
    assert 0.5 * relief < radial.max() - radial.min() < 1.5 * relief


def test_same_seed_same_mesh_and_other_seed_other_handles():
    V, F, patch = _case("bunny")
    h = bumpy_heights(24, amplitude=1.0, seed=1)
    a = transfer((V, F), patch, h, seed=3)
    b = transfer((V, F), patch, h, seed=3)
    c = transfer((V, F), patch, h, seed=4)
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    assert not np.array_equal(a.vertices, c.vertices)


def test_detail_mesh_texture_three_peaks():
    V, F, patch = _case("spot")
    tex = mesh_texture(*load("three_peaks.off"))
    result = transfer((V, F), patch, tex)
    assert result.report["texture_kind"] == "mesh" and result.report["converged"]
    _assert_output_properties(V, F, patch, result)
    # The peaks stand out of the base surface: relief comparable to the texture's own.
    tV = result.vertices[result.base_index < 0]
    out = point_to_surface(tV, V, F)
    Vt = tex.V
    own = np.ptp(Vt, axis=0).min() / np.ptp(Vt, axis=0).max()  # the detail's relative height
    assert out.max() > 0.2 * own * np.ptp(V[patch.vertex_ids], axis=0).max()
    # The fold guard works for detail meshes too (their offsets from their boundary's plane):
    # the paper's energy alone folds dozens of faces here (measured 80 on the 96² benchmark).
    assert result.report["fold_guard"]["enabled"] and result.quality["flipped_faces"] == 0
    # Its boundary has 141 vertices, the patch's 44: fans across the refined boundary edges had
    # base-side seam angles down to 7.1° (7 faces under 10°); the rebuilt seam band has none.
    assert result.quality["seam_faces_below_10deg"] == 0 and result.quality["seam_min_angle"] >= 10.0
    assert result.quality["ok"], result.quality["problems"]
    # On the texture's side, the seam relaxation (default) flips and smooths the first rings:
    # its smallest angle there was 3.3° before (squeezed by the patch boundary's corners).
    assert result.report["seam_relaxation"]["moved_vertices"] > 0
    assert result.quality["texture_seam_min_angle"] > 5.0


def test_height_map_too_coarse_for_the_patch_boundary_is_refused():
    # One texture boundary vertex per patch boundary vertex: a 7x7 map cannot grade from a
    # boundary of dozens of vertices to its pixel grid, and says so instead of folding.
    V, F, patch = _case("camelhead")
    assert patch.boundary.size > 4 * 7 - 4
    with pytest.raises(TextureError, match="too coarse"):
        transfer((V, F), patch, np.zeros((7, 7)), rate=20)


def test_texture_boundary_matches_the_patch_boundary_and_the_base_is_not_split():
    V, F, patch = _case("spot")
    result = _flat("spot", "mve")
    assert result.report["refined_boundary"] == patch.boundary.size
    # Every output vertex is a base vertex or a texture interior vertex: nothing was inserted.
    assert result.report["output_vertices"] == len(V) - patch.interior.size + (
        result.report["texture_vertices"] - patch.boundary.size)


def test_patch_errors():
    V, F = load("bunny.off")
    with pytest.raises(PatchError, match="whole closed surface"):
        patch_from_faces(F, np.arange(len(F)))
    far = np.array([0, len(F) - 1])
    with pytest.raises(PatchError, match="not connected"):
        patch_from_faces(F, far)
    ring = geodesic_disk_patch(V, F, 10, 0.2 * np.ptp(V, axis=0).max())
    inner = geodesic_disk_patch(V, F, 10, 0.05 * np.ptp(V, axis=0).max())
    annulus = np.setdiff1d(ring.face_ids, inner.face_ids)
    with pytest.raises(PatchError, match="2 boundary loops"):
        patch_from_faces(F, annulus)
    with pytest.raises(PatchError, match="no interior vertex"):
        patch_from_faces(F, [0])


def test_patch_with_a_handle_is_rejected():
    V, F = load("fertility.off")
    all_faces = np.arange(len(F))
    # The whole genus-4 surface minus one small disk: one boundary loop, but handles remain.
    hole = geodesic_disk_patch(V, F, 0, 0.05 * np.ptp(V, axis=0).max()).face_ids
    with pytest.raises(PatchError, match="handle"):
        patch_from_faces(F, np.setdiff1d(all_faces, hole))


def test_a_geodesic_disk_round_a_handle_says_up_to_which_radius_it_is_a_disk():
    # Fertility (genus 4), random_patches.py's disk at vertex 3147: at 30% of the mesh's size it
    # reaches round a handle (3 boundary loops). The error names the largest radius found at
    # which the disk is one, and that radius gives a disk.
    import re

    V, F = load("fertility.off")
    with pytest.raises(PatchError, match="3 boundary loops") as info:
        geodesic_disk_patch(V, F, 3147, 0.298 * np.ptp(V, axis=0).max())
    best = float(re.search(r"it is a disk up to radius ([0-9.e+-]+)", str(info.value)).group(1))
    assert 0.5 * 0.298 * np.ptp(V, axis=0).max() < best < 0.298 * np.ptp(V, axis=0).max()
    patch = geodesic_disk_patch(V, F, 3147, best)
    assert patch.boundary.size > 0 and patch.n_vertices > 100


def test_texture_errors(tmp_path):
    with pytest.raises(TextureError, match="NaN"):
        heightmap_texture(np.full((5, 5), np.nan))
    with pytest.raises(TextureError, match="at least 3x3"):
        heightmap_texture(np.zeros((2, 5)))
    with pytest.raises(TextureError, match="boundary loop"):
        mesh_texture(*load("teddy.obj"))  # closed
    with pytest.raises(gttjax.errors.MeshIOError, match="not found"):
        gttjax.pipeline.load_texture(tmp_path / "missing.png")


def test_image_textures_8_and_16_bit_and_colour(tmp_path):
    from PIL import Image

    h = (bumpy_heights(20, 1.0, seed=4) + 1.0) / 2.0
    Image.fromarray((h * 255).astype(np.uint8)).save(tmp_path / "h8.png")
    Image.fromarray((h * 65535).astype(np.uint16)).save(tmp_path / "h16.png")
    Image.fromarray(np.stack([(h * 255).astype(np.uint8)] * 3, axis=-1)).save(tmp_path / "rgb.png")
    np.save(tmp_path / "h.npy", h)
    z = {}
    for name in ("h8.png", "h16.png", "rgb.png", "h.npy"):
        t = gttjax.pipeline.load_texture(tmp_path / name, height=0.1, footprint="square")
        # The whole 20x20 grid (square footprint), its relief 0.1 x the footprint's side.
        assert t.V.shape[0] >= 400 and np.isclose(t.V[:, 2].max(), 0.1)
        z[name] = t.V[:, 2]
    # Same picture at every bit depth: heights agree to the 8-bit quantisation step.
    for name in z:
        assert np.abs(z[name] - z["h.npy"]).max() < 0.1 * 2 / 255
    t = gttjax.pipeline.load_texture(tmp_path / "h.npy", resolution=10, footprint="square")
    assert t.heights.shape == (10, 10)


@pytest.mark.parametrize("name, frac", [("bunny.off", 0.1), ("spot.obj", 0.3), ("fertility.off", 0.08)])
def test_geodesic_disk_equals_the_one_from_whole_mesh_geodesics(name, frac):
    # The patch is computed on the faces near the centre only; it must be the same set of
    # faces as from exact geodesics over the whole base (holes filled the same way).
    import igl

    from gttjax.geometry.patch import _fill_holes

    V, F = load(name)
    r = frac * np.ptp(V, axis=0).max()
    source = int(np.argmax(V[:, 2]))
    patch = geodesic_disk_patch(V, F, source, r, smooth=False)
    d = np.asarray(igl.exact_geodesic(V, F, np.array([source]), np.array([], dtype=np.int64),
                                      np.arange(len(V)), np.array([], dtype=np.int64))).ravel()
    faces = np.flatnonzero((d <= r)[F].all(axis=1))
    comp = gttjax.geometry.patch._face_components(F[faces])
    faces = faces[comp == comp[np.flatnonzero((F[faces] == source).any(axis=1))[0]]]
    assert np.array_equal(patch.face_ids, np.unique(_fill_holes(F, faces)))


@pytest.mark.parametrize("name, where", [("bunny.off", "top"), ("spot.obj", "top"), ("spot.obj", "in a face")])
def test_faces_near_the_centre_hold_every_face_reaching_into_the_ball(name, where):
    # The exact geodesics run on these faces: a face with any point in the ball must be among
    # them (sampled densely on every face; "in a face": a ball inside the largest face, which
    # holds none of its corners), and no face whose nearest corner is farther than the radius
    # plus its longest edge.
    from gttjax.geometry.patch import _faces_reaching

    V, F = load(name)
    if where == "top":
        r = 0.1 * np.ptp(V, axis=0).max()
        centre = V[int(np.argmax(V[:, 2]))] + 0.3 * r * np.array([0.6, 0.0, -0.8])
    else:
        big = int(np.argmax(np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)))
        centre = V[F[big]].mean(axis=0)
        r = 0.5 * np.linalg.norm(V[F[big]] - centre, axis=1).min()
    near = _faces_reaching(V, F, centre, r)
    k = 12
    a, b = np.meshgrid(np.arange(k + 1), np.arange(k + 1))
    keep = a + b <= k
    w = np.column_stack([a[keep], b[keep], k - a[keep] - b[keep]]) / k  # barycentric samples
    points = np.einsum("sk,fkd->fsd", w, V[F])
    reaching = np.flatnonzero((np.linalg.norm(points - centre, axis=2) <= r).any(axis=1))
    assert reaching.size and np.isin(reaching, near).all()
    if where != "top":
        assert big in reaching and not (np.linalg.norm(V[F[big]] - centre, axis=1) <= r).any()
    corner = np.linalg.norm(V[F[near]] - centre, axis=2).min(axis=1)
    longest = np.linalg.norm(V[F[near]] - V[F[near][:, [1, 2, 0]]], axis=2).max(axis=1)
    assert np.all(corner <= r + longest * (1 + 1e-12))


def _inside_shares(V, F, patch):
    """At each boundary vertex, the share of its total angle inside the patch."""
    from gttjax.quality import triangle_angles

    total = np.bincount(F.ravel(), np.radians(triangle_angles(V, F)).ravel(), minlength=len(V))
    Fp = F[patch.face_ids]
    inside = np.bincount(Fp.ravel(), np.radians(triangle_angles(V, Fp)).ravel(), minlength=len(V))
    b = patch.vertex_ids[patch.boundary]
    return inside[b] / total[b]


@pytest.mark.parametrize("name, frac, centre", [("bunny.off", 0.2, 3310), ("fertility.off", 0.08, "top")])
def test_geodesic_disk_boundary_has_its_sharpest_corners_evened_out(name, frac, centre):
    # A boundary of whole faces zigzags; at its sharpest corners the glued texture is squeezed
    # into slivers (measured on Fertility: corners of 45° and 322° inside the patch, the
    # texture's smallest seam angle 2.8° with bricks, 10.3° on the smoothed patch).
    V, F = load(name)
    c = int(np.argmax(V[:, 2])) if centre == "top" else centre
    r = frac * np.ptp(V, axis=0).max()
    raw = geodesic_disk_patch(V, F, c, r, smooth=False)
    smooth = geodesic_disk_patch(V, F, c, r)
    s_raw, s = _inside_shares(V, F, raw), _inside_shares(V, F, smooth)
    extreme = lambda x: int(((x < 0.2) | (x > 0.8)).sum())  # noqa: E731
    assert extreme(s_raw) >= 3 and extreme(s) <= 1
    assert s.min() > s_raw.min() and s.max() < s_raw.max()
    # Still a disk around the same centre, a few boundary faces from the geodesic one.
    assert c in smooth.vertex_ids[smooth.interior]
    assert np.setxor1d(raw.face_ids, smooth.face_ids).size <= 0.1 * raw.face_ids.size
    again = gttjax.geometry.smooth_patch_boundary(V, F, smooth, keep_vertex=c)
    assert np.array_equal(again.face_ids, smooth.face_ids)  # a fixed point


def test_a_spike_of_two_faces_leaves_the_patch():
    # A teddy disk whose boundary has a corner of 75° inside the patch at a saddle vertex of
    # 428° (random_patches.py --seed 9's vertex 1253): a share of 0.18, a spike, in a wedge of
    # two faces. The smoothing used to keep it (its test counted the wedge's inner vertex among
    # the two ends), and the texture's faces at that corner, on an 85° concave crease, crossed
    # the base's (measured at 64²: 3 crossing pairs after four relief cuts; without the spike
    # none, and a texture seam of 13.8° against 5.2°).
    V, F = load("teddy.obj")
    r = 0.2351734150096798 * np.ptp(V, axis=0).max()
    raw = geodesic_disk_patch(V, F, 1253, r, smooth=False)
    smooth = geodesic_disk_patch(V, F, 1253, r)
    spike = 924
    on_raw = raw.vertex_ids[raw.boundary]
    assert spike in on_raw and _inside_shares(V, F, raw)[list(on_raw).index(spike)] < 0.2
    assert np.isin(raw.face_ids, np.flatnonzero((F == spike).any(axis=1))).sum() == 2
    assert spike not in smooth.vertex_ids
    assert 1253 in smooth.vertex_ids[smooth.interior]
    assert np.setxor1d(raw.face_ids, smooth.face_ids).size <= 0.1 * raw.face_ids.size
    # No notch made in its place: the vertices of the wedge keep under 0.8 of their angle inside.
    assert _inside_shares(V, F, smooth).max() <= 0.8


def test_a_height_map_texture_has_no_face_with_three_seam_corners():
    # A bunny disk (random_patches.py's seed 7, vertex 3180) where the patch-shaped outline
    # gave the 64² texture a face with all three corners on the seam: glued to the base's
    # boundary, such a face is fixed by the seam alone (no solve can unfold it). Its edge
    # inside is flipped away, as for detail meshes.
    V, F = load("bunny.off")
    patch = geodesic_disk_patch(V, F, 3180, 0.2606702520442086 * np.ptp(V, axis=0).max())
    from gttjax.cli import data_path
    from gttjax.pipeline.texture import read_heightmap

    gravel = read_heightmap(data_path("gravel_160.png"))
    out = transfer((V, F), patch, gravel, resolution=64, max_iterations=1, fold_guard=False, limit_relief=False)
    assert out.report["outline"] == "patch"
    faces = np.asarray(out.problem.faces)
    n = int(faces.max()) + 1
    (loop,) = gttjax.geometry.boundary_loops(faces, n)
    seam = np.zeros(n, dtype=bool)
    seam[loop] = True
    assert not seam[faces].all(axis=1).any()


def test_heat_geodesic_disk_is_close_to_the_exact_one():
    # The heat method (for large patches) is approximate: measured 2.5-4.5% of the patch's faces
    # differ from the exact disk on Spot, subdivided once and twice; 10% would mean a wrong
    # radius or a wrong source, not the heat method's error.
    import igl

    V, F = load("spot.obj")
    V, F = igl.upsample(V, F, 1)
    centre, r = np.array([0.37, -0.15, 0.30]), 0.35
    exact = geodesic_disk_patch(V, F, centre, r, method="exact")
    heat = geodesic_disk_patch(V, F, centre, r, method="heat")
    differ = np.setxor1d(exact.face_ids, heat.face_ids).size
    assert differ < 0.1 * exact.face_ids.size
    with pytest.raises(PatchError, match="method"):
        geodesic_disk_patch(V, F, centre, r, method="dijkstra")


def test_output_check_is_local_but_catches_a_hole_or_a_fold_at_the_texture():
    from gttjax.errors import GTTError
    from gttjax.pipeline.transfer import _check_output

    result = _flat("spot", "mve")
    F, n = result.faces, len(result.vertices)
    touched = result.correspondence.output_ids
    _check_output(F, n, touched, True)
    last = len(F) - 1  # a texture face
    with pytest.raises(GTTError, match="stitched mesh is not|unreferenced"):
        _check_output(np.delete(F, last, axis=0), n, touched, True)
    flipped = F.copy()
    flipped[last] = flipped[last, ::-1]
    with pytest.raises(gttjax.errors.OrientationError):
        _check_output(flipped, n, touched, True)
