"""The relief mesh: closed 2-manifold on awkward maps, volume, vertical error, dimensions, files."""

import io
import math
import zipfile

import manifold3d
import numpy as np
import pytest
import trimesh

import profiles
from fab import mesh as M
from fab.outputs import OutputSet
from fab.raster import rasterize
from fab.solid import make_solid
from tests.conftest import assert_one_line_error, run_fab

UM2 = profiles.load_printer("ultimaker2")
EPS = M.default_max_error_mm(UM2)


def _smooth(rows, cols, seed=1, noise=0.01):
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:rows, 0:cols] / max(rows, cols)
    r = 0.5 + 0.25 * np.sin(9 * x + 2) * np.cos(7 * y) + 0.2 * np.exp(-((x - 0.5) ** 2 + (y - 0.4) ** 2) * 30)
    return np.clip(r + noise * rng.standard_normal((rows, cols)), 0, 1)


def _maps():
    flat = np.full((40, 60), 0.3)
    spike = np.zeros((41, 61))
    spike[20, 30] = 1.0
    cliffs = np.zeros((50, 70))
    cliffs[:, 35:] = 1.0
    cliffs[10:20, 5:15] = 1.0
    nan_regions = _smooth(60, 80)
    nan_regions[10:30, 20:50] = np.nan
    nan_regions[:5, :] = np.nan
    nan_regions[45:, 70:] = np.nan
    strips = np.zeros((50, 70))
    strips[:, 10] = 1.0
    strips[25, :] = 0.7
    strips[5:45, 60] = 1.0
    return {"flat": flat, "spike": spike, "cliffs": cliffs, "nan-regions": nan_regions, "1-px strips": strips}


def _independent_checks(mesh: M.Mesh, genus: int = 0):
    """A second opinion on the final mesh, from the libraries rather than from fab.mesh."""
    m = manifold3d.Manifold(manifold3d.Mesh64(vert_properties=mesh.vertices.astype(np.float64),
                                              tri_verts=mesh.triangles.astype(np.uint64)))
    assert m.status() == manifold3d.Error.NoError
    assert m.genus() == genus
    tm = mesh.to_trimesh()
    assert tm.is_watertight and tm.is_winding_consistent and tm.is_volume
    assert tm.euler_number == 2 - 2 * genus
    assert math.isclose(tm.volume, mesh.volume_mm3, rel_tol=1e-9)


def _integral_mm3(solid):
    """Volume under the bilinear heightfield (exact for bilinear cells)."""
    t = solid.top_mm
    return solid.pitch_mm ** 2 * float((t[:-1, :-1] + t[1:, :-1] + t[:-1, 1:] + t[1:, 1:]).sum()) / 4


def _volume_tolerance_mm3(solid, eps):
    """eps over the area, plus how far any triangulation of a cell may differ from the bilinear cell
    (|a + c - b - d| / 12 of the cell's area)."""
    t = solid.top_mm
    twist = np.abs(t[:-1, :-1] + t[1:, 1:] - t[1:, :-1] - t[:-1, 1:]).sum() / 12
    return eps * solid.width_mm * solid.depth_mm + solid.pitch_mm ** 2 * float(twist)


@pytest.mark.parametrize("name", list(_maps()))
def test_awkward_maps_give_closed_solids_of_the_right_size_and_volume(name):
    relief = _maps()[name]
    solid = make_solid(relief, UM2, width_mm=relief.shape[1] - 1, pitch_mm=1.0, relief_mm=3.0, base_mm=2.0)
    assert solid.pitch_mm == 1.0  # 1 node per pixel: the strips and the spike survive
    mesh = M.relief_mesh(solid, EPS)
    _independent_checks(mesh)
    lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    assert np.allclose(lo, 0, atol=0.01)
    assert np.allclose(hi, [solid.width_mm, solid.depth_mm, solid.height_mm], atol=0.01)
    assert abs(mesh.volume_mm3 - _integral_mm3(solid)) <= _volume_tolerance_mm3(solid, EPS)
    if name == "flat":
        assert len(mesh.triangles) == 12  # a box: nothing to refine
    if name in ("spike", "1-px strips", "cliffs"):
        assert hi[2] == pytest.approx(5.0)


