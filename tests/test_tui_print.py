"""The print step against the simulated printer on a real pty: G-code by hand and its reply, cancel
and emergency stop behind one confirming key, a reset mid-print and the offer to resume."""

from __future__ import annotations

import numpy as np
import pytest

from tests.tui_support import async_test, isolated, screen_text, wait_for  # noqa: F401 (fixture)


def ramp_gcode(folder, width_mm: float):
    """A real G-code file for a ramp: fab.solid → slicer → write_gcode, as the slice step does."""
    import profiles
    from fab.solid import make_solid
    from slicer import SliceSettings, slice_solid
    from slicer.gcode import write_gcode

    printer, material = profiles.load_printer("ultimaker2"), profiles.load_material("pla")
    ramp = np.tile(np.linspace(0.0, 1.0, 40, dtype=np.float32), (30, 1))
    solid = make_solid(ramp, printer, width_mm=width_mm, relief_mm=1.2, base_mm=0.9)
    result = slice_solid(solid, printer, material, settings=SliceSettings(layer_mm=0.3))
    path = folder / f"ramp-{width_mm:g}mm.gcode"
    write_gcode(result, path, "usb")
    return path


@pytest.fixture
def small_gcode(isolated):
    """About 600 lines: prints in a few seconds."""
    return ramp_gcode(isolated, 12.0)




async def connect_at_print_step(pilot, gcode_path, until: str = "printing", timeout_s: float = 30.0):
    """The print step on ``gcode_path``, printing (s) on the simulated printer, once its job is
    in state ``until``."""
    app = pilot.app
    app.gcode_path, app.gcode_flavor = gcode_path, "usb"
    app.action_goto("print")
    step = app.step("print")
    # the key must reach the Print step, not the step left (a loaded machine switches late)
    await wait_for(pilot, lambda: app.current == "print" and app.focused is not None
                   and step in app.focused.ancestors_with_self)
    await pilot.press("s")
    await wait_for(pilot, lambda: step.state == until, timeout_s=timeout_s)
    return step


def slow_link_app(folder):
    """A slow link (9600 baud, some 40 lines a second) keeps the job running while the test acts on it."""
    from fab.tui.app import FabApp

    return FabApp(start_dir=folder / "photos", out_dir=folder / "out", sim_time_scale=2000.0, sim_baud=9600)


@async_test
async def test_a_line_by_hand_shows_the_reply_and_cancel_asks_first(isolated, small_gcode):
    app = slow_link_app(isolated)
    async with app.run_test(size=(100, 32)) as pilot:
        step = await connect_at_print_step(pilot, small_gcode)
        await pilot.press("p")
        await wait_for(pilot, lambda: step.state == "paused")
        await pilot.press("g", *"M115", "enter")
        await wait_for(pilot, lambda: "FIRMWARE_NAME" in screen_text(app))
        assert "> M115" in screen_text(app)
        await pilot.press("escape", "p")
        await wait_for(pilot, lambda: step.state == "printing")
        await pilot.press("x")
        assert "press y within" in screen_text(app) and step.state == "printing"
        await pilot.press("y")
        await wait_for(pilot, lambda: step.state == "cancelled", timeout_s=30)
        assert "CANCELLED" in screen_text(app)
        assert step.simulator.firmware.hotend_target_c == 0  # the heaters are off
        await pilot.press("ctrl+q")


@async_test
async def test_emergency_stop_needs_its_confirming_key(isolated, small_gcode):
    app = slow_link_app(isolated)
    async with app.run_test(size=(100, 32)) as pilot:
        step = await connect_at_print_step(pilot, small_gcode)
        await pilot.press("exclamation_mark")
        assert "EMERGENCY STOP" in screen_text(app)
        await pilot.press("n")  # any other key: nothing happens
        await pilot.pause(0.2)
        assert step.state == "printing"
        await pilot.press("exclamation_mark", "y")
        await wait_for(pilot, lambda: step.state in ("stopped", "halted"), timeout_s=30)
        await pilot.press("ctrl+q")


@async_test
async def test_after_a_reset_the_print_resumes_from_the_last_layer(isolated, small_gcode):
    from printer.simulator import Faults

    from fab.tui.app import FabApp

    app = FabApp(start_dir=isolated / "photos", out_dir=isolated / "out",
                 simulator_options={"time_scale": 2000.0, "faults": Faults(reset_after=450)})
    async with app.run_test(size=(100, 32)) as pilot:
        step = await connect_at_print_step(pilot, small_gcode, until="reset", timeout_s=60)
        layer = step.resume_layer
        assert layer is not None and layer > 0
        assert f"press r to resume in layer {layer + 1}" in screen_text(app)  # counted from 1
        await pilot.press("r")
        await wait_for(pilot, lambda: step.state == "done", timeout_s=60)
        assert "DONE" in screen_text(app)
        await pilot.press("ctrl+q")


@async_test
async def test_a_cold_extrusion_stop_is_shown_with_the_resume_offer(isolated):
    """A file that lets the hot end cool mid-print: the printer refuses to extrude; the print step
    says so in the firmware's words and offers the resume."""
    from fab.tui.app import FabApp
    from tests.test_printer_um2_replies import layered

    path = isolated / "cools.gcode"
    path.write_text("\n".join([";FLAVOR:Marlin"] + layered(layers=3, per_layer=20, cool_at=1)) + "\n")
    app = FabApp(start_dir=isolated / "photos", out_dir=isolated / "out", simulator_options={"time_scale": 2000.0})
    async with app.run_test(size=(120, 40)) as pilot:
        step = await connect_at_print_step(pilot, path, until="halted", timeout_s=60)
        text = screen_text(app)
        assert "cold extrusion prevented" in text and step.resume_layer is not None, text
        assert f"resume in layer {step.resume_layer + 1}" in text, text
        await pilot.press("ctrl+q")
