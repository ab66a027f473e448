"""Snapshot tests of each step's screen at 80×24 and at 160×48 (pytest-textual-snapshot; update with
``pytest tests/test_tui_snapshots.py --snapshot-update`` after looking at the report).

Determinism: the file tree starts in a folder of fixed content and outputs go to a relative folder.
The pictures are of the screens, not of the pipeline's numbers: before each picture the previews get a
fixed test pattern (of a fixed size) and the figures the pipeline computed become '#', so a better relief, mesher or
slicer in another room does not change these snapshots (the flow test checks the real results)."""

from __future__ import annotations

import re

import numpy as np
import pytest

from tests.tui_support import async_test, isolated, wait_for  # noqa: F401 (fixture)

SIZES = {"80x24": (80, 24), "160x48": (160, 48)}


@pytest.fixture
def app(isolated, monkeypatch):
    from fab.tui.app import FabApp

    photos = isolated / "photos"
    for name in ("IMG_0001.jpg", "IMG_0002.jpg", "depth.png"):
        (photos / name).write_bytes(b"")
    (photos / "sequence").mkdir()
    monkeypatch.chdir(isolated)
    # a small relief in thick layers, so the walk to each step is quick
    from fab.tui import config

    config.save({"mesh": {"width_mm": 12.0, "relief_mm": 1.5}, "slice": {"layer_mm": 0.3}})
    return FabApp(start_dir="photos", out_dir="out", sim_time_scale=2000.0)


async def tree_loaded(pilot):
    from textual.widgets import DirectoryTree

    await wait_for(pilot, lambda: len(pilot.app.query_one(DirectoryTree).root.children) == 4)


FIGURES = ("#rf-timing", "#ms-info", "#sl-info", "#sl-layer", "#status")


def steady(app, step: str) -> None:
    """Replace what the pipeline computed on this step's screen by fixed stand-ins of the same shape."""
    from fab.tui.image import ImageView

    for view in app.step(step).query(ImageView):
        if view.image_size is not None:
            cols, rows = 64, 40
            pattern = np.zeros((rows, cols, 3), np.uint8)
            pattern[..., 0] = np.linspace(0, 255, cols)[None, :]
            pattern[..., 1] = np.linspace(0, 255, rows)[:, None]
            view.set_image(pattern)
    for selector in FIGURES:
        for label in app.step(step).query(selector):
            label.update(re.sub(r"\d[\d.,:]*", "#", str(label.render())))
    from fab.tui.toolpaths import legend

    for label in app.step(step).query("#sl-legend"):
        label.update(legend(None))  # every kind: which ones a layer has is the slicer's business


@pytest.mark.parametrize("size", SIZES)
def test_input_step(app, snap_compare, size):
    assert snap_compare(app, terminal_size=SIZES[size], run_before=tree_loaded)


@pytest.mark.parametrize("size", SIZES)
@async_test
async def test_each_step_on_the_sample(app, snapshot, size):
    """One walk of the sample with the real pipeline, a picture of each step on arrival (one walk,
    not one per picture, keeps the suite fast)."""
    from pytest_textual_snapshot import SVGImageExtension

    svg = snapshot.use_extension(SVGImageExtension)
    mismatched = []
    async with app.run_test(size=SIZES[size]) as pilot:
        await tree_loaded(pilot)
        await pilot.press("s")
        await wait_for(pilot, lambda: app.depth is not None)
        for step in ["relief", "mesh", "slice", "print"]:
            await pilot.press("ctrl+n")
            await wait_for(pilot, lambda: app.current == step and not app.step(step).busy()
                           and (step != "relief" or app.preview_depth is app.depth)
                           and (step != "mesh" or app.solid is not None)
                           and (step != "slice" or app.slice_result is not None), timeout_s=90)
            steady(app, step)
            await pilot.pause(0.1)
            await pilot.wait_for_scheduled_animations()
            if not svg(name=f"{step}-{size}") == app.export_screenshot(title="fab"):
                mismatched.append(step)
    assert not mismatched, f"screens differ from their snapshots: {mismatched}"