def test_requested_outer_dimensions_within_a_hundredth():
    solid = make_solid(_smooth(300, 400), UM2, width_mm=87.3, relief_mm=2.5, base_mm=1.2)
    mesh = M.relief_mesh(solid, EPS)
    extent = mesh.vertices.max(axis=0) - mesh.vertices.min(axis=0)
    assert abs(extent[0] - 87.3) <= 0.01
    assert abs(extent[1] - 87.3 * 299 / 399) <= solid.pitch_mm / 2 + 0.01  # the aspect, to the grid
    assert abs(extent[2] - (1.2 + 2.5 * float(np.max(_smooth(300, 400))))) <= 0.05
    assert abs(extent[2] - solid.height_mm) <= 0.01


def _top_height_reference(vertices, triangles, points_xy):
    """Slow and plain: for each point, the highest upward-facing triangle above it."""
    a, b, c = (vertices[triangles[:, i]] for i in range(3))
    up = np.cross(b - a, c - a)[:, 2] > 1e-12
    a, b, c = a[up], b[up], c[up]
    out = []
    for x, y in points_xy:
        det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
        u = ((x - a[:, 0]) * (c[:, 1] - a[:, 1]) - (y - a[:, 1]) * (c[:, 0] - a[:, 0])) / det
        v = ((b[:, 0] - a[:, 0]) * (y - a[:, 1]) - (b[:, 1] - a[:, 1]) * (x - a[:, 0])) / det
        inside = (u >= -1e-9) & (v >= -1e-9) & (u + v <= 1 + 1e-9)
        z = a[:, 2] + u * (b[:, 2] - a[:, 2]) + v * (c[:, 2] - a[:, 2])
        out.append(z[inside].max())
    return np.array(out)


def test_sampled_vertical_deviation_stays_within_the_bound(tmp_path):
    relief = _smooth(120, 160, seed=4, noise=0.0)
    solid = make_solid(relief, UM2, width_mm=40)
    bound = 0.02
    top_v, top_t = M.top_surface(solid, bound)
    assert len(top_t) < 0.5 * 2 * (solid.rows - 1) * (solid.cols - 1)  # adaptive, not the grid
    err = M.max_vertical_error_mm(top_v, top_t, solid)
    assert err <= bound + 1e-9
    # the written file, read back, checked at sampled nodes by the plain reference
    mesh = M.relief_mesh(solid, bound)
    with OutputSet(tmp_path) as out:
        M.write_mesh(mesh, out, "r.stl")
    back = trimesh.load(tmp_path / "r.stl")
    rng = np.random.default_rng(0)
    r = rng.integers(0, solid.rows, 300)
    c = rng.integers(0, solid.cols, 300)
    x, y = solid.node_xy_mm()
    z = _top_height_reference(np.asarray(back.vertices, float), np.asarray(back.faces), np.column_stack([x[c], y[r]]))
    assert np.max(np.abs(z - solid.top_mm[r, c])) <= bound + 1e-5  # STL stores float32


def test_rasterized_surface_matches_the_plain_reference():
    rng = np.random.default_rng(7)
    pts = rng.random((30, 2)) * [40, 30]
    pts = np.concatenate([pts, [[0, 0], [40, 0], [40, 30], [0, 30]]])
    from scipy.spatial import Delaunay

    tri = Delaunay(pts).simplices
    z = rng.random(len(pts))
    vertices = np.column_stack([pts, z])
    got = rasterize(pts, z, tri, (31, 41))
    yy, xx = np.mgrid[0:31, 0:41]
    want = _top_height_reference(vertices, tri, np.column_stack([xx.ravel(), yy.ravel()])).reshape(31, 41)
    assert np.allclose(got, want, atol=1e-9)


def test_grid_mesh_is_the_exact_reference():
    solid = make_solid(_smooth(40, 50), UM2, width_mm=49, pitch_mm=1.0)
    grid = M.grid_mesh(solid)
    _independent_checks(grid)
    v, t = M.grid_top_surface(solid)
    assert M.max_vertical_error_mm(v, t, solid) < 1e-12
    adaptive = M.relief_mesh(solid, EPS)
    assert len(adaptive.triangles) <= len(grid.triangles)
    assert abs(grid.volume_mm3 - _integral_mm3(solid)) <= _volume_tolerance_mm3(solid, 0)


