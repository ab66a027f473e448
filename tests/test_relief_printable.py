"""The printer-aware step (fab.relief.printable) against literal constructions on small maps, and
where it is applied: make_solid, `fab relief --profile`, `fab mesh`, `fab slice`."""

import math

import cv2
import numpy as np
import pytest

import profiles
from fab.relief import printable as P
from tests.conftest import run_fab

UM2 = profiles.load_printer("ultimaker2")


def geometry(pixel_mm=0.2, road_mm=0.4, relief_mm=3.0, layer_mm=0.1):
    tops = tuple(np.round(np.arange(0.0, relief_mm + 2 * layer_mm, layer_mm), 6))
    return P.PrintGeometry(pixel_mm=pixel_mm, road_mm=road_mm, relief_mm=relief_mm, layer_tops_mm=tops)


def literal_band_limit(image, radius_px):
    """Grey opening, closing, opening by the disc, min and max over the disc written out per pixel
    (outside the image: the nearest edge pixel)."""
    r = int(math.floor(radius_px + 1e-6))
    offsets = [(dy, dx) for dy in range(-r, r + 1) for dx in range(-r, r + 1) if dy * dy + dx * dx <= (radius_px + 1e-6) ** 2]
    rows, cols = image.shape

    def over_disc(a, pick):
        out = np.empty_like(a)
        for y in range(rows):
            for x in range(cols):
                out[y, x] = pick(a[min(rows - 1, max(0, y + dy)), min(cols - 1, max(0, x + dx))] for dy, dx in offsets)
        return out

    opened = over_disc(over_disc(image, min), max)
    closed = over_disc(over_disc(opened, max), min)
    return over_disc(over_disc(closed, min), max)


@pytest.mark.parametrize("radius_px", [1.0, 1.5, 2.3])
def test_band_limit_is_the_literal_opening_then_closing(radius_px):
    image = np.random.default_rng(1).random((23, 29)).astype(np.float32)
    assert np.array_equal(P.band_limit(image, radius_px), literal_band_limit(image, radius_px))


def test_ridges_and_pits_narrower_than_a_road_go_wider_ones_stay():
    g = geometry()  # road radius 1 px, disc radius 1.5 px
    relief = np.full((40, 60), 0.5, np.float32)
    relief[:, 10] = 0.8  # a ridge 1 px = 0.2 mm wide: half a road
    relief[:, 20] = 0.2  # a pit as narrow
    relief[:, 35:41] = 0.9  # a ridge 6 px = 1.2 mm wide
    out = P.band_limit(relief, g.road_radius_px + P.BILINEAR_MARGIN_PX)
    assert np.allclose(out[:, 10], 0.5) and np.allclose(out[:, 20], 0.5)
    assert np.allclose(out[:, 35:41], 0.9)


def test_no_layer_has_a_part_narrower_than_a_road_after_the_step():
    """Every layer's cross-section of the printable map (without the terrace snap) is its own
    opening by the road's disc: a road reaches all of it."""
    rng = np.random.default_rng(3)
    relief = cv2.GaussianBlur(rng.random((80, 100)).astype(np.float32), (0, 0), 1.0)
    relief = (relief - relief.min()) / (relief.max() - relief.min())
    g = geometry()
    out = P.printable_relief(relief, g, snap=False).relief
    disc = P.road_disc(g.road_radius_px + P.BILINEAR_MARGIN_PX)  # the road, as the nodes hold it
    narrow_before = narrow_after = 0
    for t in np.arange(0.05, 1.0, 0.05):
        for image, count in ((relief, "before"), (out, "after")):
            region = (image >= t).astype(np.uint8)
            lost = np.count_nonzero(region & ~cv2.morphologyEx(region, cv2.MORPH_OPEN, disc).astype(bool))
            if count == "before":
                narrow_before += lost
            else:
                narrow_after += lost
    assert narrow_before > 1000  # the noise is full of sub-road parts ...
    assert narrow_after == 0  # ... and the printable map has none


def shading(height01):
    from fab.relief.render import shaded

    return shaded(height01, relief_height_px=15.0).astype(np.float64)


