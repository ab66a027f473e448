"""The real-terminal check: `fab tui` under tmux, typed through the sample flow with send-keys and read
back with capture-pane."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
import uuid

import pytest

from tests.conftest import REPO, assert_one_line_error, run_fab

needs_tmux = pytest.mark.skipif(shutil.which("tmux") is None,
                                reason="tmux is not installed (CI installs it: .ci/run); the real-terminal check needs it")


def test_without_a_terminal_fab_says_so_in_one_line():
    """`fab` alone opens the UI; piped (CI, cron) it must not hang or draw garbage."""
    assert_one_line_error(run_fab(input=""), "fab tui", "needs a terminal")



class Tmux:
    """One tmux server of our own (its own socket), so nothing else's sessions are touched."""

    def __init__(self, width: int, height: int, command: list[str], env: dict, cwd):
        self.socket = f"fab-test-{uuid.uuid4().hex[:8]}"
        self.env = {**os.environ, **env}
        exports = " ".join(f"{k}={v!s}" for k, v in env.items())
        # COLUMNS/LINES (pytest may set them) would override the pane's real size
        shell_cmd = f"cd {cwd} && env -u COLUMNS -u LINES {exports} {' '.join(command)}; echo FAB-EXITED $?; sleep 30"
        self._tmux("new-session", "-d", "-s", "fab", "-x", str(width), "-y", str(height), shell_cmd)

    def _tmux(self, *args) -> str:
        out = subprocess.run(["tmux", "-L", self.socket, *args], capture_output=True, text=True, timeout=20)
        if out.returncode != 0:
            raise AssertionError(f"tmux {' '.join(args)}: {out.stderr}")
        return out.stdout

    def keys(self, *keys: str) -> None:
        for key in keys:
            self._tmux("send-keys", "-t", "fab", key)
            time.sleep(0.15)

    def screen(self) -> str:
        return self._tmux("capture-pane", "-p", "-t", "fab")

    def wait_for(self, text: str, timeout_s: float = 60.0) -> str:
        return self.wait_until(lambda screen: text in screen, f"'{text}'", timeout_s)

    def wait_until(self, shows, what: str, timeout_s: float = 60.0) -> str:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            screen = self.screen()
            if shows(screen):
                return screen
            time.sleep(0.2)
        raise AssertionError(f"{what} never appeared; the terminal shows:\n{self.screen()}")

    def close(self) -> None:
        subprocess.run(["tmux", "-L", self.socket, "kill-server"], capture_output=True, timeout=20)


@pytest.fixture
def terminal(tmp_path):
    sessions = []

    def start(width=100, height=30):
        (tmp_path / "photos").mkdir(exist_ok=True)
        pythonpath = os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))
        (tmp_path / "run").mkdir(exist_ok=True)
        env = {"XDG_CONFIG_HOME": tmp_path / "config", "XDG_STATE_HOME": tmp_path / "state",
               "XDG_RUNTIME_DIR": tmp_path / "run",  # the job server's socket: this test's own
               "PYTHONPATH": pythonpath, "TERM": "xterm-256color"}
        command = [sys.executable, "-m", "fab", "tui", "-o", str(tmp_path / "out"), "--dir", str(tmp_path / "photos"),
                   "--sim-time-scale", "1000"]
        session = Tmux(width, height, command, env, tmp_path)
        sessions.append(session)
        return session

    yield start
    for session in sessions:
        session.close()


@needs_tmux
def test_fab_tui_opens_and_quits_in_a_real_80x24_terminal(terminal):
    term = terminal(80, 24)
    screen = term.wait_for("s Sample", timeout_s=30)  # the footer shows the step's keys
    assert "F1 Input" in screen and "F5 Print" in screen and "^n Next" in screen
    term.keys("C-q")
    assert "FAB-EXITED 0" in term.wait_for("FAB-EXITED", timeout_s=20)