@pytest.mark.parametrize("frame_w, hole_d, in_frame", [(6.0, 3.0, True), (0.0, 4.0, False), (2.0, 5.0, False), (4.0, 0.0, None)])
def test_frame_and_hole_are_closed_and_have_the_volume_of_their_shapes(frame_w, hole_d, in_frame):
    solid = make_solid(np.zeros((81, 121)), UM2, width_mm=60, relief_mm=3, base_mm=2,
                       frame_width_mm=frame_w, frame_height_mm=4.0 if frame_w else 0, hole_diameter_mm=hole_d)
    mesh = M.relief_mesh(solid, EPS)
    _independent_checks(mesh, genus=1 if hole_d else 0)
    w, d = solid.width_mm, solid.depth_mm
    expected = w * d * 2.0
    if frame_w:
        expected += (w * d - (w - 2 * frame_w) * (d - 2 * frame_w)) * 4.0
    if hole_d:
        hole = solid.holes[0]
        n = M.circle_segments(hole.radius_mm, EPS)
        polygon_area = n / 2 * hole.radius_mm ** 2 * math.sin(2 * math.pi / n)
        assert (hole.center_y_mm > d - frame_w) == in_frame
        expected -= polygon_area * (6.0 if in_frame else 2.0)
    assert mesh.volume_mm3 == pytest.approx(expected, rel=1e-6)
    hi = mesh.vertices.max(axis=0)
    assert np.allclose(hi, [w, d, 6.0 if frame_w else 2.0], atol=0.01)


def test_frame_and_hole_on_a_textured_relief():
    solid = make_solid(_smooth(200, 300, noise=0.0), UM2, width_mm=80, frame_width_mm=5, frame_height_mm=4, hole_diameter_mm=4)
    mesh = M.relief_mesh(solid, EPS)
    _independent_checks(mesh, genus=1)
    # against the reference: the same solid with the grid as its top
    grid = M.grid_mesh(solid, EPS)
    _independent_checks(grid, genus=1)
    assert len(mesh.triangles) < 0.5 * len(grid.triangles)
    assert abs(mesh.volume_mm3 - grid.volume_mm3) <= EPS * solid.width_mm * solid.depth_mm
    assert np.allclose(mesh.vertices.min(axis=0), grid.vertices.min(axis=0), atol=1e-9)
    assert np.allclose(mesh.vertices.max(axis=0), grid.vertices.max(axis=0), atol=1e-9)


def test_stl_3mf_obj_read_back(tmp_path):
    solid = make_solid(_smooth(60, 90), UM2, width_mm=30, hole_diameter_mm=3)
    mesh = M.relief_mesh(solid, EPS)
    with OutputSet(tmp_path) as out:
        for name in ("r.stl", "r.3mf", "r.obj"):
            M.write_mesh(mesh, out, name)
    assert (tmp_path / "r.stl").read_bytes()[:5] != b"solid"  # binary STL
    assert len((tmp_path / "r.stl").read_bytes()) == 84 + 50 * len(mesh.triangles)
    model = zipfile.ZipFile(io.BytesIO((tmp_path / "r.3mf").read_bytes())).read("3D/3dmodel.model")
    assert b'unit="millimeter"' in model
    for name in ("r.stl", "r.3mf", "r.obj"):
        back = trimesh.load(tmp_path / name, force="mesh")
        assert back.is_volume, name
        assert len(back.faces) == len(mesh.triangles), name
        assert back.volume == pytest.approx(mesh.volume_mm3, rel=1e-5), name
        assert np.allclose(back.bounds, [[0, 0, 0], mesh.vertices.max(axis=0)], atol=1e-3), name
    assert not list(tmp_path.glob(".*partial*"))


def test_fab_mesh_writes_mesh_and_preview(tmp_path):
    import cv2

    relief = (_smooth(150, 200) * 65535).astype(np.uint16)
    cv2.imwrite(str(tmp_path / "relief.png"), relief)
    result = run_fab("mesh", tmp_path / "relief.png", "-o", tmp_path / "relief.stl", "-o", tmp_path / "relief.3mf",
                     "--profile", "ultimaker2_go", "--width-mm", "80", "--relief-mm", "2", "--base-mm", "1.5",
                     "--frame-mm", "4,3", "--hole-mm", "4")
    assert result.returncode == 0, result.stderr
    assert "80.00 ×" in result.stdout
    back = trimesh.load(tmp_path / "relief.stl")
    assert back.is_volume and abs(back.bounds[1][0] - 80) <= 0.01
    preview = cv2.imread(str(tmp_path / "relief.preview.png"))
    assert preview is not None and preview.shape[1] == 1200
    # the render shows the object: plenty of pixels differ from the background, and they vary
    assert (np.abs(preview.astype(int) - [242, 244, 246]).sum(axis=2) > 30).mean() > 0.2
    assert preview.std() > 20


