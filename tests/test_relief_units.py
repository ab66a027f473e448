"""Relief sizes in the printer's units (β, γ and the relief height in mm or layers) and the cut-out
relief: its footprint through the PNG's alpha, the mesh and the slicer cutting along one line."""

import cv2
import manifold3d
import numpy as np
import pytest

import profiles
import slicer
from fab import mesh as M
from fab.errors import FabError
from fab.relief.heights import PrintHeights
from fab.relief.params import ReliefParams
from fab.relief.pipeline import compute_relief
from fab.solid import make_solid
from tests.conftest import assert_one_line_error, run_fab

UM2 = profiles.load_printer("ultimaker2")
SMALL = dict(window_px=11, photo_window_px=9, bins=64, reference_width_px=64)


def scene(rows=48, cols=64, seed=0):
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:rows, 0:cols]
    depth = (10.0 + 20.0 * ((xx - 32) ** 2 + (yy - 24) ** 2 < 15**2) + 0.2 * xx).astype(np.float32)
    photo = np.clip(0.5 + 0.3 * np.sin(xx / 2.5) * np.cos(yy / 3.0) + 0.05 * rng.standard_normal((rows, cols)), 0, 1)
    return photo.astype(np.float32), depth


def rise_mm(maps, weight, of, relief_mm):
    """What ``weight``·``of`` rises on the print at full strength, straight from the definition:
    D_final is the blend scaled by its range to ``relief_mm``."""
    p = maps.params
    blend = p.alpha * maps.base.astype(np.float64) + p.beta * maps.contrast + p.gamma * maps.edges
    return weight * relief_mm / float(blend.max() - blend.min())


@pytest.mark.parametrize("relief_mm", [3.0, 5.0])
def test_heights_in_mm_reach_that_height_and_equal_their_unitless_weights(relief_mm):
    photo, depth = scene()
    heights = PrintHeights(relief_mm, 0.1)
    maps = compute_relief(photo, depth, ReliefParams(**SMALL, detail_mm=0.6, edge_mm=-0.25), heights=heights)
    p = maps.params
    assert rise_mm(maps, p.beta, maps.contrast, relief_mm) == pytest.approx(0.6, rel=1e-4)
    assert rise_mm(maps, p.gamma, maps.edges, relief_mm) == pytest.approx(-0.25, rel=1e-4)
    plain = compute_relief(photo, depth, ReliefParams(**SMALL, beta=p.beta, gamma=p.gamma))
    assert np.array_equal(plain.final, maps.final)
    # in layers: the same heights counted in 0.1 mm layers
    layers = compute_relief(photo, depth, ReliefParams(**SMALL, detail_layers=6, edge_layers=-2.5), heights=heights)
    assert np.abs(layers.final - maps.final).max() < 1e-5
    # one spelling in mm, the other unitless: only that one is solved for
    half = compute_relief(photo, depth, ReliefParams(**SMALL, detail_mm=0.6, gamma=0.3), heights=heights)
    assert half.params.gamma == 0.3 and rise_mm(half, half.params.beta, half.contrast, relief_mm) == pytest.approx(0.6, rel=1e-4)


def test_heights_that_cannot_be_reached_or_converted_say_why():
    photo, depth = scene()
    with pytest.raises(FabError, match="layer height"):
        compute_relief(photo, depth, ReliefParams(**SMALL, detail_layers=3), heights=PrintHeights(3.0, None))
    with pytest.raises(FabError, match="more than the whole relief"):
        compute_relief(photo, depth, ReliefParams(**SMALL, detail_mm=3.5), heights=PrintHeights(3.0, 0.1))
    with pytest.raises(FabError, match="cannot be reached"):  # with α = 0 the detail is all the relief there is
        compute_relief(photo, depth, ReliefParams(**SMALL, alpha=0, detail_mm=1.0, gamma=0), heights=PrintHeights(3.0, 0.1))
    with pytest.raises(ValueError, match="not both"):
        ReliefParams(detail_mm=0.5, detail_layers=5)
    with pytest.raises(FabError, match="one way"):
        ReliefParams.from_mapping({"beta": 0.3, "detail_mm": 0.5})


