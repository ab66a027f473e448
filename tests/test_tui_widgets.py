"""The TUI's own pieces: the half-block image, the parameter panel, errors, memory, ports, cancel."""

from __future__ import annotations

import json
import logging
import time

import numpy as np
import pytest
from textual.app import App, ComposeResult

from fab.errors import FabError
from fab.tui import config, ports
from fab.tui.errors import describe, setup_logging
from fab.tui.image import ImageView, to_rgb
from fab.tui.params import ParamPanel, ParamSpec, parse_value
from tests.tui_support import async_test, isolated, screen_text, wait_for  # noqa: F401 (fixture)


class OneWidget(App):
    def __init__(self, widget):
        super().__init__()
        self.widget = widget
        self.messages = []

    def compose(self) -> ComposeResult:
        yield self.widget

    def on_image_view_picked(self, event):
        self.messages.append(("picked", event.x_px, event.y_px))

    def on_param_panel_changed(self, event):
        self.messages.append(("changed", event.name, event.value))


def gradient(rows=40, cols=60) -> np.ndarray:
    """Red along x, green along y: every pixel says where it is."""
    img = np.zeros((rows, cols, 3), np.uint8)
    img[..., 0] = (np.arange(cols) * 255 // (cols - 1))[None, :]
    img[..., 1] = (np.arange(rows) * 255 // (rows - 1))[:, None]
    return img


def test_to_rgb_stretches_a_map_and_marks_unknown_pixels():
    depth = np.array([[1.0, 2.0], [3.0, np.inf]], np.float32)
    mask = np.isfinite(depth)
    rgb = to_rgb(depth, mask=mask)
    assert rgb.dtype == np.uint8 and rgb.shape == (2, 2, 3)
    assert rgb[0, 0, 0] == 0 and rgb[1, 0, 0] == 255 and 120 <= rgb[0, 1, 0] <= 135
    assert tuple(rgb[1, 1]) == (40, 0, 40)


@async_test
async def test_half_blocks_show_the_image_pixels_and_a_click_picks_the_pixel_under_it():
    img = gradient()
    view = ImageView(img, pickable=True)
    app = OneWidget(view)
    async with app.run_test(size=(30, 10)) as pilot:
        await pilot.pause()
        # 60×40 px into 30×10 cells: scale 0.5, each cell 2 px wide and (two half-blocks) 4 px tall
        strip = view.render_line(3)
        segments = [s for s in strip if s.text == "▀"]
        assert len(segments) == 30
        cell = segments[7]
        # the top half of cell (7, 3) covers pixels x 14–15, y 12–13; the bottom half y 14–15
        top = cell.style.color.triplet
        bottom = cell.style.bgcolor.triplet
        assert abs(top.red - img[12:14, 14:16, 0].mean()) <= 2 and abs(top.green - img[12:14, 14:16, 1].mean()) <= 2
        assert abs(bottom.green - img[14:16, 14:16, 1].mean()) <= 2
        assert bottom.green > top.green
        # a click on cell (7, 3) picks the image pixel at its centre
        await pilot.click(ImageView, offset=(7, 3))
        await pilot.pause()
        assert app.messages == [("picked", 15, 14)]
        assert view.cursor == (15, 14)


@pytest.mark.parametrize("rows,cols,width,height", [(40, 60, 30, 10), (100, 37, 23, 9), (7, 300, 80, 24)])
@async_test
async def test_every_cell_maps_to_the_pixel_at_its_centre(rows, cols, width, height):
    """cell_to_pixel against the obvious computation, on odd sizes and aspect ratios."""
    view = ImageView(gradient(rows, cols), pickable=True)
    app = OneWidget(view)
    async with app.run_test(size=(width, height)) as pilot:
        await pilot.pause()
        scale = min(width / cols, 2 * height / rows)
        drawn_cols = max(1, min(width, round(cols * scale)))
        drawn_rows = max(2, min(2 * height, round(rows * scale)))
        drawn_rows += drawn_rows % 2
        x0 = (width - drawn_cols) // 2
        for cy in range(height):
            for cx in range(width):
                got = view.cell_to_pixel(cx, cy)
                inside = x0 <= cx < x0 + drawn_cols and 2 * cy < drawn_rows
                if not inside:
                    assert got is None, (cx, cy)
                    continue
                want = (min(int((cx - x0 + 0.5) / scale), cols - 1), min(int((2 * cy + 1) / scale), rows - 1))
                assert got == want, (cx, cy)
                # and the cursor drawn for that pixel lands back on the same cell
                assert view.pixel_to_cell(*got) == (cx, cy)


@async_test
async def test_where_the_terminal_has_the_kitty_protocol_the_picture_goes_as_pixels(monkeypatch):
    """The image-protocol path: the picture is sent to the terminal as a PNG of real pixels (Kitty's
    graphics protocol, through textual-image) and the cells hold the protocol's placeholders."""
    pytest.importorskip("textual_image", reason="textual-image (a dependency of fab) is not installed here")
    import base64
    import io
    import re
    import sys

    import cv2

    sent = io.StringIO()
    monkeypatch.setattr(sys, "__stdout__", sent)  # what textual-image writes to the terminal itself
    img = gradient(40, 60)
    view = ImageView(img, protocol="tgp")
    app = OneWidget(view)
    async with app.run_test(size=(30, 10)) as pilot:
        await pilot.pause(0.2)
        text = screen_text(app)
        assert chr(0x10EEEE) in text and "▀" not in text  # placeholders, no half-blocks
        messages = re.findall(r"\x1b_G([^;]*);?(.*?)\x1b\\", sent.getvalue())
        payload = "".join(data for keys, data in messages if "f=100" in keys)
        png = cv2.imdecode(np.frombuffer(base64.b64decode(payload), np.uint8), cv2.IMREAD_UNCHANGED)
        assert png is not None and png.shape[1] / png.shape[0] == pytest.approx(60 / 40, rel=0.1)
        # the pixels are the picture's: red grows to the right, green downwards
        rgb = png[..., 2::-1] if png.ndim == 3 else png
        assert rgb[png.shape[0] // 2, -1, 0] > rgb[png.shape[0] // 2, 0, 0] + 200
        assert rgb[-1, png.shape[1] // 2, 1] > rgb[0, png.shape[1] // 2, 1] + 200


def test_without_a_protocol_or_to_pick_on_pictures_stay_in_cells():
    from fab.tui import pictures

    assert ImageView(gradient(), protocol=None).protocol is None
    assert ImageView(gradient(), protocol="tgp", pickable=True).protocol is None  # the cursor needs cells
    assert ImageView(gradient()).protocol == pictures.MODE


@async_test
async def test_the_cursor_moves_cell_by_cell_and_enter_picks():
    view = ImageView(gradient(), pickable=True)
    app = OneWidget(view)
    async with app.run_test(size=(30, 10)) as pilot:
        view.focus()
        await pilot.press("right")  # the first key shows the cursor in the middle
        assert view.cursor == (30, 20)
        await pilot.press("right", "right", "down", "enter")
        assert view.cursor == (34, 24)
        await pilot.pause()
        assert app.messages == [("picked", 34, 24)]
        line = "".join(s.text for s in view.render_line(view.pixel_to_cell(34, 24)[1]))
        assert "╋" in line


SPECS = [
    ParamSpec("alpha", 0.5, "α", "", "weight of the base layer", 0.0, 10.0),
    ParamSpec("bins", 256, "B", "", "histogram bins", 2, 4096),
    ParamSpec("flavor", "usb", "flavour", choices=("usb", "sd")),
]


def test_values_are_parsed_with_their_type_and_range():
    assert parse_value(SPECS[0], " 1.25 ") == 1.25
    assert parse_value(SPECS[1], "64") == 64 and isinstance(parse_value(SPECS[1], "64"), int)
    for spec, text, reason in [(SPECS[0], "11", "above the maximum 10"), (SPECS[0], "-1", "below the minimum 0"),
                               (SPECS[1], "6.5", "not a whole number"), (SPECS[0], "abc", "not a number"),
                               (SPECS[0], "nan", "finite")]:
        with pytest.raises(ValueError, match=reason):
            parse_value(spec, text)


@async_test
async def test_the_panel_shows_meanings_and_takes_a_value_only_when_committed_and_valid():
    panel = ParamPanel(SPECS)
    app = OneWidget(panel)
    async with app.run_test(size=(80, 10)) as pilot:
        await pilot.pause()
        text = screen_text(app)
        assert "α" in text and "weight of the base layer" in text and "histogram bins" in text
        await pilot.click("#p-alpha")
        await pilot.press("end", "backspace", "backspace", "backspace", "2", "0")
        await pilot.pause()
        assert "above the maximum 10" in screen_text(app)  # flagged at once
        assert app.messages == [] and panel.values["alpha"] == 0.5  # neither 2 nor 20 was taken
        await pilot.press("enter")  # an invalid value is not committed, and the focus stays
        await pilot.pause()
        assert app.messages == [] and app.focused.id == "p-alpha" and panel.errors()
        await pilot.press("backspace")
        await pilot.pause()
        assert "above the maximum" not in screen_text(app) and app.messages == []
        await pilot.press("enter")
        await pilot.pause()
        assert app.messages == [("changed", "alpha", 2.0)] and app.focused.id == "p-bins"
        await pilot.press("ctrl+u", "1", "2", "8")  # 1, 12 and 128 on the way: only 128 counts
        await pilot.press("tab")  # leaving the field commits it
        await pilot.pause()
        assert app.messages[1:] == [("changed", "bins", 128)] and not panel.errors()


def test_settings_are_remembered_in_the_xdg_config_directory(isolated):
    assert config.config_path() == isolated / "config" / "fab" / "tui.json"
    assert config.load() == {}
    config.save({"printer": "ultimaker2", "relief": {"alpha": np.float32(0.25)}})
    assert json.loads((isolated / "config" / "fab" / "tui.json").read_text()) == {
        "printer": "ultimaker2", "relief": {"alpha": 0.25}}
    assert config.load()["relief"]["alpha"] == 0.25
    config.config_path().write_text("{ not json")
    assert config.load() == {}


def test_errors_are_one_line_with_the_traceback_in_the_log(isolated):
    path = setup_logging()
    assert path == isolated / "state" / "fab" / "tui.log"
    assert describe(FabError("photo.png", "cannot read the image")) == "photo.png: cannot read the image"
    try:
        {}["missing"]
    except KeyError as err:
        line = describe(err)
    assert line.startswith("internal error: KeyError:") and str(path) in line and "\n" not in line
    for handler in logging.getLogger("fab").handlers:
        handler.flush()
    logged = path.read_text()
    assert "Traceback" in logged and "{}[\"missing\"]" in logged


def test_ports_come_from_pyserial_with_the_simulated_printer_last(monkeypatch):
    from serial.tools import list_ports_common

    fake = []
    for device, vid in (("/dev/ttyS0", None), ("/dev/ttyACM0", 0x2341)):
        info = list_ports_common.ListPortInfo(device, skip_link_detection=True)
        info.vid, info.description = vid, "Arduino Mega" if vid else "n/a"
        fake.append(info)
    monkeypatch.setattr("serial.tools.list_ports.comports", lambda: fake)
    assert ports.list_ports() == [("/dev/ttyACM0  Arduino Mega", "/dev/ttyACM0"), ("/dev/ttyS0", "/dev/ttyS0"),
                                  ("simulated printer", ports.SIMULATED)]


@async_test
async def test_long_work_runs_in_a_worker_that_escape_cancels(isolated):
    """The UI keeps answering while a job runs, and Esc stops the job at its next progress event."""
    from fab.tui.app import FabApp

    app = FabApp(start_dir=isolated / "photos", out_dir=isolated / "out")
    steps = []

    def slow(progress):
        # long enough (60 s) that only Esc can end it, even on a loaded machine
        for i in range(6000):
            progress("counting", i / 6000)
            steps.append(i)
            time.sleep(0.01)
        return "finished"

    async with app.run_test(size=(80, 24)) as pilot:
        step = app.step("input")
        step.run_job("counting", slow, lambda result: step.show_info(result))
        await wait_for(pilot, lambda: len(steps) > 5 and "counting … (Esc cancels)" in screen_text(app))
        await pilot.press("f2")  # the UI answers while the job runs
        assert app.current == "relief"
        await pilot.press("f3", "f1")  # typed fast: the second key wins, focus and all
        await wait_for(pilot, lambda: app.current == "input" and app.focused is not None
                       and step in app.focused.ancestors_with_self)
        await pilot.press("escape")
        await wait_for(pilot, lambda: "cancelled" in screen_text(app))
        stopped_at = len(steps)
        await pilot.pause(0.2)
        assert len(steps) <= stopped_at + 1 < 6000
        assert "finished" not in screen_text(app)


@async_test
async def test_a_failing_job_shows_one_readable_line(isolated):
    from fab.tui.app import FabApp

    app = FabApp(start_dir=isolated / "photos", out_dir=isolated / "out")

    def fails(progress):
        raise FabError("depth.png", "depth map has no valid pixels")

    async with app.run_test(size=(80, 24)) as pilot:
        app.step("input").run_job("loading", fails)
        await wait_for(pilot, lambda: "depth.png: depth map has no valid pixels" in screen_text(app))
        assert "Traceback" not in screen_text(app)


def _write_photo_and_depth(folder):
    import cv2

    rows, cols = 60, 80
    photo = np.zeros((rows, cols, 3), np.uint8)
    photo[:, :, 1] = np.arange(cols, dtype=np.uint8)[None, :] * 3
    depth = np.tile(np.linspace(1.0, 5.0, cols, dtype=np.float32), (rows, 1))
    depth[10:20, 10:20] = np.nan  # unknown: filled by the loader, reported in the mask
    cv2.imwrite(str(folder / "a_photo.png"), photo)
    np.save(folder / "b_depth.npy", depth)
    (folder / "c_broken.npy").write_bytes(b"not a numpy file")


@async_test
async def test_an_image_and_its_depth_are_picked_from_the_file_tree(isolated):
    from textual.widgets import DirectoryTree

    from fab.tui.app import FabApp

    from fab.depth.files import load_image_and_depth
    _write_photo_and_depth(isolated / "photos")
    app = FabApp(start_dir=isolated / "photos", out_dir=isolated / "out")
    async with app.run_test(size=(100, 30)) as pilot:
        await wait_for(pilot, lambda: len(app.query_one(DirectoryTree).root.children) == 3)
        await pilot.press("down", "enter", "down", "enter")  # the first file is the image, the next its depth
        assert app.query_one("#in-image").value.endswith("a_photo.png")
        assert app.query_one("#in-depth").value.endswith("b_depth.npy")
        await pilot.press("l")
        await wait_for(pilot, lambda: app.depth is not None)
        expected = load_image_and_depth(isolated / "photos" / "a_photo.png", isolated / "photos" / "b_depth.npy")
        assert np.array_equal(app.depth.depth, expected.depth)
        assert "80×60 px" in screen_text(app) and "98 % measured" in screen_text(app), screen_text(app)
        # a broken depth file: one readable line naming it, nothing else changes
        await pilot.press("down", "d", "l")
        await wait_for(pilot, lambda: "c_broken.npy" in str(app.step("input").query_one("#status").render()))
        text = screen_text(app)
        assert "✖" in text and "Traceback" not in text
        assert np.array_equal(app.depth.depth, expected.depth)


def _photo_sequence(folder):
    import cv2

    from fab.sample import motorcycle

    sample = motorcycle()
    (folder / "sequence").mkdir()
    cv2.imwrite(str(folder / "sequence" / "a_left.png"), sample.left_bgr)
    cv2.imwrite(str(folder / "sequence" / "b_right.png"), sample.right_bgr)


@async_test
async def test_a_photo_folder_is_reconstructed_with_its_steps_listed(isolated):
    from textual.widgets import DirectoryTree, RichLog

    from fab.tui.app import FabApp

    _photo_sequence(isolated / "photos")
    app = FabApp(start_dir=isolated / "photos", out_dir=isolated / "out")
    async with app.run_test(size=(100, 30)) as pilot:
        await wait_for(pilot, lambda: len(app.query_one(DirectoryTree).root.children) == 1)
        await pilot.press("down", "i")  # the folder under the cursor is the photo sequence
        assert app.query_one("#in-image").value.endswith("sequence")
        await pilot.press("l")
        await wait_for(pilot, lambda: app.depth is not None, timeout_s=60)
        steps = "\n".join(str(line.text) for line in app.query_one("#in-steps", RichLog).lines)
        for stage in ("finding features", "placing the cameras", "dense matching"):
            assert f"· {stage}" in steps, steps
        assert app.depth.depth.shape == (500, 741) and "2 photos" in app.depth.source