def test_removed_detail_is_moved_to_a_coarser_scale_not_lost():
    """Seen at 0.5 mm per pixel, the printable map's shading is more like the original's than plain
    band limiting's (SSIM), and the removed detail's rms is kept (gain > 1)."""
    from skimage import data
    from skimage.metrics import structural_similarity

    from fab.relief.render import shaded

    photo = cv2.resize(data.camera(), (400, 400), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
    g = geometry(pixel_mm=100 / 399)
    radius = g.road_radius_px + P.BILINEAR_MARGIN_PX
    limited = P.band_limit(photo, radius)
    restored, gain = P.restore_detail(photo, limited, g.road_radius_px)
    printable = P.band_limit(np.clip(restored, 0, 1), radius)

    def view(height01, view_mm=0.5):
        size = round(400 * g.pixel_mm / view_mm)
        return shaded(cv2.resize(height01 * 3.0, (size, size), interpolation=cv2.INTER_AREA), relief_height_px=1 / view_mm)

    ssim_limited = structural_similarity(view(photo), view(limited), data_range=255)
    ssim_printable = structural_similarity(view(photo), view(printable), data_range=255)
    assert gain > 1.0
    assert ssim_printable > ssim_limited + 0.02, (ssim_limited, ssim_printable)


def test_the_step_is_idempotent_on_a_printable_map():
    rng = np.random.default_rng(5)
    relief = cv2.GaussianBlur(rng.random((60, 80)).astype(np.float32), (0, 0), 2.0)
    relief = (relief - relief.min()) / (relief.max() - relief.min())
    g = geometry()
    once = P.printable_relief(relief, g).relief
    twice = P.printable_relief(once, g).relief
    assert np.abs(twice - once).max() * g.relief_mm < 0.25 * g.layer_mm
    assert np.abs(once - relief).max() * g.relief_mm > g.layer_mm  # while the first pass did change it


def test_terraces_land_on_layer_boundaries_and_slopes_are_left_alone():
    g = geometry()
    rows, cols = 60, 120
    relief = np.zeros((rows, cols), np.float32)
    relief[:, :40] = (1.04 / 3.0)  # a terrace at 1.04 mm: 0.4 layer above the 1.0 mm boundary
    relief[:, 40:80] = np.linspace(1.04, 2.46, 40, dtype=np.float32)[None, :] / 3.0  # a slope
    relief[:, 80:] = 2.46 / 3.0  # a terrace at 2.46 mm: 0.4 layer below 2.5
    out, mask = P.snap_terraces(relief, g)
    assert mask[:, :36].all() and mask[:, 84:].all() and not mask[:, 45:75].any()
    assert np.allclose(out[:, :36] * 3.0, 1.0, atol=1e-5) and np.allclose(out[:, 84:] * 3.0, 2.5, atol=1e-5)
    # the slope's middle is untouched; the shift fades over a road width, no step beyond a layer's share
    assert np.array_equal(out[:, 50:70], relief[:, 50:70])
    steps_mm = np.abs(np.diff(out, axis=1)) * 3.0
    slope_step_mm = (2.46 - 1.04) / 39
    assert steps_mm.max() < slope_step_mm + 0.04 * 0.1 * 3 + 0.03


def test_edges_are_raised_to_a_layer_or_dropped():
    edges = np.array([0.0, 0.1, 0.24, 0.26, 0.4, 0.9], np.float32)
    # γ·E·scale: 0.2 × E × 2.5 mm -> E = 0.2 is one 0.1 mm layer, E = 0.1 half a layer
    out = P.printable_edges(edges, gamma=0.2, edge_height_mm_per_unit=2.5, layer_mm=0.1)
    assert np.allclose(out, [0.0, 0.2, 0.24, 0.26, 0.4, 0.9])
    out = P.printable_edges(np.array([0.05, 0.09, 0.12], np.float32), gamma=-0.2, edge_height_mm_per_unit=2.5, layer_mm=0.1)
    assert np.allclose(out, [0.0, 0.0, 0.2])  # incised edges (γ < 0) alike


def test_make_solid_applies_the_same_step_the_map_gets():
    rng = np.random.default_rng(2)
    relief = np.clip(0.5 + 0.2 * rng.standard_normal((120, 160)), 0, 1).astype(np.float32)
    plain = P.printable_relief  # noqa: F841 - the module's function, as make_solid calls it
    from fab.solid import make_solid

    solid = make_solid(relief, UM2, width_mm=40.0, relief_mm=3.0, base_mm=2.0, printer_aware=True)
    raw = make_solid(relief, UM2, width_mm=40.0, relief_mm=3.0, base_mm=2.0)
    assert solid.printable is not None and raw.printable is None
    g = P.geometry_for(UM2, raw.cols, raw.width_mm, 3.0, 2.0)
    expected = P.printable_relief(((raw.top_mm - 2.0) / 3.0).astype(np.float32), g).relief
    assert np.allclose((solid.top_mm - 2.0) / 3.0, expected, atol=1e-5)
    assert "printer-aware" in solid.printable.report()


def test_printable_maps_print_closer_to_the_floor():
    """On a small photo, the slicer benchmark's no-spill bound: the printable map leaves far less
    top skin unfilled and comes closer to the layer floor."""
    from skimage import data

    from benchmarks import slicer as bench
    from fab.solid import make_solid

    photo = cv2.resize(data.camera()[100:300, 150:350], (60, 60), interpolation=cv2.INTER_AREA).astype(np.float32) / 255
    figures = {}
    for aware in (False, True):
        solid = make_solid(photo, UM2, width_mm=12.0, relief_mm=3.0, base_mm=2.0, layer_mm=0.1, printer_aware=aware)
        figures[aware] = bench.road_bound(bench.judging_heights(solid))
    assert figures[False]["unfilled"] > 0.03
    assert figures[True]["unfilled"] < 0.5 * figures[False]["unfilled"]
    ratio = {a: f["mae_mm"] / f["floor_mm"] for a, f in figures.items()}
    assert ratio[True] < ratio[False] - 0.05


@pytest.fixture
def inputs(tmp_path):
    rows, cols = 90, 120
    yy, xx = np.mgrid[0:rows, 0:cols]
    photo = (127 + 100 * np.sin(xx / 1.3) * np.cos(yy / 1.7)).astype(np.uint8)  # detail finer than a road
    depth = (1000 + 3000 * ((xx - 60) ** 2 + (yy - 45) ** 2 < 900) + 10 * xx).astype(np.uint16)
    cv2.imwrite(str(tmp_path / "photo.png"), photo)
    cv2.imwrite(str(tmp_path / "depth.png"), depth)
    return tmp_path


def test_fab_relief_with_a_profile_writes_the_printable_relief(inputs):
    out = inputs / "out"
    res = run_fab("relief", inputs / "photo.png", "--depth", inputs / "depth.png", "-o", out, "--profile", "ultimaker2",
                  "--width-mm", "30", "--gamma", "-0.3", "--alpha", "0.8")
    assert res.returncode == 0, res.stderr
    assert "printer-aware: removed" in res.stdout
    final = cv2.imread(str(out / "D_final.png"), cv2.IMREAD_UNCHANGED).astype(np.float32) / 65535
    printable = cv2.imread(str(out / "D_printable.png"), cv2.IMREAD_UNCHANGED).astype(np.float32) / 65535
    assert np.abs(printable - final).max() > 0.02  # it changed something ...
    with_profile = cv2.imread(str(out / "D_final_shaded.png"), cv2.IMREAD_GRAYSCALE)
    from fab.relief.render import shaded

    assert np.abs(with_profile.astype(int) - shaded(printable).astype(int)).max() <= 1  # ... and the render shows it
    assert cv2.imread(str(out / "printability.png")).shape == (90, 120, 3)
    text = (out / "params.toml").read_text()
    assert "[print]" in text and "window_mm" in text and "relief_layers = 30.0" in text
    assert "gamma = -0.3" in text and "alpha = 0.8" in text
    again = inputs / "again"  # params.toml (with its [print] table) loads back and reproduces it
    res = run_fab("relief", inputs / "photo.png", "--depth", inputs / "depth.png", "-o", again, "--params", out / "params.toml",
                  "--profile", "ultimaker2", "--width-mm", "30")
    assert res.returncode == 0, res.stderr
    assert np.array_equal(cv2.imread(str(again / "D_printable.png"), cv2.IMREAD_UNCHANGED),
                          cv2.imread(str(out / "D_printable.png"), cv2.IMREAD_UNCHANGED))
    paper = inputs / "paper"  # no profile: the paper's maps alone
    res = run_fab("relief", inputs / "photo.png", "--depth", inputs / "depth.png", "-o", paper, "--params", out / "params.toml")
    assert res.returncode == 0, res.stderr
    assert not (paper / "D_printable.png").exists() and not (paper / "printability.png").exists()


def test_fab_relief_no_printer_aware_and_the_flat_warning(inputs):
    out = inputs / "out"
    res = run_fab("relief", inputs / "photo.png", "--depth", inputs / "depth.png", "-o", out, "--profile", "ultimaker2",
                  "--no-printer-aware", "--alpha", "0", "--beta", "0", "--gamma", "0")
    assert res.returncode == 0, res.stderr
    assert not (out / "D_printable.png").exists() and "printer-aware" not in res.stdout
    assert "warning: alpha = beta = gamma = 0" in res.stderr
    res = run_fab("relief", inputs / "photo.png", "--depth", inputs / "depth.png", "-o", out, "--spread-k", "2")
    assert res.returncode == 2 and "spread_k" in res.stderr and "Traceback" not in res.stderr


def test_fab_mesh_and_slice_are_printer_aware_by_default(tmp_path):
    yy, xx = np.mgrid[0:40, 0:60]
    relief = 0.3 + 0.3 * np.exp(-((xx - 30) ** 2 + (yy - 20) ** 2) / 200.0)
    relief[:, 15] += 0.3  # a ridge a pixel (0.2 mm) wide: narrower than a road
    cv2.imwrite(str(tmp_path / "relief.png"), (relief * 65535).astype(np.uint16))
    res = run_fab("mesh", tmp_path / "relief.png", "-o", tmp_path / "a.stl", "--width-mm", "11.8")
    assert res.returncode == 0, res.stderr
    assert "printer-aware: removed" in res.stdout
    res = run_fab("mesh", tmp_path / "relief.png", "-o", tmp_path / "b.stl", "--width-mm", "11.8", "--no-printer-aware")
    assert res.returncode == 0 and "printer-aware" not in res.stdout
    assert (tmp_path / "a.stl").read_bytes() != (tmp_path / "b.stl").read_bytes()
    res = run_fab("slice", tmp_path / "relief.png", "-o", tmp_path / "a.gcode", "--width-mm", "11.8")
    assert res.returncode == 0, res.stderr
    assert "printer-aware: removed" in res.stdout


def test_lithophane_thickness_from_brightness(inputs):
    from fab.relief.lithophane import lithophane_map

    photo = np.array([[0.0, 0.25, 1.0]], np.float32)
    assert np.allclose(lithophane_map(photo), [[1.0, 0.75, 0.0]])  # positive: dark is thick
    assert np.allclose(lithophane_map(photo, negative=True), photo)
    out = inputs / "litho"
    res = run_fab("relief", inputs / "photo.png", "--lithophane", "positive", "-o", out, "--profile", "ultimaker2",
                  "--width-mm", "40")
    assert res.returncode == 0, res.stderr
    assert "0.8 to 3 mm thick" in res.stdout and "--base-mm 0.8 --relief-mm 2.2" in res.stdout
    assert "printer-aware: removed" in res.stdout
    photo = cv2.imread(str(inputs / "photo.png"), cv2.IMREAD_GRAYSCALE).astype(np.float32) / 255
    thickness = cv2.imread(str(out / "D_final.png"), cv2.IMREAD_UNCHANGED).astype(np.float32) / 65535
    assert np.abs(thickness - (1 - photo)).max() < 1e-4
    assert (out / "D_printable.png").exists() and (out / "printability.png").exists()


def test_background_beyond_a_depth_is_flat_at_its_own_height():
    from fab.relief.params import ReliefParams
    from fab.relief.pipeline import compute_relief

    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:48, 0:64]
    depth = (10.0 + 20.0 * ((xx - 32) ** 2 + (yy - 24) ** 2 < 15**2) + 0.2 * xx).astype(np.float32)
    photo = rng.random((48, 64)).astype(np.float32)
    params = ReliefParams(window_px=11, photo_window_px=9, bins=64, reference_width_px=64, background_depth=0.5,
                          background_height=0.15)
    maps = compute_relief(photo, depth, params)
    background = maps.orig < 0.5
    assert background.sum() > 1000 and np.all(maps.final[background] == np.float32(0.15))
    assert maps.final[~background].std() > 0.02  # the subject keeps its relief