@pytest.fixture
def inputs(tmp_path):
    photo, depth = scene()
    cv2.imwrite(str(tmp_path / "photo.png"), (photo * 255).astype(np.uint8))
    cv2.imwrite(str(tmp_path / "depth.png"), (depth * 100).astype(np.uint16))
    return tmp_path


def test_fab_relief_heights_in_mm_round_trip_through_params_toml(inputs):
    args = ("relief", inputs / "photo.png", "--depth", inputs / "depth.png", "--profile", "ultimaker2", "--width-mm", "40")
    res = run_fab(*args, "-o", inputs / "mm", "--detail-mm", "0.5", "--edge-layers", "2", "--relief-layers", "40")
    assert res.returncode == 0, res.stderr
    text = (inputs / "mm" / "params.toml").read_text()
    loaded = ReliefParams.load(inputs / "mm" / "params.toml")
    assert loaded.detail_mm == 0.5 and loaded.edge_layers == 2.0  # the printer's spelling ...
    beta = float(text.split("# beta = ")[1].split()[0])  # ... and the unitless weight it came to
    gamma = float(text.split("# gamma = ")[1].split()[0])
    table = dict(line.split(" = ") for line in text.split("[print]")[1].strip().splitlines())
    assert float(table["relief_mm"]) == pytest.approx(4.0) and float(table["relief_layers"]) == pytest.approx(40)
    # the edges raised to a layer afterwards widen the blend's range a little: heights a little lower
    assert float(table["beta_mm"]) == pytest.approx(0.5, rel=0.03) and float(table["gamma_layers"]) == pytest.approx(2, rel=0.03)
    final = cv2.imread(str(inputs / "mm" / "D_printable.png"), cv2.IMREAD_UNCHANGED)
    for extra in (("--params", inputs / "mm" / "params.toml"), ("--beta", repr(beta), "--gamma", repr(gamma))):
        res = run_fab(*args, "-o", inputs / "again", "--relief-mm", "4", *extra)
        assert res.returncode == 0, res.stderr
        assert np.array_equal(cv2.imread(str(inputs / "again" / "D_printable.png"), cv2.IMREAD_UNCHANGED), final), extra


@pytest.mark.parametrize("flags, fragment", [
    (("--beta", "0.3", "--detail-mm", "0.5"), "--beta --detail-mm"),
    (("--edge-mm", "0.1", "--edge-layers", "1", "--layer-mm", "0.1"), "--edge-mm --edge-layers"),
    (("--relief-mm", "3", "--relief-layers", "30", "--layer-mm", "0.1"), "--relief-layers"),
    (("--detail-layers", "3",), "--detail-layers"),
    (("--cutout",), "background_depth"),
])
def test_conflicting_or_incomplete_spellings_are_one_line(inputs, flags, fragment):
    res = run_fab("relief", inputs / "photo.png", "--depth", inputs / "depth.png", "-o", inputs / "bad", *flags)
    assert_one_line_error(res, fragment)
    assert not (inputs / "bad").exists()


# --- the cut-out relief ----------------------------------------------------------------------

def ring_footprint(rows=90, cols=120):
    """A disc with a round hole and a one-pixel whisker (narrower than a road)."""
    yy, xx = np.mgrid[0:rows, 0:cols]
    r2 = (xx - 60) ** 2 + (yy - 45) ** 2
    footprint = (r2 < 35**2) & (r2 >= 9**2)
    footprint[44, 95:118] = True
    return footprint


