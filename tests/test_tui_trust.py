"""The bugs that would cost a print (issue 16), each driven the way a person at the printer meets it,
in Textual's pilot against the real slicer and the simulated printer on a real pty."""

from __future__ import annotations

import time

import numpy as np
import pytest

from tests.test_tui_print import connect_at_print_step as printing
from tests.tui_support import async_test, isolated, screen_text, wait_for  # noqa: F401 (fixture)


def make_app(folder, **kwargs):
    from fab.tui import config
    from fab.tui.app import FabApp

    config.save({"slice": {"layer_mm": 0.3, "infill_percent": 20}})  # thick layers: quick slices
    options = {"time_scale": 2000.0, **kwargs.pop("simulator_options", {})}
    return FabApp(start_dir=folder / "photos", out_dir=folder / "out", simulator_options=options, **kwargs)


def ramp_solid(printer, width_mm: float = 12.0):
    from fab.solid import make_solid

    ramp = np.tile(np.linspace(0.0, 1.0, 40, dtype=np.float32), (30, 1))
    return make_solid(ramp, printer, width_mm=width_mm, relief_mm=1.2, base_mm=0.9)


async def at_slice(pilot, width_mm: float = 12.0):
    """The Slice step with a small ramp's solid, sliced once."""
    app = pilot.app
    app.set_solid(None, ramp_solid(app.printer, width_mm), None)
    app.action_goto("slice")
    await wait_for(pilot, lambda: app.slice_result is not None and not app.step("slice").busy(), timeout_s=60)
    return app.step("slice")


async def type_into(pilot, field: str, text: str, *, then: str | None = "enter"):
    pilot.app.query_one(f"#p-{field}").focus()
    await pilot.pause()
    await pilot.press("ctrl+u", *text)
    if then:
        await pilot.press(then)
    await pilot.pause()


def status(app, step: str) -> str:
    return str(app.step(step).query_one("#status").render())


# 1 -----------------------------------------------------------------------------------------------------
@async_test
async def test_a_value_takes_effect_only_when_committed_and_valid(isolated):
    from fab.tui import config

    app = make_app(isolated)
    async with app.run_test(size=(100, 32)) as pilot:
        step = await at_slice(pilot)
        sliced = app.slice_result
        await type_into(pilot, "infill_percent", "150", then=None)
        field = app.query_one("#p-infill_percent")
        assert field.has_class("-invalid") and "above the maximum 100" in screen_text(app)
        await pilot.press("enter")
        await pilot.pause(1.0)  # longer than the re-slice's pause after a change
        # nothing of 1, 15 or 150 was taken: no slice, nothing remembered, the old G-code stands
        assert app.slice_result is sliced and not step.busy()
        assert config.load()["slice"]["infill_percent"] == 20
        await pilot.press("ctrl+n")  # the invalid field blocks the way on
        await pilot.pause()
        assert app.current == "slice" and "correct it to go on" in status(app, "slice")
        await type_into(pilot, "infill_percent", "50")
        await wait_for(pilot, lambda: app.slice_result is not None and not step.busy(), timeout_s=60)
        assert app.slice_result.settings.infill_percent == 50
        assert config.load()["slice"]["infill_percent"] == 50


@async_test
async def test_relief_fields_are_checked_by_the_pipeline_and_flagged(isolated):
    from fab.relief.params import ReliefParams

    app = make_app(isolated)
    async with app.run_test(size=(100, 32)) as pilot:
        app.params = ReliefParams()
        await app.step("relief").reset_params(app.params)
        app.action_goto("relief")
        await pilot.pause()
        await type_into(pilot, "bins", "128", then=None)
        assert "not 1" not in screen_text(app)  # the keys on the way (1, 12) are not values
        await pilot.press("enter")
        await pilot.pause()
        assert app.params.bins == 128
        await type_into(pilot, "alpha", "-1")  # refused by ReliefParams itself: the field says so
        assert app.query_one("#p-alpha").has_class("-invalid") and app.params.alpha == 1.0
        assert "alpha must not be negative" in screen_text(app)
        await type_into(pilot, "edge_tau", "-3")
        assert "edge_tau" in screen_text(app)
        await type_into(pilot, "edge_tau", "0.2")
        await type_into(pilot, "alpha", "0.5")
        assert app.params.edge_tau == 0.2 and app.params.alpha == 0.5
        assert "must" not in screen_text(app)  # the errors went with the fixes (8.)


