"""make_solid: sizing to the printer, resampling to what it resolves, filling, frame, hole, errors."""

import math

import numpy as np
import pytest

import profiles
from fab.errors import FabError
from fab.solid import MIN_RELIEF_LAYERS, fill_unknown, make_solid, solid_warnings

UM2 = profiles.load_printer("ultimaker2")
GO = profiles.load_printer("ultimaker2_go")


def _relief(rows=300, cols=400, seed=0):
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:rows, 0:cols]
    r = 0.5 + 0.4 * np.sin(x / 17.0) * np.cos(y / 23.0) + 0.05 * rng.random((rows, cols))
    return np.clip(r, 0, 1)


@pytest.mark.parametrize("width_mm", [100.0, 37.3, 150.0])
def test_width_is_exact_depth_follows_the_aspect_and_pitch_is_printable(width_mm):
    relief = _relief(600, 800)
    s = make_solid(relief, UM2, width_mm=width_mm)
    assert abs(s.width_mm - width_mm) < 1e-9
    assert abs(s.depth_mm - width_mm * 599 / 799) <= s.pitch_mm / 2 + 1e-9
    assert s.pitch_mm >= UM2.machine.nozzle_mm / 2 - 1e-12
    # as fine as allowed: one more node would break the pitch limit (or the map has no more)
    assert s.cols == 800 or width_mm / s.cols < UM2.machine.nozzle_mm / 2
    assert s.base_mm == 2.0 and np.all(s.top_mm >= 2.0) and np.all(s.top_mm <= 5.0 + 1e-9)


def test_never_upsamples_a_small_map():
    s = make_solid(_relief(30, 40), UM2, width_mm=100)
    assert (s.rows, s.cols) == (30, 40) and math.isclose(s.pitch_mm, 100 / 39)


def test_pitch_and_nozzle_overrides():
    relief = _relief(600, 800)
    assert make_solid(relief, UM2, width_mm=100, pitch_mm=0.5).cols == 201
    plus_08 = profiles.load_printer("ultimaker2_plus", {"machine.nozzle_mm": 0.8})
    assert make_solid(relief, plus_08, width_mm=100).cols == 251


def test_levels_map_to_heights():
    relief = np.zeros((20, 30))
    relief[5:10, 5:10] = 1.0
    s = make_solid(relief, UM2, width_mm=29 * 0.2 * 5, relief_mm=4.0, base_mm=1.5)
    assert (s.rows, s.cols) == (20, 30)
    assert np.allclose(s.top_mm[5:10, 5:10], 5.5) and np.allclose(s.top_mm[:5], 1.5)
    assert s.height_mm == 5.5


@pytest.mark.parametrize("printer", [UM2, GO], ids=["um2", "go"])
def test_fit_fills_the_bed_less_the_margin(printer):
    relief = _relief(300, 400)
    s = make_solid(relief, printer, fit=True, margin_mm=10)
    free = printer.machine.width_mm - 20
    assert s.width_mm == pytest.approx(free)  # wide picture on a square bed: width is the limit
    assert s.depth_mm <= printer.machine.depth_mm - 20 + s.pitch_mm
    # Only the part itself kept off the clips (no skirt around it): the Go's fills its depth too.
    tall = make_solid(relief.T.copy(), printer, fit=True, margin_mm=10, keep_clear_mm=0.0)
    assert abs(tall.depth_mm - free) <= tall.pitch_mm and tall.width_mm < free


def test_too_big_says_by_how_much_on_which_axis():
    relief = _relief(300, 400)
    with pytest.raises(FabError) as err:
        make_solid(relief, GO, width_mm=150)
    s_w = 150.0
    assert "X" in err.value.problem and f"{s_w - 120:.2f} mm too large on X" in err.value.problem
    assert "on Y" not in err.value.problem  # 150 × 0.75 = 112 mm fits the Go's 120 mm
    with pytest.raises(FabError, match=r"5\.00 mm too tall on Z"):
        make_solid(np.ones((30, 40)), GO, width_mm=100, relief_mm=118.0, base_mm=2.0)


