"""The printer console of the Print step against the simulated printer on a real pty: connect
without printing, jog then M114, preheat and cool down with the chart following, the terminal's
filter, history and scrolling, a G-code file from the browser, reprint; and the monitor's arithmetic
(ETA without heating and pauses, filament, the chart's fixed scale) against hand-made cases."""

from __future__ import annotations

import datetime

import numpy as np
import pytest

from tests.tui_support import async_test, isolated, screen_text, wait_for  # noqa: F401 (fixture)


def make_app(folder, **options):
    from fab.tui.app import FabApp

    return FabApp(start_dir=folder / "photos", out_dir=folder / "out",
                  simulator_options={"time_scale": 200.0, **options})


async def connected(pilot):
    app = pilot.app
    app.action_goto("print")
    step = app.step("print")
    await pilot.pause()
    await pilot.press("c")
    await wait_for(pilot, lambda: step.console is not None and step.console.state == "ready", timeout_s=30)
    return step


def terminal_text(step) -> str:
    return "\n".join(str(line.text) for line in step.query_one("#pr-terminal").lines)


@async_test
async def test_connect_without_printing_polls_the_temperatures(isolated):
    app = make_app(isolated)
    async with app.run_test(size=(100, 32)) as pilot:
        step = await connected(pilot)
        await wait_for(pilot, lambda: "hot end   21.0 / 0 °C" in screen_text(app), timeout_s=10)
        chart = step.query_one("#pr-hotend-chart").history
        await wait_for(pilot, lambda: len(chart.samples) >= 2, timeout_s=10)  # polled again and again
        assert step.job is None and not step.simulator.executed[-1].command.startswith("G1")
        assert "CONNECTED" in screen_text(app)


@async_test
async def test_jog_then_m114_shows_the_position(isolated):
    app = make_app(isolated)
    async with app.run_test(size=(100, 32)) as pilot:
        step = await connected(pilot)
        await pilot.press("h")  # home all
        await pilot.press("j", "right", "up", "up")  # X+10, Y+20 at the 10 mm step; each move asks M114
        await wait_for(pilot, lambda: "position X 10.00  Y 20.00" in screen_text(app), timeout_s=20)
        fw = step.simulator.firmware
        assert (fw.state.x, fw.state.y) == (10.0, 20.0)
        await pilot.press("escape", "g", *"M114", "enter")
        import re

        await wait_for(pilot, lambda: re.search(r"X:\s*10\.00\s*Y:\s*20\.00", terminal_text(step)), timeout_s=20)
        assert "> M114" in terminal_text(step)


@async_test
async def test_preheat_from_the_material_then_cool_down_and_the_chart_follows(isolated):
    import profiles

    app = make_app(isolated, time_scale=400.0)
    pla = profiles.load_material("pla").material
    async with app.run_test(size=(100, 32)) as pilot:
        step = await connected(pilot)
        await pilot.press("w")
        fw = step.simulator.firmware
        await wait_for(pilot, lambda: fw.hotend_target_c == pla.hotend_c and fw.bed_target_c == pla.bed_c)
        await wait_for(pilot, lambda: f"/ {pla.hotend_c:.0f} °C" in screen_text(app), timeout_s=20)
        chart = step.query_one("#pr-hotend-chart").history
        await wait_for(pilot, lambda: chart.samples and chart.samples[-1][1] > 150, timeout_s=30)
        await pilot.press("0")  # cooldown: one key
        await wait_for(pilot, lambda: fw.hotend_target_c == 0 and fw.bed_target_c == 0)
        peak = max(s[1] for s in chart.samples)
        await wait_for(pilot, lambda: chart.samples[-1][1] < peak - 20, timeout_s=30)  # the reading falls
        assert chart.samples[-1][2] == 0.0  # and so did the target