# 2 -----------------------------------------------------------------------------------------------------
@async_test
async def test_f5_prints_exactly_the_g_code_that_f4_shows(isolated):
    from printer.gcode import read_job

    app = make_app(isolated)
    async with app.run_test(size=(100, 32)) as pilot:
        step = await at_slice(pilot)
        before = read_job(app.gcode_path.read_text().splitlines())
        await type_into(pilot, "infill_percent", "5")
        await pilot.press("f5", "s")  # at once: the slice for 5 % is still to come or running
        printer = app.step("print")
        await wait_for(pilot, lambda: printer.job is not None and printer.state in ("printing", "done"), timeout_s=60)
        assert app.slice_result.settings.infill_percent == 5 and not step.busy()
        on_disk = read_job(app.gcode_path.read_text().splitlines())
        assert [jl.command for jl in printer.gcode_job.lines] == [jl.command for jl in on_disk.lines]
        assert [jl.command for jl in on_disk.lines] != [jl.command for jl in before.lines]
        await wait_for(pilot, lambda: printer.state == "done", timeout_s=60)


# 3 -----------------------------------------------------------------------------------------------------
@async_test
async def test_escape_on_a_dropdown_or_switch_leaves_it_and_cancels_nothing(isolated, monkeypatch):
    app = make_app(isolated)
    async with app.run_test(size=(100, 32)) as pilot:
        step = await at_slice(pilot)
        footer = lambda: screen_text(app).splitlines()[-1]  # noqa: E731
        import slicer

        real = slicer.slice_solid

        def slow(*args, progress, **kwargs):  # long enough to be caught running
            for i in range(150):
                progress("slicing", i / 150)
                time.sleep(0.01)
            return real(*args, progress=progress, **kwargs)

        monkeypatch.setattr(slicer, "slice_solid", slow)

        select = app.query_one("#p-flavor")
        select.focus()
        await pilot.press("enter")  # open the dropdown
        await pilot.pause()
        await pilot.press("down", "enter")  # sd: a new slice starts after a short pause
        await wait_for(pilot, lambda: step.busy(), timeout_s=10)
        assert app.focused is select and "Cancel" not in footer()
        await pilot.press("escape")  # on the dropdown: Esc only leaves it
        await wait_for(pilot, lambda: not step.busy(), timeout_s=60)
        assert app.slice_result is not None and app.gcode_flavor == "sd" == select.value
        assert "(sd)" in screen_text(app) and "cancelled" not in status(app, "slice")
        # on a switch, the same
        switch = app.query_one("#p-variable_layers")
        switch.focus()
        await pilot.press("space")
        await wait_for(pilot, lambda: step.busy(), timeout_s=10)
        await pilot.press("escape")
        await wait_for(pilot, lambda: not step.busy(), timeout_s=60)
        assert app.slice_result is not None and app.slice_result.settings.variable_layers == switch.value
        # elsewhere, while a slice runs, Esc cancels it, as the footer says; the summary says so too
        app.query_one("#sl-view").focus()
        await pilot.press("s")
        await wait_for(pilot, lambda: step.busy() and "Cancel" in footer(), timeout_s=10)
        await pilot.press("escape")
        await pilot.pause()
        assert not step.busy() and "not sliced for these values" in screen_text(app) and app.gcode_path is None


# 4 -----------------------------------------------------------------------------------------------------
@pytest.fixture
def gcode(isolated):
    from tests.test_tui_print import ramp_gcode

    return ramp_gcode(isolated, 12.0)


@async_test
async def test_ctrl_q_during_a_print_asks_first(isolated, gcode):
    app = make_app(isolated, simulator_options={"baud": 9600})
    async with app.run_test(size=(100, 32)) as pilot:
        step = await printing(pilot, gcode)
        await pilot.press("ctrl+q")
        await pilot.pause()
        assert "A print is running" in screen_text(app) and step.state == "printing"
        await pilot.press("escape")  # keep printing
        await pilot.pause(0.3)
        assert "A print is running" not in screen_text(app) and step.state == "printing" and app.is_running
        simulator = step.simulator
        await pilot.press("ctrl+q", "y")  # cancel the print and quit
        await pilot.pause(0.5)
    assert not app.is_running and step.job.state == "cancelled"
    assert simulator is not None and step.simulator is None