def test_unknown_pixels_are_filled_from_the_nearest_known_pixel():
    rng = np.random.default_rng(3)
    relief = rng.random((40, 50)).astype(np.float32)
    relief[rng.random((40, 50)) < 0.4] = np.nan
    relief[10:25, 5:30] = np.nan
    filled = fill_unknown(relief)
    known = np.argwhere(np.isfinite(relief))
    for r, c in np.argwhere(~np.isfinite(relief))[::7]:
        d2 = ((known - (r, c)) ** 2).sum(axis=1)
        nearest = relief[tuple(known[d2 == d2.min()].T)]
        assert filled[r, c] in nearest  # ties may go either way
    s = make_solid(relief, UM2, width_mm=20)
    assert np.isfinite(s.top_mm).all()


def test_bad_relief_maps_are_errors():
    with pytest.raises(FabError, match="no known pixels"):
        make_solid(np.full((10, 10), np.nan), UM2)
    with pytest.raises(FabError, match="must lie in"):
        make_solid(np.full((10, 10), 3.0), UM2)
    with pytest.raises(FabError, match="2-D"):
        make_solid(np.zeros(10), UM2)
    with pytest.raises(FabError, match="floats"):
        make_solid(np.zeros((10, 10), np.uint8), UM2)
    with pytest.raises(FabError, match="not both"):
        make_solid(_relief(), UM2, width_mm=50, fit=True)
    with pytest.raises(FabError, match="--layer-mm"):
        make_solid(_relief(), UM2, layer_mm=0.5)
    with pytest.raises(FabError, match="--base-mm"):
        make_solid(_relief(), UM2, base_mm=0)


def test_frame_surrounds_the_picture_and_hole_goes_in_the_frame():
    relief = np.ones((200, 300))
    s = make_solid(relief, UM2, width_mm=100, frame_width_mm=8, frame_height_mm=4.5, hole_diameter_mm=4)
    assert s.frame.width_mm == 8 and s.frame.top_mm == 6.5 and s.width_mm == pytest.approx(100)
    x, y = s.node_xy_mm()
    band = (x[None, :] < 8) | (x[None, :] > s.width_mm - 8) | (y[:, None] < 8) | (y[:, None] > s.depth_mm - 8)
    assert np.allclose(s.top_mm[band], s.base_mm)  # the frame hides none of the picture
    assert np.allclose(s.top_mm[~band], 5.0)
    # the picture keeps its aspect ratio inside the frame
    inner = ~band
    inner_w = (inner.any(axis=0).sum() - 1) * s.pitch_mm
    inner_d = (inner.any(axis=1).sum() - 1) * s.pitch_mm
    assert abs(inner_d - inner_w * 199 / 299) <= s.pitch_mm
    (hole,) = s.holes
    assert hole.radius_mm == 2 and hole.center_x_mm == pytest.approx(50)
    assert hole.center_y_mm == pytest.approx(s.depth_mm - 4)


def test_hole_without_frame_keeps_material_around_it():
    s = make_solid(_relief(), UM2, width_mm=60, hole_diameter_mm=6)
    (hole,) = s.holes
    assert s.depth_mm - (hole.center_y_mm + hole.radius_mm) >= 2.0 - 1e-9
    with pytest.raises(FabError, match="--hole-mm"):
        make_solid(_relief(), UM2, width_mm=10, hole_diameter_mm=9)


def test_frame_needs_width_and_height():
    with pytest.raises(FabError, match="--frame-mm"):
        make_solid(_relief(), UM2, frame_width_mm=5)
    with pytest.raises(FabError, match="--frame-mm"):
        make_solid(_relief(), UM2, width_mm=20, frame_width_mm=10, frame_height_mm=3)


def test_warnings_count_layers():
    relief = np.zeros((50, 60))
    relief[20:30, 20:30] = 1.0
    s = make_solid(relief, UM2, width_mm=50, relief_mm=0.5)
    (warning,) = solid_warnings(s, UM2, layer_mm=0.1)
    assert "relief spans only 5.0 layers at 0.1 mm" in warning
    assert solid_warnings(s, UM2, layer_mm=0.5 / MIN_RELIEF_LAYERS) == []
    thin = make_solid(relief, UM2, width_mm=50, base_mm=0.2)
    assert any("base of 0.2 mm" in w for w in solid_warnings(thin, UM2, 0.1))
