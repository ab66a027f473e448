"""Snapshot tests of each step's screen at 80×24 (pytest-textual-snapshot; update with
``pytest tests/test_tui_snapshots.py --snapshot-update`` after looking at the report).

Determinism: the file tree starts in a folder of fixed content, outputs go to a relative folder,
and the one measured figure on screen (the preview's milliseconds) is replaced before the picture."""

from __future__ import annotations

import pytest

from tests.test_tui_flow import need_pipeline
from tests.tui_support import isolated, wait_for  # noqa: F401 (fixture)

SIZE = (80, 24)


@pytest.fixture
def app(isolated, monkeypatch):
    from fab.tui.app import FabApp

    photos = isolated / "photos"
    for name in ("IMG_0001.jpg", "IMG_0002.jpg", "depth.png"):
        (photos / name).write_bytes(b"")
    (photos / "sequence").mkdir()
    monkeypatch.chdir(isolated)
    return FabApp(start_dir="photos", out_dir="out", sim_time_scale=2000.0)


async def tree_loaded(pilot):
    from textual.widgets import DirectoryTree

    await wait_for(pilot, lambda: len(pilot.app.query_one(DirectoryTree).root.children) == 4)


async def at_step(pilot, name: str):
    """Walk the sample to step ``name`` with the real pipeline, then fix the timing figure."""
    app = pilot.app
    await tree_loaded(pilot)
    await pilot.press("s")
    await wait_for(pilot, lambda: app.depth is not None)
    order = ["relief", "mesh", "slice", "print"]
    for step in order[: order.index(name) + 1]:
        await pilot.press("ctrl+n")
        await wait_for(pilot, lambda: app.current == step and not app.step(step).busy()
                       and (step != "relief" or app.preview_depth is app.depth)
                       and (step != "mesh" or app.solid is not None)
                       and (step != "slice" or app.slice_result is not None), timeout_s=90)
    app.step("relief").query_one("#rf-timing").update("preview 192×130 px in 50 ms")
    await pilot.pause(0.2)


def test_input_step(app, snap_compare):
    assert snap_compare(app, terminal_size=SIZE, run_before=tree_loaded)


@pytest.mark.parametrize("step", ["relief", "mesh", "slice", "print"])
def test_step_on_the_sample(app, snap_compare, step):
    need_pipeline()

    async def run_before(pilot):
        await at_step(pilot, step)

    assert snap_compare(app, terminal_size=SIZE, run_before=run_before)
