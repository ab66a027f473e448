"""Bad input gets one clear line and exit status 2: every case found by trying every option, then
random option values and random broken files thrown at every command (hypothesis)."""

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import slicer
from fab.cli import build_parser, main
from fab.errors import EXIT_PRINTER_FAULT, FabError
from tests.conftest import REPO, assert_one_line_error, run_fab


def _smooth(rows, cols):
    y, x = np.mgrid[:rows, :cols]
    return (np.sin(x / 5.0) * np.cos(y / 7.0) + 1) / 2


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad-input")
    cv2.imwrite(str(d / "relief.png"), (_smooth(24, 32) * 65535).astype(np.uint16))
    cv2.imwrite(str(d / "photo.png"), (_smooth(48, 64) * 255).astype(np.uint8))
    cv2.imwrite(str(d / "depth.png"), (_smooth(48, 64) * 60000 + 1000).astype(np.uint16))
    cv2.imwrite(str(d / "tiny-photo.png"), np.full((1, 1), 128, np.uint8))
    cv2.imwrite(str(d / "tiny-depth.png"), np.full((1, 1), 30000, np.uint16))
    (d / "empty.png").write_bytes(b"")
    from fab.sample import motorcycle

    left = motorcycle().left_bgr
    cv2.imwrite(str(d / "left.jpg"), left, [cv2.IMWRITE_JPEG_QUALITY, 95])
    cv2.imwrite(str(d / "right.jpg"), np.ascontiguousarray(left[:, 8:]), [cv2.IMWRITE_JPEG_QUALITY, 95])
    data = (d / "left.jpg").read_bytes()
    (d / "cut.jpg").write_bytes(data[: len(data) * 2 // 3])  # `head -c` of a photo
    png = (d / "photo.png").read_bytes()
    (d / "cut.png").write_bytes(png[: len(png) // 2])
    return d


def _fab_in_process(capfd, *argv):
    """(exit status, stderr lines) of `fab ARGV` run here (codec messages included: fd level)."""
    capfd.readouterr()
    try:
        rc = main([str(a) for a in argv])
    except SystemExit as stop:  # argparse's own errors
        rc = stop.code
    return rc, capfd.readouterr().err


def _assert_one_error_line(rc, err, *fragments):
    """Exit 2 and exactly one line besides progress, warnings and notes: fab's own, naming things."""
    assert rc == 2, (rc, err)
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.endswith(" ...")
             and not ln.startswith(("fab: warning:", "fab: note:"))]
    assert len(lines) == 1, err
    assert lines[0].startswith("fab") and "error" in lines[0], lines[0]
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])


# --- the cases of the issue -------------------------------------------------------------------

@pytest.mark.parametrize("command", ["mesh", "slice"])
def test_an_empty_relief_file_is_one_line(files, capfd, command):
    out = files / ("m.stl" if command == "mesh" else "m.gcode")
    rc, err = _fab_in_process(capfd, command, files / "empty.png", "-o", out)
    _assert_one_error_line(rc, err, "empty.png", "empty")
    assert not out.exists()


CASES = {  # the option as typed -> what the message must name
    "frame nan": (["mesh", "--frame-mm", "nan,nan"], "--frame-mm"),
    "frame inf": (["mesh", "--frame-mm", "5,inf"], "--frame-mm"),
    "top nan": (["slice", "--top-mm", "nan"], "--top-mm"),
    "bottom nan": (["slice", "--bottom-mm", "nan"], "--bottom-mm"),
    "min segment nan": (["slice", "--min-segment-mm", "nan"], "--min-segment-mm"),
    "z-hop nan": (["slice", "--z-hop-mm", "nan"], "--z-hop-mm"),
    "width inf": (["mesh", "--width-mm", "inf"], "--width-mm"),
    "max deviation negative": (["slice", "--max-deviation-mm", "-1"], "--max-deviation-mm"),
    "top negative": (["slice", "--top-mm", "-1"], "--top-mm"),
    "z-hop negative": (["slice", "--z-hop-mm", "-1"], "--z-hop-mm"),
    "first layer zero": (["slice", "--first-layer-mm", "0"], "--first-layer-mm"),
    "first layer too thick": (["slice", "--first-layer-mm", "5"], "--first-layer-mm"),
    "hole negative": (["mesh", "--hole-mm", "-5"], "--hole-mm"),
    "infill over 100": (["slice", "--infill", "150"], "--infill"),
    "nozzle the UM2 lacks": (["mesh", "--set", "machine.nozzle_mm=0.6"], "--set machine.nozzle_mm"),
    "a --set of nan": (["slice", "--set", "machine.nozzle_mm=nan"], "--set machine.nozzle_mm"),
    "max error nan": (["mesh", "--max-error-mm", "nan"], "--max-error-mm"),
}


@pytest.mark.parametrize("argv, option", CASES.values(), ids=CASES.keys())
def test_a_bad_number_is_one_line_naming_the_option_typed(files, capfd, argv, option):
    command, *options = argv
    out = files / ("case.stl" if command == "mesh" else "case.gcode")
    rc, err = _fab_in_process(capfd, command, files / "relief.png", "-o", out, "--width-mm", 40, *options)
    _assert_one_error_line(rc, err, option)
    assert not out.exists()


def test_the_first_layer_given_is_the_first_layer_used():
    from profiles import load_printer

    um2 = load_printer("ultimaker2")
    assert slicer.resolved(slicer.SliceSettings(first_layer_mm=0.25), um2).first_mm == 0.25
    with pytest.raises(FabError) as err:  # zero is not "the default"
        slicer.resolved(slicer.SliceSettings(first_layer_mm=0.0), um2)
    assert err.value.path == "--first-layer-mm"


def test_a_photo_too_small_for_a_relief_is_refused_by_relief(files, capfd):
    out = files / "tiny-out"
    rc, err = _fab_in_process(capfd, "relief", files / "tiny-photo.png", "--depth", files / "tiny-depth.png", "-o", out)
    _assert_one_error_line(rc, err, "tiny-photo.png", "1×1", "too small")
    assert not out.exists()


def test_a_truncated_photo_in_a_sequence_is_refused_naming_it(files):
    result = run_fab("depth", files / "cut.jpg", files / "right.jpg", "-o", files / "d.png", timeout=120)
    assert_one_line_error(result, "cut.jpg", "truncated")  # one line: libjpeg's own is not shown
    assert not (files / "d.png").exists()


@pytest.mark.parametrize("command", ["depth", "relief"])
def test_codec_warnings_never_show_and_truncated_png_is_refused(files, command):
    if command == "depth":  # libpng says "PNG input buffer is incomplete" on its own line
        result = run_fab("depth", files / "cut.png", files / "right.jpg", "-o", files / "d.png", timeout=120)
    else:
        result = run_fab("relief", files / "cut.png", "--depth", files / "depth.png", "-o", files / "r-out")
    assert_one_line_error(result, "cut.png", "truncated")
    assert "libpng" not in result.stderr.split("fab: error:")[0]


def test_the_truncated_photo_is_refused_whatever_opencv_says(files):
    from fab import images

    data = (files / "left.jpg").read_bytes()
    assert images.decode(data, "left.jpg", cv2.IMREAD_COLOR).shape[:2] == (500, 741)
    for cut in (len(data) - 2, len(data) // 2, 1000):  # the end marker gone, or most of the scan
        with pytest.raises(FabError, match="truncated"):
            images.decode(data[:cut], "x.jpg", cv2.IMREAD_COLOR)


def test_a_photo_larger_than_the_relief_limit_is_made_at_the_limit_with_a_note(files, capfd, monkeypatch):
    import fab.commands.relief as relief_command

    monkeypatch.setattr(relief_command, "MAX_PIXELS", 1200)  # the 64×48 photo is 3072 px
    rc, err = _fab_in_process(capfd, "relief", files / "photo.png", "--depth", files / "depth.png", "-o", files / "capped")
    assert rc == 0, err
    notes = [ln for ln in err.splitlines() if ln.startswith("fab: note:")]
    assert len(notes) == 1 and "photo.png" in notes[0] and "64×48" in notes[0], err
    final = cv2.imread(str(files / "capped" / "D_final.png"), cv2.IMREAD_UNCHANGED)
    assert final.shape[0] * final.shape[1] <= 1200 and final.shape[1] / final.shape[0] == pytest.approx(64 / 48, rel=0.05)


def test_reduced_decoding_keeps_at_least_the_pixels_asked_for(tmp_path):
    from fab import images

    photo = (np.random.default_rng(0).random((400, 600)) * 255).astype(np.uint8)
    cv2.imwrite(str(tmp_path / "p.jpg"), photo)
    assert images.file_pixel_size(tmp_path / "p.jpg") == (600, 400)
    for limit in (240_000, 60_000, 20_000, 3_000):
        image = images.read(tmp_path / "p.jpg", cv2.IMREAD_UNCHANGED, "photo", max_pixels=limit)
        assert 0.9 * limit <= image.shape[0] * image.shape[1] <= limit


# --- nothing half-written -----------------------------------------------------------------------

@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_signal_while_writing_leaves_no_file_and_no_folder(tmp_path, sig):
    relief = tmp_path / "relief.png"
    cv2.imwrite(str(relief), (_smooth(300, 400) * 65535).astype(np.uint16))
    sub = tmp_path / "sub"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen([sys.executable, "-m", "fab", "mesh", str(relief), "-o", str(sub / "m.stl"),
                             "--pitch-mm", "0.2", "--max-error-mm", "0.002"],
                            cwd=tmp_path, env=env, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not sub.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.0005)  # the folder appears when the first file is about to be written
    assert proc.poll() is None, proc.stderr.read()
    proc.send_signal(sig)
    err = proc.communicate(timeout=60)[1]
    assert proc.returncode == (143 if sig == signal.SIGTERM else 130), err
    assert not sub.exists(), list(sub.rglob("*"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["relief.png"]


def test_an_output_set_makes_its_folders_only_to_write_and_removes_them_on_failure(tmp_path):
    from fab.outputs import OutputSet

    target = tmp_path / "a" / "b"
    with pytest.raises(KeyboardInterrupt):
        with OutputSet(target) as out:
            assert not target.exists()  # nothing written yet: no folder
            out.path("x.txt").write_text("half")
            raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "kept").mkdir()
    with pytest.raises(RuntimeError):
        with OutputSet(tmp_path / "kept") as out:
            out.path("y.txt").write_text("half")
            raise RuntimeError
    assert (tmp_path / "kept").is_dir()  # a folder that was there stays
    with OutputSet(target) as out:
        out.path("z.txt").write_text("whole")
    assert [p.name for p in target.iterdir()] == ["z.txt"]


def test_an_interrupted_slice_leaves_no_preview_folder(files, capfd, monkeypatch):
    from slicer import preview

    def interrupted(path, image):
        raise KeyboardInterrupt

    monkeypatch.setattr(preview, "write_png", interrupted)
    pics, out = files / "pics", files / "p.gcode"
    rc, err = _fab_in_process(capfd, "slice", files / "relief.png", "-o", out, "--width-mm", 20, "--preview", pics)
    assert rc == 130, err
    assert not pics.exists() and not out.exists()


# --- every command, random values and random files ----------------------------------------------

def _numeric_options(command: str) -> list[str]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[command]
    return [a.option_strings[-1] for a in sub._actions if hasattr(a.type, "limits") or getattr(a.type, "__name__", "") == "pair"]


def test_every_number_option_of_every_command_is_checked():
    """No option takes a bare float or int: each goes through fab.commands.numbers."""
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    bare = [f"{name} {a.option_strings}" for name, p in sub.choices.items() for a in p._actions
            if a.type in (float, int)]
    assert bare == []
    assert set(_numeric_options("slice")) >= {"--top-mm", "--infill", "--first-layer-mm", "--frame-mm", "--walls"}


NUMBER_TEXT = st.one_of(
    st.sampled_from(["nan", "-nan", "inf", "-inf", "1e400", "-0", "0", "", " ", "1,2", "5,inf", "nan,1", "0x10",
                     "1e-300", "-1", "100000", "3", "0.3", "0.05", "12"]),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-10**9, 10**9).map(str),
    st.text(max_size=6),
)
COMMAND_BASE = {  # the rest of each command line: small, so a value that is fine finishes quickly
    "mesh": lambda f, t: ["mesh", f / "relief.png", "-o", t / "m.stl", "--width-mm", "15", "--max-error-mm", "0.05"],
    "slice": lambda f, t: ["slice", f / "relief.png", "-o", t / "m.gcode", "--width-mm", "15", "--layer-mm", "0.3",
                           "--relief-mm", "1.5", "--base-mm", "1"],
    "relief": lambda f, t: ["relief", f / "photo.png", "--depth", f / "depth.png", "-o", t / "maps"],
    "depth": lambda f, t: ["depth", f / "empty.png", "-o", t / "d.png"],
    "simulate": lambda f, t: ["simulate", "--duration", "0.01"],
    "print": lambda f, t: ["print", f / "empty.png", "--simulate"],  # refused before the printer starts
}
PROFILE_KEYS = ["machine.nozzle_mm", "machine.width_mm", "layers.min_mm", "layers.default_mm", "retraction.z_hop_mm",
                "material.hotend_c", "material.bed_c", "limits.max_hotend_c", "speeds.print_mm_s"]
FAST = settings(max_examples=20, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


@pytest.mark.parametrize("command", list(COMMAND_BASE))
@FAST
@given(data=st.data())
def test_random_option_values_give_a_result_or_one_line(files, capfd, tmp_path, command, data):
    options = _numeric_options(command)
    argv = COMMAND_BASE[command](files, tmp_path)
    for option in data.draw(st.lists(st.sampled_from(options), min_size=1, max_size=2, unique=True), label="options"):
        argv += [option, data.draw(NUMBER_TEXT, label=option)]
    if command in ("mesh", "slice") and data.draw(st.booleans(), label="a --set"):
        argv += ["--set", f"{data.draw(st.sampled_from(PROFILE_KEYS))}={data.draw(NUMBER_TEXT, label='value')}"]
    rc, err = _fab_in_process(capfd, *argv)
    if rc != 0:
        _assert_one_error_line(rc, err)


def _broken_file(base: bytes):
    return st.one_of(
        st.binary(max_size=300),
        st.integers(0, len(base) - 1).map(lambda n: base[:n]),  # cut short
        st.tuples(st.integers(0, len(base) - 1), st.binary(min_size=1, max_size=8)).map(  # bytes overwritten
            lambda cut: base[:cut[0]] + cut[1] + base[cut[0] + len(cut[1]):]),
    )


BROKEN = {  # where a broken file goes on each command line: the file is {}
    "mesh relief": lambda f, t, b: ["mesh", b, "-o", t / "m.stl", "--width-mm", "15"],
    "slice relief": lambda f, t, b: ["slice", b, "-o", t / "m.gcode", "--width-mm", "15", "--layer-mm", "0.3"],
    "relief photo": lambda f, t, b: ["relief", b, "--depth", f / "depth.png", "-o", t / "maps"],
    "relief depth": lambda f, t, b: ["relief", f / "photo.png", "--depth", b, "-o", t / "maps"],
    "relief params": lambda f, t, b: ["relief", f / "photo.png", "--depth", f / "depth.png", "--params", b, "-o", t / "maps"],
    "depth photo": lambda f, t, b: ["depth", b, "-o", t / "d.png"],
    "mesh profile": lambda f, t, b: ["mesh", f / "relief.png", "-o", t / "m.stl", "--width-mm", "15", "--max-error-mm", "0.05",
                                     "--profile", b],
    "profiles": lambda f, t, b: ["profiles", b],
    # no printer on the port: a file that passes the checks ends there, at once
    "print gcode": lambda f, t, b: ["print", b, "--port", t / "no-printer"],
}
SEEDS = {"mesh relief": "relief.png", "slice relief": "relief.png", "relief photo": "photo.png",
         "relief depth": "depth.png", "depth photo": "left.jpg", "relief params": None,
         "mesh profile": None, "profiles": None, "print gcode": None}
SUFFIX = {"relief params": ".toml", "mesh profile": ".toml", "profiles": ".toml", "print gcode": ".gcode",
          "depth photo": ".jpg"}


def _seed(files: Path, where: str) -> bytes:
    name = SEEDS[where]
    if name:
        return (files / name).read_bytes()
    if where == "relief params":
        return b"alpha = 0.5\nbeta = 1.0\nfocal_depth = 0.4\n"
    if where == "print gcode":
        return b";FLAVOR:Marlin\nG28\nG92 E0\nG1 Z0.3 F600\nG1 X10 Y10 E0.5 F1200\nG1 X20 Y10 E1 F1200\n"  # no waits
    return (REPO / "profiles" / "printers" / "ultimaker2_plus.toml").read_bytes()


@pytest.mark.parametrize("where", list(BROKEN))
@FAST
@given(data=st.data())
def test_random_broken_files_give_a_result_or_one_line(files, capfd, tmp_path, where, data):
    seed = _seed(files, where)
    broken = tmp_path / f"broken{SUFFIX.get(where, '.png')}"
    broken.write_bytes(data.draw(_broken_file(seed), label="file"))
    rc, err = _fab_in_process(capfd, *BROKEN[where](files, tmp_path, broken))
    if where == "print gcode" and rc == EXIT_PRINTER_FAULT:  # a file pre-flight let through, and no printer there
        assert "cannot open the port" in err and len(err.strip().splitlines()) == 1, err
    elif rc != 0:
        _assert_one_error_line(rc, err)


def test_a_phone_depth_photo_too_small_for_a_relief_is_refused_by_depth(tmp_path):
    from tests.phone_files import gdepth_jpeg

    tiny = tmp_path / "tiny.jpg"
    tiny.write_bytes(gdepth_jpeg(np.full((4, 4, 3), 128, np.uint8), np.full((4, 4), 2.0))[0])
    result = run_fab("depth", tiny, "-o", tmp_path / "d.png")
    assert_one_line_error(result, "tiny.jpg", "too small")
    assert not (tmp_path / "d.png").exists()