# 5 -----------------------------------------------------------------------------------------------------
@async_test
async def test_a_confirmation_counts_down_and_clears_when_it_expires(isolated, gcode, monkeypatch):
    from fab.tui.steps import print as print_step

    monkeypatch.setattr(print_step, "CONFIRM_S", 3.0)  # short, yet long enough for a loaded machine
    app = make_app(isolated, simulator_options={"baud": 9600})
    async with app.run_test(size=(100, 32)) as pilot:
        step = await printing(pilot, gcode)
        await pilot.press("p")  # paused, the job waits as long as the test needs
        await wait_for(pilot, lambda: step.state == "paused", timeout_s=30)
        for key, words in (("x", "cancel the print?"), ("exclamation_mark", "EMERGENCY STOP")):
            await pilot.press(key)
            import re

            def prompt():
                return str(step.query_one("#pr-confirm").render())

            # waited for, not slept on: at load 17 a fixed 0.1 s pause read the screen before the key
            await wait_for(pilot, lambda: words in prompt(), timeout_s=2.5)
            assert re.search(r"press y within [123] s", prompt()), prompt()
            await wait_for(pilot, lambda: words not in screen_text(app), timeout_s=15)
            assert "not confirmed in time" in screen_text(app)
            await pilot.press("y")
            await pilot.pause(0.5)
            assert step.state == "paused"  # y after the prompt went does nothing
        await pilot.press("x", "y")
        await wait_for(pilot, lambda: step.state == "cancelled", timeout_s=30)


# 6 and 7 -------------------------------------------------------------------------------------------------
@async_test
async def test_resume_after_a_pulled_cable_picks_the_port_again_and_a_failed_try_changes_nothing(isolated, gcode):
    from printer.simulator import Faults

    app = make_app(isolated, simulator_options={"faults": Faults(disconnect_after=450)})
    async with app.run_test(size=(100, 32)) as pilot:
        step = await printing(pilot, gcode, until="disconnected", timeout_s=60)
        old_port = step._printed_on
        layer = step.resume_layer
        assert layer is not None and step.simulator.path != old_port  # a new pty, as a replugged cable
        text = screen_text(app)
        assert f"press r to resume in layer {layer + 1}" in text  # people count from 1 (7.)
        # a try that cannot open the port: the offer stays exactly as it was
        real_pick = step._pick_port
        step._pick_port = lambda: str(isolated / "no-such-port")
        for _ in range(2):
            await pilot.press("r")
            await wait_for(pilot, lambda: step.state == "failed", timeout_s=30)
            await pilot.pause(0.2)
            assert step.resume_layer == layer and f"resume in layer {layer + 1}" in screen_text(app), screen_text(app)
        step._pick_port = real_pick
        await pilot.press("r")
        await wait_for(pilot, lambda: step.state == "done", timeout_s=90)
        assert step._printed_on == step.simulator.path != old_port
        assert step.resume_layer is None and "resume in layer" not in screen_text(app)


@async_test
async def test_layers_are_counted_from_one_everywhere_people_read_them(isolated, gcode):
    from printer.simulator import Faults

    app = make_app(isolated, simulator_options={"faults": Faults(reset_after=450)})
    async with app.run_test(size=(100, 32)) as pilot:
        step = await printing(pilot, gcode, until="reset", timeout_s=60)
        layer = step.resume_layer
        text = screen_text(app)
        assert "offer resume at line" in text and f"press r to resume in layer {layer + 1}" in text
        assert f"resume in layer {layer} " not in text.replace("\n", " ")
        shown = str(step.query_one("#pr-progress-text").render())
        acked = step.job.acked_index
        assert f"layer {step.gcode_job.lines[acked].layer + 1}/{step.gcode_job.layer_count}" in shown
    # the Slice step: label and picture agree, and the picture carries no caption of its own
    app = make_app(isolated)
    async with app.run_test(size=(100, 32)) as pilot:
        slicer = await at_slice(pilot)
        await pilot.press("right_square_bracket", "right_square_bracket")
        label = str(slicer.query_one("#sl-layer").render())
        assert label.startswith(f"layer 3/{len(slicer.paths)}") and slicer.layer_index == 2
        assert f"z {slicer.paths[2].z_mm:.2f} mm" in label