@async_test
async def test_console_keys_are_refused_while_a_job_prints(isolated):
    from tests.test_tui_print import ramp_gcode

    app = make_app(isolated, time_scale=2000.0, baud=9600)
    path = ramp_gcode(isolated, 12.0)
    async with app.run_test(size=(100, 32)) as pilot:
        app.gcode_path, app.gcode_flavor = path, "usb"
        app.action_goto("print")
        step = app.step("print")
        await pilot.press("s")
        await wait_for(pilot, lambda: step.state == "printing", timeout_s=30)
        # past the file's own homing (its start code runs after the first-extrusion heat check)
        lines = path.read_text().splitlines()
        first_print = next(i for i, line in enumerate(lines) if line.startswith("G1") and " E" in line)
        homes = sum(line.startswith("G28") for line in lines[:first_print])
        await wait_for(pilot, lambda: sum(e.command.startswith("G28") for e in step.simulator.executed) >= homes,
                       timeout_s=30)
        before = len(step.simulator.executed)
        await pilot.press("h")
        await pilot.pause()
        assert "homing is refused while a job prints" in str(step.query_one("#status").render())
        await pilot.press("j", "right")
        await pilot.pause()
        assert "jogging is refused" in str(step.query_one("#status").render())
        assert not any(e.command.startswith("G28") for e in step.simulator.executed[before:])
        await pilot.press("x", "y")
        await wait_for(pilot, lambda: step.state == "cancelled", timeout_s=30)


@async_test
async def test_the_terminal_filters_temperatures_keeps_history_and_stops_following_when_scrolled_back(isolated):
    app = make_app(isolated)
    async with app.run_test(size=(100, 32)) as pilot:
        step = await connected(pilot)
        await pilot.press("g", *"M105", "enter")
        await pilot.pause(1.0)
        assert "T:" not in terminal_text(step)  # temperature reports hidden by default
        await pilot.press("escape", "f", "g", *"M105", "enter")
        await wait_for(pilot, lambda: "T:" in terminal_text(step), timeout_s=10)
        await pilot.press(*"M115", "enter")
        send = step.query_one("#pr-send")
        await pilot.press("up")
        assert send.value == "M115"
        await pilot.press("up")
        assert send.value == "M105"
        await pilot.press("down", "down")
        assert send.value == ""
        terminal = step.query_one("#pr-terminal")
        for i in range(60):
            step._write(f"line {i}")
        await pilot.pause()
        assert terminal.scroll_y == terminal.max_scroll_y > 0  # following the end
        terminal.scroll_to(y=0, animate=False)
        await pilot.pause()
        for i in range(5):
            step._write(f"more {i}")
        await pilot.pause()
        assert terminal.scroll_y == 0  # scrolled back: stays there
        terminal.scroll_end(animate=False)
        await pilot.pause()
        step._write("last")
        await pilot.pause()
        assert terminal.scroll_y == terminal.max_scroll_y  # at the end again: follows again


@async_test
async def test_a_gcode_file_from_the_browser_prints_after_its_preflight_and_reprints(isolated):
    from textual.widgets import DirectoryTree

    from tests.test_tui_print import ramp_gcode

    path = ramp_gcode(isolated / "photos", 12.0)
    bad = isolated / "photos" / "zz-outside.gcode"
    bad.write_text(";LAYER:0\nG1 X900 Y10 E1\n")
    app = make_app(isolated, time_scale=4000.0)
    async with app.run_test(size=(100, 32)) as pilot:
        await wait_for(pilot, lambda: len(app.query_one(DirectoryTree).root.children) == 2)
        await pilot.press("down", "enter")
        assert app.current == "print"
        step = app.step("print")
        assert step.chosen_path == path and path.name in screen_text(app)
        await pilot.press("s")
        await wait_for(pilot, lambda: step.state == "done", timeout_s=60)
        sent = [e.command for e in step.simulator.executed]
        assert step.print_path == path and len(step.job.job.lines) <= len(sent)
        await wait_for(pilot, lambda: step.console is not None and step.console.state == "ready", timeout_s=30)
        first = step.job
        await pilot.press("l")  # reprint the last job: a new job (593 lines take about a second: no waiting for "printing")
        await wait_for(pilot, lambda: step.job is not first and step.state == "done", timeout_s=60)
        # a file that does not suit the printer is refused before a byte is sent
        step.chosen_file(bad)
        await pilot.press("s")
        await pilot.pause()
        assert "zz-outside.gcode" in str(step.query_one("#status").render()) and step.print_path == path


# -- the monitor's arithmetic --------------------------------------------------------------------------

def estimated_job(seconds_per_layer=60.0, layers=10, heat_first=True):
    from printer.gcode import read_job

    lines = [";FLAVOR:Marlin", f";TIME:{seconds_per_layer * layers:g}", "M104 S210"]
    if heat_first:
        lines.append("M109 S210")
    for layer in range(layers):
        lines += [f";LAYER:{layer}", f"G1 Z{0.2 * (layer + 1):.1f}"]
        for k in range(10):
            lines += [f"G1 X{k} Y{layer} E{layer * 10 + k + 1}", f";TIME_ELAPSED:{layer * seconds_per_layer + (k + 1) * seconds_per_layer / 10:g}"]
    return read_job(lines)