@needs_tmux
def test_the_sample_flow_typed_into_a_real_terminal(terminal, tmp_path):
    """Keys as a person types them; what the terminal shows, as tmux captures it."""
    config = tmp_path / "config" / "fab"
    config.mkdir(parents=True)
    # remembered from "an earlier run": a small relief in thick layers, so the print is short
    (config / "tui.json").write_text('{"mesh": {"width_mm": 12.0, "relief_mm": 1.5}, "slice": {"layer_mm": 0.3}}')
    term = terminal(100, 30)
    term.wait_for("s Sample", timeout_s=30)
    term.keys("s")
    assert "741×500 px" in term.wait_for("measured")
    term.keys("C-n")
    screen = term.wait_for("preview 192×130 px")
    assert "D_final" in screen and "α alpha" in screen, screen
    term.keys("e", "End", "C-u", "2")  # α = 2
    term.wait_until(lambda screen: "e Edit" not in screen, "the α field being edited")
    # A lone Escape byte is told from the start of a key sequence by a pause: the next key goes
    # only once the footer shows that Escape left the field.
    term.keys("Escape")
    term.wait_for("e Edit")
    term.keys("C-n")
    screen = term.wait_for("triangles", timeout_s=60)
    assert "12.0 × 8.0" in screen and "fits the 223 × 223 × 205 mm" in screen, screen
    term.keys("w")
    term.wait_for("wrote")
    term.keys("C-n")
    screen = term.wait_for("G-code written", timeout_s=90)
    assert "estimated time" in screen and "filament" in screen, screen
    term.keys("C-n")
    term.wait_for("s Print")
    term.keys("s")
    screen = term.wait_for("DONE", timeout_s=120)
    assert "100 %" in screen and "°C" in screen, screen
    term.keys("C-q")
    assert "FAB-EXITED 0" in term.wait_for("FAB-EXITED", timeout_s=30)
    out = tmp_path / "out"
    assert "alpha = 2.0" in (out / "relief" / "params.toml").read_text()
    assert (out / "mesh" / "relief.stl").stat().st_size > 0 and (out / "relief-usb.gcode").stat().st_size > 0


@needs_tmux
def test_a_print_goes_on_when_its_terminal_is_killed_and_a_new_fab_shows_it(terminal, tmp_path):
    """The TUI's process killed with its terminal mid-print; the printer (simulated, on a pty of this
    test's own, as a USB printer would be) keeps being fed by the job server; a new fab attaches."""
    import json

    import profiles
    from printer.simulator import Simulator
    from tests.test_tui_print import ramp_gcode

    (tmp_path / "photos").mkdir()
    gcode = ramp_gcode(tmp_path / "photos", 12.0)
    simulator = Simulator(profiles.load_printer("ultimaker2"), time_scale=2000.0, baud=9600)  # ~25 s: still printing when the second fab is up, also on a loaded machine
    port = simulator.start()
    (tmp_path / "config" / "fab").mkdir(parents=True)
    (tmp_path / "config" / "fab" / "tui.json").write_text(json.dumps({"port": port}))  # as a last run left it
    try:
        term = terminal(100, 30)
        term.wait_for("ramp-12mm.gcode", timeout_s=30)
        term.keys("Down", "Enter")  # the file to F5
        term.wait_for("s prints it")
        term.keys("s")
        term.wait_until(lambda screen: "PRINTING" in screen and "layer 2/" in screen, "the print under way")
        term.close()  # the terminal goes, and fab with it (SIGHUP)
        executed = len(simulator.executed)
        time.sleep(1.0)
        assert len(simulator.executed) > executed  # still fed
        term = terminal(100, 30)
        term.wait_for("attached to the print of ramp-12mm.gcode", timeout_s=30)
        screen = term.wait_until(lambda screen: "PRINTING" in screen or "DONE" in screen, "the print's state")
        assert "layer" in screen, screen
        screen = term.wait_for("DONE", timeout_s=60)
        assert "100 %" in screen
        term.keys("C-q")
        term.wait_for("FAB-EXITED 0", timeout_s=20)
    finally:
        simulator.stop()
    job_lines = len(gcode.read_text().splitlines())
    assert len(simulator.executed) > job_lines / 2  # the whole file's commands went out, not a part