# 8 -----------------------------------------------------------------------------------------------------
@async_test
async def test_error_lines_go_when_the_cause_is_fixed(isolated, gcode):
    app = make_app(isolated, simulator_options={"baud": 9600})
    async with app.run_test(size=(100, 32)) as pilot:
        await at_slice(pilot)
        slicer = app.step("slice")
        app.query_one("#p-flavor").value = "sd"
        await wait_for(pilot, lambda: app.gcode_flavor == "sd" and not slicer.busy(), timeout_s=60)
        app.action_goto("print")
        step = app.step("print")
        await pilot.pause()
        await pilot.press("s")
        await pilot.pause(0.3)
        assert "UltiGCode" in status(app, "print")  # the sd file is refused, with its field named
        assert "flavour usb (F4 Slice)" in status(app, "print") and "--flavor" not in status(app, "print")
        app.query_one("#p-flavor").value = "usb"
        await pilot.pause()
        await pilot.press("s")
        await wait_for(pilot, lambda: step.state == "printing", timeout_s=60)
        assert "UltiGCode" not in screen_text(app)
        await pilot.press("exclamation_mark", "y")
        await wait_for(pilot, lambda: step.state in ("stopped", "halted"), timeout_s=30)
        assert "emergency stop" in status(app, "print")
        await wait_for(pilot, lambda: step.console is not None and step.console.state == "ready", timeout_s=30)
        await pilot.press("s")
        await wait_for(pilot, lambda: step.state == "printing", timeout_s=60)
        assert "emergency stop" not in status(app, "print")
        await pilot.press("x", "y")
        await wait_for(pilot, lambda: step.state == "cancelled", timeout_s=30)


# 9 -----------------------------------------------------------------------------------------------------
@async_test
async def test_the_small_things(isolated):
    import cv2

    app = make_app(isolated)
    photos = isolated / "photos"
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.pause()
        await pilot.press("e")  # F1 has fields too
        assert app.focused.id == "in-image"
        await pilot.press("escape")
        text = screen_text(app)
        assert "^b" in text.splitlines()[-1]  # the whole footer fits 80 columns
        # a file made after the start shows up in the tree
        cv2.imwrite(str(photos / "late.png"), np.zeros((8, 8), np.uint8))
        await wait_for(pilot, lambda: "late.png" in screen_text(app), timeout_s=10)
        # an empty file and a photo without depth are told as what they are, with what to do
        (photos / "empty.png").write_bytes(b"")
        app.query_one("#in-image").value = str(photos / "empty.png")
        await pilot.press("l")
        await pilot.pause()
        assert "the file is empty" in status(app, "input")
        app.query_one("#in-image").value = str(photos / "late.png")
        await pilot.press("l")
        await wait_for(pilot, lambda: "no embedded depth" in status(app, "input"), timeout_s=20)
        assert "press d" in status(app, "input")
        # no "Pick point" where nothing can be picked
        app.set_solid(None, ramp_solid(app.printer), None)
        app.action_goto("slice")
        await wait_for(pilot, lambda: app.slice_result is not None, timeout_s=60)
        app.query_one("#sl-view").focus()
        await pilot.pause()
        assert "Pick point" not in screen_text(app)
        # an error names the field on screen, not a command-line flag
        app.action_goto("mesh")
        await pilot.pause()
        from fab.errors import FabError

        app.step("mesh").show_error(FabError("--width-mm", "too wide for the bed; choose a smaller size, or --fit"))
        line = status(app, "mesh")
        assert "width (F3 Mesh)" in line and "fit bed (F3 Mesh)" in line and "--" not in line


@async_test
async def test_the_print_steps_lines_are_whole_at_80_columns(isolated, gcode):
    app = make_app(isolated, simulator_options={"baud": 9600})
    async with app.run_test(size=(80, 24)) as pilot:
        step = await printing(pilot, gcode)
        await pilot.press("x")
        await pilot.pause(0.2)
        left = lambda: " ".join(" ".join(line[:40] for line in screen_text(app).splitlines()).split())  # noqa: E731
        assert "cancel the print? (heaters off, head lifted clear) press y within" in left()
        await pilot.press("y")
        await wait_for(pilot, lambda: step.state == "cancelled", timeout_s=30)
        await wait_for(pilot, lambda: "CANCELLED — heaters off" in left(), timeout_s=10)