def test_cut_out_mesh_and_slicer_keep_the_same_footprint():
    yy, xx = np.mgrid[0:90, 0:120]
    relief = (0.5 + 0.4 * np.sin(xx / 9.0) * np.cos(yy / 7.0)).astype(np.float32)
    footprint = ring_footprint()
    solid = make_solid(relief, UM2, width_mm=30.0, footprint=footprint, printer_aware=True)
    mesh = M.relief_mesh(solid, M.default_max_error_mm(UM2))  # checked closed by manifold3d and trimesh
    body = manifold3d.Manifold(manifold3d.Mesh64(vert_properties=mesh.vertices, tri_verts=mesh.triangles.astype(np.uint64)))
    pitch_px = 30.0 / 119  # mm per map pixel
    ring_mm2 = np.pi * (35**2 - 9**2) * pitch_px**2
    from slicer.layers import rasterize, surface_mm

    raster = rasterize(solid)
    assert body.slice(1.0).area() == pytest.approx(ring_mm2, rel=0.01)  # in the base: the ring, the whisker gone
    for z in (1.0, 2.5, 3.5):  # mesh and slicer cut along one line, in the base and through the relief
        raster_mm2 = np.count_nonzero(raster.height_mm > z) * raster.res_mm ** 2
        assert body.slice(z).area() == pytest.approx(raster_mm2, rel=0.005), z
    # the slicer's definition, point by point, against the mesh's section (a slow reference)
    x = (np.arange(300) + 0.5) * solid.width_mm / 300
    y = (np.arange(225) + 0.5) * solid.depth_mm / 225
    xx_mm, yy_mm = np.meshgrid(x, y)
    inside = surface_mm(solid, xx_mm, yy_mm) > 0
    polys = body.slice(1.0).to_polygons()
    mask = np.zeros(inside.shape, np.uint8)
    cv2.fillPoly(mask, [np.rint((p / (x[1] - x[0]) - 0.5) * 16).astype(np.int32) for p in polys], 1, cv2.LINE_8, 4)
    mask = mask.astype(bool)  # rows run along +y here, as ``yy_mm`` does
    assert (inside != mask).mean() < 0.01
    assert not inside[int(225 / 2), int(300 / 2)]  # the hole
    # the G-code: every road lies within the mesh's section (half a road of slack at its edge)
    result = slicer.slice_solid(solid, UM2, profiles.load_material("pla"), slicer.SliceSettings(adhesion="none"))
    near = cv2.dilate(mask.view(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)  # 0.2 mm of slack
    for layer in result.layers:
        for path in layer.paths:
            p = np.asarray(path.points_mm) - result.offset_mm
            col = np.clip((p[:, 0] / (x[1] - x[0])).astype(int), 0, 299)
            row = np.clip((p[:, 1] / (y[1] - y[0])).astype(int), 0, 224)
            assert near[row, col].all(), (layer.index, path.kind)


def test_fab_relief_cutout_travels_in_the_alpha_to_mesh_and_slice(inputs):
    out = inputs / "cut"
    res = run_fab("relief", inputs / "photo.png", "--depth", inputs / "depth.png", "-o", out, "--background-depth", "0.5",
                  "--cutout")
    assert res.returncode == 0, res.stderr
    png = cv2.imread(str(out / "D_final.png"), cv2.IMREAD_UNCHANGED)
    orig = cv2.imread(str(out / "D_orig.png"), cv2.IMREAD_UNCHANGED).astype(np.float32) / 65535
    assert png.shape == (48, 64, 4) and png.dtype == np.uint16
    assert np.array_equal(png[..., 3] == 0, orig < 0.5)  # no material beyond the depth
    assert "cutout = 1" in (out / "params.toml").read_text()
    from fab.relief.io import read_relief
    from slicer import solid_volume_mm3
    from slicer.layers import rasterize

    relief, footprint = read_relief(out / "D_final.png")
    assert np.array_equal(footprint, png[..., 3] > 0)
    cut = make_solid(relief, UM2, width_mm=30.0, footprint=footprint)
    whole = make_solid(np.nan_to_num(relief), UM2, width_mm=30.0)
    share = solid_volume_mm3(rasterize(cut)) / solid_volume_mm3(rasterize(whole))
    assert footprint.mean() < 0.3 and footprint.mean() < share < 0.5  # the background is gone, not flattened
    res = run_fab("mesh", out / "D_final.png", "-o", inputs / "cut.stl", "--width-mm", "30")
    assert res.returncode == 0, res.stderr
    volume_cm3 = float(res.stdout.split(" cm³")[0].split()[-1])
    assert volume_cm3 == pytest.approx(solid_volume_mm3(rasterize(make_solid(relief, UM2, width_mm=30.0, footprint=footprint,
                                                                             printer_aware=True))) / 1000, abs=0.06)


def test_every_relief_parameter_is_a_flag():
    import argparse

    from fab.cli import build_parser

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)).choices["relief"]
    options = {opt for action in sub._actions for opt in action.option_strings}
    missing = [name for name in ReliefParams.describe() if "--" + name.replace("_", "-") not in options]
    assert not missing
    assert {"--relief-mm", "--relief-layers", "--layer-mm", "--cutout"} <= options