def test_fab_mesh_fit_and_warning(tmp_path):
    import cv2

    cv2.imwrite(str(tmp_path / "relief.png"), (_smooth(60, 80) * 255).astype(np.uint8))
    result = run_fab("mesh", tmp_path / "relief.png", "-o", tmp_path / "r.obj", "--profile", "ultimaker2_go",
                     "--fit", "--relief-mm", "0.5", "--layer-mm", "0.1")
    assert result.returncode == 0, result.stderr
    assert "100.00 ×" in result.stdout  # 120 mm bed less 2 × 10 mm
    assert "warning: relief spans only" in result.stderr


def test_fab_mesh_bad_input_is_one_line_and_writes_nothing(tmp_path):
    import cv2

    cv2.imwrite(str(tmp_path / "relief.png"), (_smooth(60, 80) * 255).astype(np.uint8))
    out = tmp_path / "out"
    result = run_fab("mesh", tmp_path / "relief.png", "-o", out / "r.stl", "--profile", "ultimaker2_go", "--width-mm", "150")
    assert_one_line_error(result, "30.00 mm too large on X", "Ultimaker 2 Go")
    assert not out.exists() or not any(out.iterdir())
    assert_one_line_error(run_fab("mesh", tmp_path / "missing.png", "-o", out / "r.stl"), "missing.png", "no such file")
    assert_one_line_error(run_fab("mesh", tmp_path / "relief.png", "-o", out / "r.ply"), "r.ply", "unknown mesh format")
    assert_one_line_error(run_fab("mesh", tmp_path / "relief.png", "-o", out / "r.stl", "--frame-mm", "5"), "--frame-mm")
    (tmp_path / "junk.png").write_bytes(b"not a png")
    assert_one_line_error(run_fab("mesh", tmp_path / "junk.png", "-o", out / "r.stl"), "junk.png", "cannot be read")
    assert_one_line_error(run_fab("mesh", tmp_path / "relief.png", "-o", out / "r.stl", "--set", "machine.nozzle_mm=0.6"),
                          "nozzle_options_mm")
    assert not out.exists() or not any(out.iterdir())


def test_demo_mesh_stage_writes_mesh_and_preview(tmp_path):
    from types import SimpleNamespace

    import cv2

    from fab.demo import mesh_stage

    solid, written = mesh_stage(SimpleNamespace(final=_smooth(100, 150).astype(np.float32)), tmp_path)
    assert sorted(p.name for p in written) == ["relief.3mf", "relief.preview.png", "relief.stl"]
    back = trimesh.load(tmp_path / "relief.stl")
    assert back.is_volume and np.allclose(back.bounds[1][:2], [solid.width_mm, solid.depth_mm], atol=0.01)
    assert solid.width_mm == pytest.approx(100.0)
    assert cv2.imread(str(tmp_path / "relief.preview.png")) is not None


def test_z_order_is_the_same_mesh_and_broken_meshes_are_refused():
    solid = make_solid(_smooth(30, 40), UM2, width_mm=39.0, pitch_mm=1.0, relief_mm=3.0, base_mm=2.0)
    v, t = M.close_top(solid, *M.top_surface(solid, EPS))
    zv, zt = M._z_order(v, t, solid.pitch_mm)
    # same triangles, each with its corners in the same (oriented) cyclic order
    def oriented(vv, tt):
        corners = vv[tt.astype(np.int64)]  # (M, 3 corners, xyz)
        first = np.lexsort(corners.transpose(2, 0, 1)[::-1], axis=1)[:, 0]  # start at the smallest corner
        rolled = np.stack([np.roll(c, -k, axis=0) for c, k in zip(corners, first)])
        return sorted(map(tuple, rolled.reshape(len(tt), 9).round(9)))
    assert oriented(zv, zt) == oriented(v, t)
    assert not np.array_equal(zv, v)  # it did reorder
    codes = [int(M._spread_bits(np.array([c], np.uint64))[0]) | int(M._spread_bits(np.array([r], np.uint64))[0]) << 1
             for c, r in np.rint(zv[:, :2] / solid.pitch_mm).astype(int)]
    assert codes == sorted(codes)
    with pytest.raises(RuntimeError, match="manifold3d"):
        M._manifold(v, t[1:], solid.pitch_mm, "holed")
    inside_out = M._manifold(v, t[:, ::-1], solid.pitch_mm, "inside-out")
    with pytest.raises(RuntimeError):
        M.checked_mesh(inside_out, "inside-out")
