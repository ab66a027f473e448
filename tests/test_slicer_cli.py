"""`fab slice` from the command line: outputs, previews, and one-line errors that leave no files."""

from __future__ import annotations

import cv2
import numpy as np

from tests.conftest import assert_one_line_error, run_fab


def _relief_png(path, cols=90, rows=60):
    c, r = np.meshgrid(np.arange(cols), np.arange(rows))
    img = 0.5 + 0.5 * np.sin(c / 7.0) * np.cos(r / 5.0)
    cv2.imwrite(str(path), (img * 65535).astype(np.uint16))
    return path


def test_slice_writes_gcode_and_previews(tmp_path):
    relief = _relief_png(tmp_path / "relief.png")
    out = tmp_path / "relief.gcode"
    pics = tmp_path / "preview"
    res = run_fab("slice", relief, "-o", out, "--flavor", "sd", "--width-mm", "30", "--layer-mm", "0.15",
                  "--frame-mm", "3,3.5", "--hole-mm", "3", "--preview", pics)
    assert res.returncode == 0, res.stderr
    text = out.read_text()
    assert text.startswith(";FLAVOR:UltiGCode\n")
    assert "layers" in res.stdout and str(out) in res.stdout
    images = sorted(p.name for p in pics.iterdir())
    assert "as_printed.png" in images and any(n.startswith("layer_") for n in images)
    for name in images:
        img = cv2.imread(str(pics / name))
        assert img is not None and img.shape[0] > 100 and img.std() > 5
    # Layer preview really shows coloured roads: the outer wall's red is there.
    layer0 = cv2.imread(str(pics / "layer_0000.png"))
    assert ((layer0[..., 2] > 180) & (layer0[..., 1] < 80) & (layer0[..., 0] < 80)).sum() > 100
    assert not [p for p in tmp_path.rglob(".*partial*")]


def test_slice_usb_has_temperatures(tmp_path):
    relief = _relief_png(tmp_path / "relief.png")
    out = tmp_path / "relief.gcode"
    res = run_fab("slice", relief, "-o", out, "--width-mm", "25", "--material", "petg")
    assert res.returncode == 0, res.stderr
    text = out.read_text()
    assert text.startswith(";FLAVOR:Marlin\n") and "M109 S" in text and "M190 S" in text


def test_bad_inputs_are_one_line_errors_and_leave_nothing(tmp_path):
    out = tmp_path / "x.gcode"
    assert_one_line_error(run_fab("slice", tmp_path / "missing.png", "-o", out), "missing.png", "no such file")
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"not an image")
    assert_one_line_error(run_fab("slice", junk, "-o", out), "junk.png")
    relief = _relief_png(tmp_path / "relief.png")
    assert_one_line_error(run_fab("slice", relief, "-o", out, "--width-mm", "400"))
    assert_one_line_error(run_fab("slice", relief, "-o", out, "--layer-mm", "0.9"), "layer")
    assert_one_line_error(run_fab("slice", relief, "-o", tmp_path / "x.txt"), ".gcode")
    assert_one_line_error(run_fab("slice", relief, "-o", out, "--frame-mm", "abc"), "--frame-mm")
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