def test_eta_leaves_heating_and_pauses_out_and_corrects_by_the_pace():
    from fab.tui.monitor import JobClock

    job = estimated_job()
    clock = JobClock(job, 0, now_s=0.0)
    t = 0.0
    clock.acked(0, t)  # M104
    t += 300.0  # five minutes of heating
    clock.acked(1, t)  # M109 answered: hot
    # the print then takes twice the estimated time: 120 s for each layer the file says takes 60 s
    for layer in range(5):
        t += 120.0
        clock.acked(job.layer_start(layer + 1), t)
    assert clock.pace(t) == pytest.approx(2.0, rel=0.02)
    left = job.total_s - job.lines[clock.index].elapsed_s
    assert clock.eta_s(t) == pytest.approx(2.0 * left, rel=0.05)
    # a pause of an hour changes neither the pace nor the time left
    eta = clock.eta_s(t)
    clock.paused(t)
    t += 3600.0
    assert clock.eta_s(t) == pytest.approx(eta)
    clock.resumed(t)
    assert clock.eta_s(t) == pytest.approx(eta)
    assert clock.elapsed_s(t) == pytest.approx(t)
    text = clock.summary(t, wall_now=datetime.datetime(2026, 1, 1, 12, 0))
    done_at = datetime.datetime(2026, 1, 1, 12, 0) + datetime.timedelta(seconds=eta)
    assert f"done ~{done_at:%H:%M}" in text and "elapsed 1:" in text and " h " in text


def test_after_resume_from_a_layer_the_eta_starts_from_that_layers_estimate():
    from fab.tui.monitor import JobClock

    job = estimated_job()
    start = job.layer_start(7)
    clock = JobClock(job, start, now_s=0.0)
    clock.acked(start, 1.0)
    expected = job.total_s - job.lines[start].elapsed_s
    assert clock.eta_s(1.0) == pytest.approx(expected)  # three layers' worth, not the whole job
    assert clock.filament_mm() == pytest.approx(0.0)


def test_filament_counts_what_was_pushed_through_retractions_and_resets():
    from printer.gcode import read_job

    from fab.tui.monitor import filament_per_line_mm

    job = read_job(["M82", "G1 X1 E5", "G1 E4", "G1 E5", "G1 X2 E7", "G92 E0", "G1 X3 E2", "M83", "G1 X4 E1.5"])
    assert filament_per_line_mm(job).tolist() == [0, 5, 5, 5, 7, 7, 9, 9, 10.5]


def test_the_chart_has_a_fixed_scale_a_flat_line_for_a_steady_temperature_and_its_target():
    from fab.tui.monitor import LEVELS, TemperatureHistory, chart_lines

    history = TemperatureHistory(span_s=600)
    for t in range(0, 601, 2):
        history.add(t, 210.0, 210.0)
    lines = [str(line) for line in chart_lines(history, 44, 5, 600.0, high_c=260.0)]
    plot = [line[4:] for line in lines[:-1]]
    rows_with_reading = {r for r, line in enumerate(plot) if any(ch in LEVELS for ch in line)}
    assert len(rows_with_reading) == 1  # flat
    row = rows_with_reading.pop()
    assert all(ch in LEVELS for ch in plot[row])  # every column: no gaps in a steady history
    assert lines[0].startswith("260┤") and lines[-2].startswith(" 20┤") and "now" in lines[-1]
    # 74 → 75 °C on a 20–260 °C scale moves a mark by at most one eighth of a row
    history = TemperatureHistory(span_s=600)
    for t in range(0, 300, 2):
        history.add(t, 74.0, 0)
    for t in range(300, 601, 2):
        history.add(t, 75.0, 0)
    plot = [str(line)[4:] for line in chart_lines(history, 44, 5, 600.0, high_c=260.0)[:-1]]
    marks = {ch for line in plot for ch in line if ch in LEVELS}
    levels = sorted(LEVELS.index(ch) for ch in marks)
    assert len({r for r, line in enumerate(plot) if any(ch in LEVELS for ch in line)}) == 1
    assert levels[-1] - levels[0] <= 1
    # the target as its own line where it differs from the reading
    history = TemperatureHistory(span_s=600)
    for t in range(0, 601, 2):
        history.add(t, 25.0, 200.0)
    plot = [str(line)[4:] for line in chart_lines(history, 44, 5, 600.0, high_c=260.0)[:-1]]
    assert any(line.count("╌") == 40 for line in plot)
