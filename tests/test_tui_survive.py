"""A print outlives the TUI: it streams in a job server process of its own (fab.tui.background,
printer.server), a new TUI attaches to it, and if the server dies the next TUI offers to resume
from the state kept on disk. Real server processes, the simulated printer on a real pty."""

from __future__ import annotations

import os
import signal
import time

import pytest

from tests.test_tui_print import connect_at_print_step as printing
from tests.test_tui_print import ramp_gcode
from tests.tui_support import async_test, isolated, screen_text, wait_for  # noqa: F401 (fixture)


@pytest.fixture
def gcode(isolated):
    return ramp_gcode(isolated, 12.0)


def make_app(folder, baud: int = 19200):
    from fab.tui.app import FabApp

    # a slowish link (some 80 lines a second) keeps the job running while the test acts on it
    return FabApp(start_dir=folder / "photos", out_dir=folder / "out", sim_time_scale=2000.0, sim_baud=baud)


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def wait_gone(pid: int, timeout_s: float = 10.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:  # the server is this process's child (the TUI started it): reap it
            if os.waitpid(pid, os.WNOHANG)[0] == pid:
                return True
        except ChildProcessError:
            if not alive(pid):
                return True
        time.sleep(0.05)
    return False


@async_test
async def test_the_print_goes_on_without_the_tui_and_a_new_tui_shows_it(isolated, gcode):
    from fab import print_state

    first = make_app(isolated)
    async with first.run_test(size=(100, 32)) as pilot:
        step = await printing(pilot, gcode)
        await wait_for(pilot, lambda: step.progress_fraction > 0.1)
        simulator, server = step.simulator, step.server
        await pilot.press("ctrl+q")
        await pilot.pause()
        assert "keep it printing in the background" in screen_text(first)
        await pilot.press("b")
        await pilot.pause(0.3)
    assert not first.is_running
    left_at = step.progress_fraction
    kept = print_state.load()  # the job's state on disk while it prints
    assert kept is not None and kept.state == "printing" and kept.pid == server.pid and alive(server.pid)
    assert kept.file == str(gcode.resolve())

    second = make_app(isolated)
    try:
        async with second.run_test(size=(100, 32)) as pilot:
            again = second.step("print")
            await wait_for(pilot, lambda: again.job is not None and again.state == "printing")
            assert second.current == "print" and "attached to the print of" in screen_text(second)
            assert again.job is not step.job and again.job.connected
            await wait_for(pilot, lambda: again.progress_fraction > left_at + 0.05)  # it went on meanwhile
            await pilot.press("g", *"M114", "enter")  # a line by hand reaches the served job
            await wait_for(pilot, lambda: "X:" in screen_text(second))
            await wait_for(pilot, lambda: again.state == "done", timeout_s=60)
            assert "DONE" in screen_text(second) and "100 %" in screen_text(second)
            await pilot.press("ctrl+q")
    finally:
        simulator.stop()
    assert len(simulator.executed) >= len(again.gcode_job.lines)  # the whole file, though the first TUI left
    assert wait_gone(server.pid)  # an ended job with no TUI attached: its server exits
    assert print_state.load() is None  # printed to the end: nothing kept


@async_test
async def test_a_dead_job_server_is_offered_for_resume_from_the_state_on_disk(isolated, gcode):
    from fab import print_state

    first = make_app(isolated)
    async with first.run_test(size=(100, 32)) as pilot:
        step = await printing(pilot, gcode)
        await wait_for(pilot, lambda: step.progress_fraction > 0.3)
        time.sleep(2.5)  # the state on disk is kept every 2 s
        os.kill(step.server.pid, signal.SIGKILL)
        assert wait_gone(step.server.pid)
        # the TUI sees its server go and offers the kept point at once
        await wait_for(pilot, lambda: step.resume_layer is not None and "press r to resume" in screen_text(first))
        await pilot.press("ctrl+q")
    kept = print_state.load()
    assert kept is not None and kept.state == "printing" and kept.resume_line > 0
    assert 0 < kept.lines_acked < kept.lines_total

    second = make_app(isolated)
    async with second.run_test(size=(100, 32)) as pilot:
        again = second.step("print")
        offer = f"resume in layer {kept.resume_layer + 1}"
        await wait_for(pilot, lambda: offer in screen_text(second))
        assert again.job is None and second.current == "print"
        await pilot.press("r")
        await wait_for(pilot, lambda: again.job is not None and again.state == "done", timeout_s=60)
        executed = [e.command for e in again.simulator.executed]
        await pilot.press("ctrl+q")
    assert any(c.startswith("G28") for c in executed)  # re-homed first
    # only the rest of the file went out: not its first line's worth again
    assert len(executed) < kept.lines_total - kept.resume_line + 100
    assert print_state.load() is None


@async_test
async def test_the_eta_leaves_a_pause_out(isolated, gcode):
    first = make_app(isolated)
    async with first.run_test(size=(100, 32)) as pilot:
        step = await printing(pilot, gcode)
        await wait_for(pilot, lambda: step.progress_fraction > 0.2)
        await pilot.press("p")
        await wait_for(pilot, lambda: step.state == "paused")
        clock = step.clock
        before_s = time.monotonic()
        active_before, eta_before = clock.active_s(before_s), clock.eta_s(before_s)
        await pilot.pause(2.0)
        during_s = time.monotonic()
        assert during_s - before_s >= 2.0
        # the time paused is not printing time: neither the pace nor the ETA takes it in
        assert clock.active_s(during_s) == pytest.approx(active_before, abs=0.01)
        assert clock.eta_s(during_s) == pytest.approx(eta_before, rel=0.01)
        await pilot.press("p")
        await wait_for(pilot, lambda: step.state == "printing")
        assert clock.eta_s(time.monotonic()) == pytest.approx(eta_before, rel=0.1, abs=1.0)
        # the naive estimate the job itself gives (elapsed × left / done) counts the pause in
        assert clock.elapsed_s(time.monotonic()) >= clock.active_s(time.monotonic()) + 2.0
        step.job.cancel()
        await wait_for(pilot, lambda: step.state == "cancelled", timeout_s=30)
        await pilot.press("ctrl+q")


@async_test
async def test_a_print_host_as_the_target_its_url_and_key_remembered_the_key_never_logged(isolated, gcode):
    import socket
    import stat

    from textual.widgets import Input, Select

    from printer.hosts import keys

    with socket.socket() as s:  # a port nothing listens on: the host cannot be reached
        s.bind(("127.0.0.1", 0))
        url = f"http://127.0.0.1:{s.getsockname()[1]}"
    secret = "K3Y-0F-THE-H0ST-1234567890"
    app = make_app(isolated)
    async with app.run_test(size=(100, 32)) as pilot:
        app.gcode_path, app.gcode_flavor = gcode, "usb"
        app.action_goto("print")
        step = app.step("print")
        await pilot.pause()
        assert not step.query_one("#pr-host-row").display  # only for a host
        step.query_one("#pr-port", Select).value = "octoprint"
        await pilot.pause()
        assert step.query_one("#pr-host-row").display and step.query_one("#pr-key-row").display
        await pilot.press("c")  # the host holds the printer: no console of fab's
        await wait_for(pilot, lambda: "holds the printer" in screen_text(app))
        await pilot.press("s")  # no URL yet
        await wait_for(pilot, lambda: "type OctoPrint's address" in screen_text(app))
        step.query_one("#pr-host-url", Input).value = url
        step.query_one("#pr-host-key", Input).value = secret
        await pilot.press("s")
        await wait_for(pilot, lambda: step.job is not None and step.state == "failed", timeout_s=30)
        assert "cannot reach OctoPrint" in screen_text(app)
        assert step.job.port == url
        await pilot.press("ctrl+q")
    assert keys.load(url) == secret and stat.S_IMODE(keys.path().stat().st_mode) == 0o600
    written = [isolated / "config" / "fab" / "tui.json", *(isolated / "state").rglob("*.log"),
               *(isolated / "out").glob("*.log")]
    assert any(p.name == "print-traffic.log" for p in written)
    assert url in (isolated / "config" / "fab" / "tui.json").read_text()
    for path in written:
        assert secret not in path.read_text(), path

    again = make_app(isolated)  # the next run: the host, its URL and its key are there
    async with again.run_test(size=(100, 32)) as pilot:
        step = again.step("print")
        await pilot.pause()
        assert step.host_kind() == "octoprint" and step.query_one("#pr-host-url", Input).value == url
        assert step.query_one("#pr-host-key", Input).value == secret and step.query_one("#pr-host-key", Input).password
