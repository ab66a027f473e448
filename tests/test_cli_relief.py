"""`fab relief` and `fab demo` as a person runs them: outputs, reproducibility, bad input."""

import cv2
import numpy as np
import pytest

from fab.relief.io import MAP_FILES, read_relief_map
from fab.relief.params import ReliefParams
from tests.conftest import assert_one_line_error, run_fab

OUTPUTS = set(MAP_FILES) | {"params.toml", "D_final_shaded.png", "contact_sheet.png"}


@pytest.fixture
def inputs(tmp_path):
    rows, cols = 60, 80
    yy, xx = np.mgrid[0:rows, 0:cols]
    photo = (127 + 100 * np.sin(xx / 4.0) * np.cos(yy / 5.0)).astype(np.uint8)
    depth = (1000 + 3000 * ((xx - 40) ** 2 + (yy - 30) ** 2 < 400) + 10 * xx).astype(np.uint16)
    depth[:3, :3] = 0  # a few unmeasured pixels
    cv2.imwrite(str(tmp_path / "photo.png"), photo)
    cv2.imwrite(str(tmp_path / "depth.png"), depth)
    return tmp_path


def test_relief_writes_all_outputs_and_reproduces_from_its_params(inputs):
    out = inputs / "out"
    result = run_fab("relief", inputs / "photo.png", "--depth", inputs / "depth.png", "-o", out)
    assert result.returncode == 0, result.stderr
    assert {p.name for p in out.iterdir()} == OUTPUTS
    for name in MAP_FILES:
        image = cv2.imread(str(out / name), cv2.IMREAD_UNCHANGED)
        assert image.dtype == np.uint16 and image.shape == (60, 80)
    final = read_relief_map(out / "D_final.png")
    # scaled by the blend's range before the DOF (in-focus heights kept), so within [0, 1]
    assert final.min() >= 0.0 and final.max() <= 1.0 and final.max() - final.min() > 0.9
    assert final[25:35, 35:45].mean() > final[:10].mean()  # the near disc stands up
    for stage in ("depth-weighted CLAHE", "detail map", "depth of field"):
        assert stage in result.stderr
    params = ReliefParams.load(out / "params.toml")
    assert params.focal_depth is not None  # the automatic focus, written down
    again = inputs / "again"
    result = run_fab("relief", inputs / "photo.png", "--depth", inputs / "depth.png", "-o", again, "--params", out / "params.toml")
    assert result.returncode == 0, result.stderr
    np.testing.assert_array_equal(cv2.imread(str(again / "D_final.png"), -1), cv2.imread(str(out / "D_final.png"), -1))


def test_focus_on_a_point_uses_its_depth(inputs):
    out = inputs / "out"
    result = run_fab("relief", inputs / "photo.png", "--depth", inputs / "depth.png", "-o", out, "--focus", "2,58")
    assert result.returncode == 0, result.stderr
    far = ReliefParams.load(out / "params.toml").focal_depth
    result = run_fab("relief", inputs / "photo.png", "--depth", inputs / "depth.png", "-o", out, "--focal-depth", "0.9")
    assert result.returncode == 0, result.stderr
    assert far < 0.05 and ReliefParams.load(out / "params.toml").focal_depth == 0.9


def test_depth_is_distance_turns_the_relief_around(inputs):
    out = inputs / "out"
    run_fab("relief", inputs / "photo.png", "--depth", inputs / "depth.png", "-o", out, "--focal-depth", "0.5")
    normal = read_relief_map(out / "D_orig.png")
    run_fab("relief", inputs / "photo.png", "--depth", inputs / "depth.png", "-o", out, "--depth-is-distance", "--focal-depth", "0.5")
    flipped = read_relief_map(out / "D_orig.png")
    assert normal[30, 40] > normal[30, 5] and flipped[30, 40] < flipped[30, 5]


def bad_cases(d):
    (d / "empty.png").write_bytes(b"")
    (d / "text.png").write_text("hello")
    cv2.imwrite(str(d / "nodepth.png"), np.zeros((60, 80), np.uint16))
    cv2.imwrite(str(d / "wide.png"), np.ones((60, 100), np.uint16))
    (d / "bad.toml").write_text("alpha = 1.0\nwindow = 10\n")
    photo, depth = d / "photo.png", d / "depth.png"
    return {
        "unreadable image": ([d / "text.png", "--depth", depth], "text.png"),
        "empty image": ([d / "empty.png", "--depth", depth], "empty.png"),
        "missing image": ([d / "nothing.png", "--depth", depth], "nothing.png"),
        "depth all invalid": ([photo, "--depth", d / "nodepth.png"], "nodepth.png"),
        "mismatched aspect": ([photo, "--depth", d / "wide.png"], "wide.png"),
        "unknown parameter": ([photo, "--depth", depth, "--params", d / "bad.toml"], "'window'"),
        "focus outside": ([photo, "--depth", depth, "--focus", "500,2"], "--focus"),
        "focal depth out of range": ([photo, "--depth", depth, "--focal-depth", "3"], "--focal-depth"),
    }


@pytest.mark.parametrize("case", [
    "unreadable image", "empty image", "missing image", "depth all invalid", "mismatched aspect",
    "unknown parameter", "focus outside", "focal depth out of range"])
def test_bad_input_is_one_line_exit_2_and_no_output(inputs, case):
    args, fragment = bad_cases(inputs)[case]
    out = inputs / "out"
    result = run_fab("relief", *args, "-o", out)
    assert_one_line_error(result, fragment)
    assert not out.exists() or not any(out.iterdir())


def test_demo_writes_the_relief_into_fab_out_demo(tmp_path):
    result = run_fab("demo", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    out = tmp_path / "fab-out" / "demo"
    assert OUTPUTS <= {p.name for p in out.iterdir()}
    assert str(out) in result.stdout
    final = read_relief_map(out / "D_final.png")
    assert final.shape == (500, 741)
    # the demo's relief is made printable for its 100 mm print: the render shows that
    assert {"D_printable.png", "printability.png"} <= {p.name for p in out.iterdir()}


def test_relief_needs_a_depth_source(inputs):
    assert_one_line_error(run_fab("relief", inputs / "photo.png", "-o", inputs / "out"), "IMAGE --depth DEPTH")


def test_read_relief_map_alpha_and_float(tmp_path):
    rgba = np.zeros((4, 5, 4), np.uint16)
    rgba[..., :3] = 30000
    rgba[..., 3] = 65535
    rgba[0, 0, 3] = 0
    cv2.imwrite(str(tmp_path / "r.png"), rgba)
    relief = read_relief_map(tmp_path / "r.png")
    assert np.isnan(relief[0, 0]) and relief[1, 1] == pytest.approx(30000 / 65535, abs=1e-4)
    np.save(tmp_path / "r.npy", np.array([[2.0, 4.0], [6.0, 10.0]]))
    np.testing.assert_allclose(read_relief_map(tmp_path / "r.npy"), [[0, 0.25], [0.5, 1.0]])
