"""Step 5: the printer at hand, as a console and as the print's monitor.

Port (pyserial's list, or the simulated printer); connect without printing (temperatures polled);
jog, home, extrude, motors off, temperatures with the materials' presets, fan, speed and flow; a
terminal with the printer's replies. Print the G-code of F4 (waiting for a slice still running) or a
.gcode file picked in F1, after the same preflight as ``fab print``; reprint the last job. While it
prints: temperature charts, layer, ETA, elapsed time and filament, the current layer with the head
on it; pause, resume, cancel and emergency stop (one confirming key with its countdown); resume from
a layer after a reset or a pulled cable.

Layers are counted from 1 wherever people read them (the G-code and the job count from 0).
"""

from __future__ import annotations

import logging
import math
import re
import time
from pathlib import Path

from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.message import Message
from textual.widget import Widget
from textual.widgets import ContentSwitcher, Input, Label, ProgressBar, RichLog, Select, Static

from fab.tui import console as commands
from fab.tui import ports
from fab.tui.image import ImageView
from fab.tui.monitor import TemperatureHistory, chart_lines
from fab.tui.params import ParamPanel, ParamSpec
from fab.tui.steps.base import Step, guarded
from fab.tui.steps.slice import layer_pictures

log = logging.getLogger("fab.tui")
TERMINAL = ("idle", "done", "cancelled", "stopped", "halted", "reset", "disconnected", "failed")
RESUMABLE = ("reset", "disconnected", "failed", "halted")
CONFIRM_S = 5.0  # how long "press y to confirm" stays armed
JOG_STEPS_MM = (0.1, 1.0, 10.0, 100.0)
BABYSTEP_MM = 0.02
TEMPERATURE_REPORT = re.compile(r"^\s*(ok\s+)?T:\s*-?[\d.]+")  # M105 replies, auto-reports, M109's lines


class PrinterEvent(Message):
    """An event of the print job or the console, carried from its thread to the UI."""

    def __init__(self, event, source) -> None:
        super().__init__()
        self.event = event
        self.source = source


class TemperatureChart(Widget):
    """One heater's readings and target over the last half hour, on a fixed scale."""

    DEFAULT_CSS = "TemperatureChart { height: 4; }"

    def __init__(self, colour: str, **kwargs):
        super().__init__(**kwargs)
        self.colour = colour
        self.history = TemperatureHistory()
        self.high_c = 260.0

    def render(self):
        from rich.console import Group

        size = self.content_size
        return Group(*chart_lines(self.history, size.width, size.height, time.monotonic(), high_c=self.high_c,
                                  colour=self.colour))


class JogPad(Static, can_focus=True):
    """Focused (j), the arrows move the head: ←→ X, ↑↓ Y, PgUp/PgDn Z, by the jog step."""

    DEFAULT_CSS = """
    JogPad { height: auto; color: $text-muted; }
    JogPad:focus { background: $accent 30%; color: $text; }
    """
    BINDINGS = [
        Binding("left", "jog('X', -1)", "X−"), Binding("right", "jog('X', 1)", "X+"),
        Binding("up", "jog('Y', 1)", "Y+"), Binding("down", "jog('Y', -1)", "Y−"),
        Binding("pageup", "jog('Z', 1)", "Z+"), Binding("pagedown", "jog('Z', -1)", "Z−"),
    ]

    def action_jog(self, axis: str, sign: int) -> None:
        self.post_message(self.Jog(axis, sign))

    class Jog(Message):
        def __init__(self, axis: str, sign: int) -> None:
            super().__init__()
            self.axis = axis
            self.sign = sign


class Terminal(RichLog):
    """The printer's replies: follows new lines until scrolled back, again once back at the end."""

    follow = True

    def watch_scroll_y(self, old: float, new: float) -> None:
        super().watch_scroll_y(old, new)
        if new < old - 0.5:
            self.follow = False
        elif new >= self.max_scroll_y:
            self.follow = True

    def add(self, text) -> None:
        self.write(text, scroll_end=self.follow)


class SendInput(Input):
    """The terminal's command line, with its history on Up/Down."""

    BINDINGS = [Binding("up", "history(-1)", show=False), Binding("down", "history(1)", show=False)]

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.history: list[str] = []
        self._at = 0

    def remember(self, line: str) -> None:
        if line and (not self.history or self.history[-1] != line):
            self.history.append(line)
        self._at = len(self.history)

    def action_history(self, delta: int) -> None:
        if not self.history:
            return
        self._at = min(max(self._at + delta, 0), len(self.history))
        self.value = self.history[self._at] if self._at < len(self.history) else ""
        self.cursor_position = len(self.value)


def control_specs(app) -> list[ParamSpec]:
    import profiles

    limits = app.printer.limits
    return [
        ParamSpec("hotend_c", 0.0, "hot end", "°C", "hot end target (Enter sets it; 0 = off)", 0, limits.max_hotend_c),
        ParamSpec("bed_c", 0.0, "bed", "°C", "bed target (0 = off)", 0, limits.max_bed_c),
        ParamSpec("preset", app.material_name, "preheat", "", "w heats to this material's temperatures, 0 cools",
                  choices=tuple(profiles.material_names())),
        ParamSpec("fan_percent", 0.0, "fan", "%", "part cooling fan", 0, 100),
        ParamSpec("speed_percent", 100.0, "speed", "%", "feed rate override (M220), also while printing", 10, 500),
        ParamSpec("flow_percent", 100.0, "flow", "%", "flow override (M221), also while printing", 10, 300),
        ParamSpec("jog_mm", 10.0, "jog step", "mm", "j, then arrows and PgUp/PgDn move the head by this",
                  choices=JOG_STEPS_MM),
        ParamSpec("extrude_mm", 5.0, "extrude", "mm", "e pushes, E pulls back this much filament", 0.1, 100),
    ]


# The controls' fields and what a committed value sends (a table, not an if-chain).
CONTROL_GCODE = {
    "hotend_c": lambda v: [f"M104 S{v:g}"],
    "bed_c": lambda v: [f"M140 S{v:g}"],
    "fan_percent": commands.fan,
    "speed_percent": lambda v: [f"M220 S{v:g}"],
    "flow_percent": lambda v: [f"M221 S{v:g}"],
}


class PrintStep(Step):
    HOME = "#pr-port"
    DEFAULT_CSS = """
    PrintStep #pr-left { width: 1fr; min-width: 38; }
    PrintStep #pr-right { width: 1fr; }
    PrintStep .pr-row { height: 1; }
    PrintStep .pr-row Label { width: 9; }
    PrintStep .pr-row Select { width: 1fr; height: 1; }
    PrintStep .pr-temp { height: 1; width: 1fr; }
    PrintStep TemperatureChart { height: 1fr; min-height: 3; max-height: 8; }
    PrintStep #pr-state { height: auto; width: 1fr; text-style: bold; }
    PrintStep #pr-progress-text, PrintStep #pr-clock, PrintStep #pr-file { height: auto; width: 1fr; }
    PrintStep #pr-offer { height: auto; width: 1fr; color: $warning; }
    PrintStep #pr-confirm { height: auto; width: 1fr; color: $text; background: $warning 40%; }
    PrintStep #pr-confirm.-empty { display: none; }
    PrintStep #pr-views { height: 1fr; }
    PrintStep #pr-terminal-view, PrintStep #pr-layer-view, PrintStep #pr-controls-view { height: 1fr; }
    PrintStep #pr-terminal { height: 1fr; border: round $surface-lighten-2; }
    PrintStep #pr-send, PrintStep #pr-send:focus { height: 1; border: none; padding: 0 1; }
    PrintStep #pr-send:focus { background: $accent 30%; }
    PrintStep #pr-layer-pictures { height: 1fr; }
    PrintStep #pr-layer { border: round $surface-lighten-2; }
    PrintStep #pr-legend { width: 15; height: auto; padding: 1 0 0 1; }
    PrintStep #pr-layer-label { height: auto; width: 1fr; }
    PrintStep #pr-controls-holder { height: 1fr; }
    PrintStep #pr-controls { height: 1fr; }
    """

    BINDINGS = [
        Binding("c", "connect", "Connect"),
        Binding("s", "print", "Print"),
        Binding("p", "pause_resume", "Pause"),
        Binding("space", "pause_resume", show=False),
        Binding("x", "cancel_print", "Cancel"),
        Binding("exclamation_mark", "emergency", "E-stop"),
        Binding("y", "confirm", "Confirm", show=False),
        Binding("r", "resume_from_layer", "Resume"),
        Binding("g", "focus_send", "G-code", show=False),
        Binding("j", "focus_jog", "Jog", show=False),
        Binding("v", "toggle_view", "View"),
        Binding("k", "toggle_view('pr-controls-view')", "Controls", show=False),
        Binding("h", "home('')", "Home", show=False),
        Binding("X", "home('X')", show=False),
        Binding("Y", "home('Y')", show=False),
        Binding("Z", "home('Z')", show=False),
        Binding("e", "extrude(1)", show=False),
        Binding("E", "extrude(-1)", show=False),
        Binding("m", "motors_off", show=False),
        Binding("w", "preheat", show=False),
        Binding("0", "cooldown", show=False),
        Binding("f", "toggle_temperature_lines", show=False),
        Binding("t", "toggle_travels", show=False),
        Binding("l", "reprint", show=False),
        Binding("d", "disconnect", show=False),
        Binding("o", "refresh_ports", show=False),
    ]

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.job = None  # the PrintJob of the current or last print
        self.console = None  # the connection while no job prints
        self.simulator = None
        self._backgrounded = False  # the print was left to its job server on quitting
        self.armed: tuple[str, float, str] | None = None  # (what, deadline, text)
        self.resume_layer: int | None = None  # 0-based, as the job counts
        self._resume_attempt: int | None = None
        self.state = "idle"  # the job's
        self.console_state = "not connected"
        self.progress_fraction = 0.0
        self.gcode_job = None
        self.print_path: Path | None = None  # the file printing or printed last
        self.chosen_path: Path | None = None  # a .gcode file picked in F1, printed instead of F4's
        self.clock = None
        self.layer_paths = None
        self.current_layer = -1
        self.show_temperature_lines = False
        self.travels = False
        self._traffic_seen = {}
        self._printed_on = None  # the port the job printed on
        self._kept_line: int | None = None  # the resume line kept on disk, when no server holds the job
        self.server = None  # the job server process this TUI started
        self._on_host: str | None = None  # the print host the job runs on, if it does

    def body(self) -> ComposeResult:
        with Horizontal(classes="step-body"):
            with Vertical(id="pr-left"):
                with Horizontal(classes="pr-row"):
                    yield Label("port")
                    yield Select(self._port_options(), compact=True, value=self._remembered_port(), allow_blank=False,
                                 id="pr-port")
                with Horizontal(classes="pr-row", id="pr-host-row"):
                    yield Label("URL")
                    yield Input(self.app.settings.get("host_url", ""), compact=True, placeholder="http://octopi.local",
                                id="pr-host-url")
                with Horizontal(classes="pr-row", id="pr-key-row"):
                    yield Label("API key")
                    yield Input(self._remembered_key(), password=True, compact=True, id="pr-host-key")
                yield Label("", id="pr-state")
                yield Label("", id="pr-file")
                yield Label("hot end  –", id="pr-hotend", classes="pr-temp")
                yield TemperatureChart("red", id="pr-hotend-chart")
                yield Label("bed      –", id="pr-bed", classes="pr-temp")
                yield TemperatureChart("dodger_blue1", id="pr-bed-chart")
                yield ProgressBar(total=100, show_eta=False, id="pr-bar")
                yield Label("", id="pr-progress-text")
                yield Label("", id="pr-clock")
                yield Label("", id="pr-offer")
                yield Label("", id="pr-confirm", classes="-empty")
            with Vertical(id="pr-right"):
                with ContentSwitcher(initial="pr-terminal-view", id="pr-views"):
                    with Vertical(id="pr-terminal-view"):
                        terminal = Terminal(id="pr-terminal", max_lines=2000, wrap=False)
                        terminal.border_title = "printer"
                        yield terminal
                        yield SendInput(compact=True, placeholder="G-code to send (g), Enter sends, ↑↓ history",
                                        id="pr-send")
                    with Vertical(id="pr-controls-view"):
                        yield JogPad("j, then ←→↑↓ PgUp/PgDn: jog · h home (X Y Z one axis) · e/E extrude "
                                     "· m motors off · w preheat · 0 cool down", id="pr-jog")
                        yield Vertical(id="pr-controls-holder")
                    with Vertical(id="pr-layer-view"):
                        yield from layer_pictures("pr-layer-pictures", "pr-layer", "pr-legend", "the layer printing")
                        yield Label("", id="pr-layer-label")

    def on_mount(self) -> None:
        self._pending_progress = None
        self._charts = list(self.query(TemperatureChart))
        self._show_host_rows()
        self.set_interval(0.1, self._draw_progress)
        self.set_interval(0.2, self._tick)
        for chart, high in (("#pr-hotend-chart", self.app.printer.limits.max_hotend_c),
                            ("#pr-bed-chart", self.app.printer.limits.max_bed_c)):
            self.query_one(chart, TemperatureChart).high_c = float(high)
        self.call_after_refresh(self.reset_controls)
        self.call_after_refresh(self.attach_or_offer)

    # -- a print that outlived an earlier fab -----------------------------------------------------
    @guarded
    def attach_or_offer(self) -> None:
        """On start: the print an earlier fab left running is shown (attached to its job server);
        one whose server has died since is offered for resume from the state kept on disk."""
        from printer.server import RemoteJob, socket_path

        remote = RemoteJob(socket_path())
        remote.on_event = self._post(remote)
        try:
            remote.connect(timeout_s=3.0, alive=lambda: False)
        except (OSError, ConnectionError):
            self._offer_kept("the print stopped while fab was closed")
            return
        path = Path(remote.hello["file"])
        if not self._load_printed(path, remote.hello.get("info", {}).get("profile")):
            remote.detach()
            return
        self.job = remote
        remote.job = self.gcode_job
        self._on_host = remote.hello.get("info", {}).get("host")
        from fab.tui.monitor import JobClock

        start = max(remote.acked_index + 1, 0)
        self.clock = JobClock(self.gcode_job, start, time.monotonic())
        self._printed_on = remote.port
        self._read_traffic()  # the replies before the attach first, so the newest line says what happened
        self._write(f"attached to the print of {path.name} on {remote.port}, started by an earlier fab")
        self.show_info(f"the print of {path.name} went on while fab was closed: attached to it")
        self.show_state(remote.state, remote.reason)
        t = remote.temperatures
        self.show_temperatures(t.hotend_c, t.hotend_target_c, t.bed_c, t.bed_target_c)
        if remote.acked_index >= 0:
            line = self.gcode_job.lines[min(remote.acked_index, len(self.gcode_job.lines) - 1)]
            fraction = self.gcode_job.fraction_done(remote.acked_index)
            self.progress_fraction = fraction
            self.show_progress(fraction, line.layer, self.gcode_job.layer_count)
        if remote.state in RESUMABLE and remote.resume_layer is not None:
            self.offer_resume(remote.resume_layer, f"printer {remote.state}")
        self.app.action_goto("print")

    def _load_printed(self, path: Path, profile: str | None) -> bool:
        """The G-code of a print of an earlier fab: read (its layers too), or False if it cannot be."""
        from printer.gcode import read_job

        try:
            text = path.read_text(encoding="utf-8", errors="replace")
        except OSError as err:
            self.show_error(f"the print kept from an earlier fab names {path}, which cannot be read ({err.strerror})")
            return False
        if profile and profile != self.app.printer_name:
            self.app.set_printer(profile)
        self.gcode_job, self.print_path = read_job(text.splitlines()), path
        self.query_one("#pr-file", Label).update(f"file: {path.name}")
        self._read_layers(text)
        return True

    def _server_alive(self, pid: int) -> bool:
        if self.server is not None and self.server.pid == pid:
            return self.server.poll() is None  # this fab's own child: reaped if it died
        return _job_server_runs(pid)

    def _offer_kept(self, why: str) -> None:
        """The resume point kept on disk (a job server that died, or a print that stopped while no
        fab was attached) is offered on r; nothing if there is none or its file has changed."""
        from fab import print_state
        from fab.errors import FabError

        try:
            kept = print_state.load()
        except FabError as err:
            self.show_error(err)
            return
        if kept is None or not Path(kept.file).exists():
            return
        if kept.state == "printing" and kept.pid and self._server_alive(kept.pid):
            # its server lives but did not answer (a loaded machine): a second one must not open the port
            self.show_error(f"the job server of {Path(kept.file).name} (process {kept.pid}) runs but does not "
                            "answer: reopen fab in a moment to attach to it")
            return
        if print_state.file_sha256(kept.file) != kept.sha256:
            self.show_error(f"{Path(kept.file).name} has changed since its print stopped: print it again (s)")
            return
        if self.gcode_job is None or self.print_path != Path(kept.file):
            if not self._load_printed(Path(kept.file), kept.profile):
                return
        self._kept_line = kept.resume_line
        self.show_state(kept.state if kept.state != "printing" else "disconnected", why)
        self.offer_resume(kept.resume_layer, why)
        self.app.action_goto("print")

    async def reset_controls(self) -> None:
        holder = self.query_one("#pr-controls-holder")
        await holder.remove_children()
        await holder.mount(ParamPanel(control_specs(self.app), fill=True, id="pr-controls"))

    # -- ports ----------------------------------------------------------------------------------
    def _port_options(self):
        """pyserial's ports, the simulated printer, the hosts; and the port remembered from the last
        run if it is there but unlisted (a udev link such as /dev/serial/by-id/…, a pty)."""
        import os

        options = ports.list_ports() + [(label, kind) for kind, label in ports.HOSTS.items()]
        remembered = self.app.settings.get("port")
        if remembered and remembered not in {d for _, d in options} and os.path.exists(remembered):
            options.insert(0, (remembered, remembered))
        return options

    def host_kind(self) -> str | None:
        """"octoprint" or "moonraker" when the target chosen is a print host, else None."""
        value = self.query_one("#pr-port", Select).value
        return value if value in ports.HOSTS else None

    def _show_host_rows(self) -> None:
        kind = self.host_kind()
        self.query_one("#pr-host-row").display = kind is not None
        self.query_one("#pr-key-row").display = kind == "octoprint"

    def _host_url(self) -> str:
        """The print host's URL as typed (remembered), its API key kept (mode 0600, never logged)."""
        from printer.hosts import keys

        from fab.errors import FabError

        url = self.query_one("#pr-host-url", Input).value.strip().rstrip("/")
        name = ports.HOSTS[self.host_kind()].split()[0]
        if not url.startswith(("http://", "https://")):
            raise FabError("URL", f"type {name}'s address below the port, as http://host:port")
        key = self.query_one("#pr-host-key", Input).value.strip()
        if key:
            keys.save(url, key)
        elif self.host_kind() == "octoprint" and not keys.load(url):
            raise FabError("API key", "OctoPrint needs an API key (its Settings → API, or an application "
                                      "key): type it below the URL")
        if self.app.settings.get("host_url") != url:
            self.app.settings["host_url"] = url
            self.app.remember()
        return url

    def _remembered_key(self) -> str:
        from printer.hosts import keys

        url = self.app.settings.get("host_url")
        return (keys.load(url) or "") if url else ""

    def _remembered_port(self):
        port = self.app.settings.get("port", ports.SIMULATED)
        return port if port in {device for _, device in self._port_options()} else ports.SIMULATED

    def action_refresh_ports(self) -> str:
        select = self.query_one("#pr-port", Select)
        current = select.value
        options = self._port_options()
        select.set_options(options)
        devices = [d for _, d in options]
        select.value = current if current in devices else ports.SIMULATED
        return select.value

    def on_select_changed(self, event: Select.Changed) -> None:
        if event.select.id == "pr-port":
            self.app.settings["port"] = event.value
            self.app.remember()
            self._show_host_rows()

    def _pick_port(self) -> str:
        """The port to open now: the simulated printer's current one, the chosen device while it is
        there, else the only printer port there is (a USB printer plugged in again may come back
        under another name). FabError, and nothing changed, if none can be told."""
        from fab.errors import FabError

        select = self.query_one("#pr-port", Select)
        chosen = select.value
        if chosen in ports.HOSTS:
            return self._host_url()
        if chosen == ports.SIMULATED:
            return self._start_simulator(self.app.printer)
        devices = [d for _, d in self._port_options() if d != ports.SIMULATED and d not in ports.HOSTS]
        if chosen in devices:
            return chosen
        if len(devices) == 1:
            self.action_refresh_ports()
            select.value = devices[0]
            self._write(f"{chosen} is gone: using {devices[0]}")
            return devices[0]
        raise FabError(chosen, "this port is gone: choose the printer's port (o lists them again), then try again")

    def _start_simulator(self, profile) -> str:
        if self.simulator is None:
            from printer.simulator import Simulator
            self.simulator = Simulator(profile, **self.app.simulator_options)
            self.simulator.start()
            self._write(f"simulated printer on {self.simulator.path}")
        return self.simulator.path  # a new one after a pulled (simulated) cable

    # -- what is connected ----------------------------------------------------------------------
    def printing(self) -> bool:
        """A job holds the printer (printing, paused, on its way there or out)."""
        return self.job is not None and self.job.state not in TERMINAL and self.job.state != "new"

    def link(self):
        """Where a line typed or sent by a key goes: the job while it runs, else the console."""
        if self.printing():
            return self.job
        if self.console is not None and self.console.state == "ready":
            return self.console
        return None

    def _send(self, lines: list[str], *, echo: bool = True) -> bool:
        if self._on_host is not None and self.printing():
            self.show_error(f"{ports.HOSTS[self._on_host].split()[0]} takes no lines from fab: use its own terminal")
            return False
        link = self.link()
        if link is None:
            self.show_error("not connected: c connects to the printer")
            return False
        for line in lines:
            if echo:
                self._write(f"> {line}")
            (link.send_manual if link is self.job else link.send)(line)
        return True

    def _post(self, source):
        """An ``on_event`` for ``source`` (a job or the console), called from its thread. Progress
        comes with every acknowledged line (thousands a second on a fast link): only the newest is
        kept and drawn ten times a second; the rest go at once."""

        def post(event) -> None:
            if type(event).__name__ == "JobProgress":
                self._pending_progress = (event, source)
            else:
                self.post_message(PrinterEvent(event, source))

        return post

    @guarded
    def action_connect(self) -> None:
        """Connect without printing: temperatures are polled, the console's keys work."""
        if self.printing():
            self.show_error("a job holds the printer already")
            return
        if self.console is not None and self.console.alive:
            self.show_info(f"connected to {self.console.port}")
            return
        if self.host_kind() is not None:
            self.show_error(f"{ports.HOSTS[self.host_kind()].split()[0]} holds the printer: its own page has the "
                            "console; s prints through it")
            return
        self._open_console()

    def _open_console(self) -> None:
        port = self._pick_port()
        self.console = commands.Console(port, self.app.printer, poll_s=self._poll_s())
        self.console.on_event = self._post(self.console)
        self._write(f"connecting to {port}")
        self.console.start()

    def _poll_s(self) -> float:
        return 2.0

    @guarded
    def action_disconnect(self) -> None:
        if self.printing():
            self.show_error("a job is printing: cancel it (x) first")
            return
        if self.console is not None:
            self.console.close()
            self.console = None
            self._show_states()
            self.show_info("disconnected")

    # -- printing -------------------------------------------------------------------------------
    def chosen_file(self, path: Path) -> None:
        """A .gcode file picked in F1: printed on s instead of F4's (after the preflight)."""
        self.chosen_path = Path(path)
        self.query_one("#pr-file", Label).update(f"file: {self.chosen_path.name} (s prints it)")

    @guarded
    def action_print(self) -> None:
        if self.printing():
            self.show_error("a job is running: pause (p) or cancel (x) it first")
            return
        if self.chosen_path is not None:
            self._start_print(self.chosen_path)
            return
        slicer = self.app.step("slice")
        errors = slicer.field_errors()
        if errors:
            self.show_error(f"F4 Slice: {errors[0]} — correct it, then print", source="slice")
            return
        if slicer.pending():
            self.show_info("waiting for the slice of F4's values; the print starts when its G-code is written")
            slicer.when_sliced(self.action_print, failed=lambda: self.show_error(
                "the slice for F4's values did not finish: nothing was sent", source="slice"))
            return
        if self.app.gcode_path is None:
            self.show_error("no G-code yet: slice in F4, or pick a .gcode file in F1 (Enter on it)", source="slice")
            return
        self._start_print(self.app.gcode_path)

    @guarded
    def action_reprint(self) -> None:
        if self.print_path is None:
            self.show_error("nothing printed yet")
            return
        if self.printing():
            self.show_error("a job is running")
            return
        self._start_print(self.print_path)

    def _start_print(self, path: Path) -> None:
        from printer.gcode import read_job
        from printer.preflight import require_ok

        from fab.errors import FabError
        from fab.tui.monitor import JobClock

        try:
            with open(path, encoding="utf-8", errors="replace") as f:
                text = f.read()
        except OSError as err:
            raise FabError(path, f"cannot read the G-code ({err.strerror})") from None
        job = read_job(text.splitlines())
        profile = self.app.printer
        require_ok(job, profile, path)  # nothing is sent unless the file suits the printer
        port = self._pick_port()
        if self.console is not None:  # the job takes the port over
            self.console.close()
            self.console = None
        self.gcode_job, self.print_path = job, Path(path)
        self.resume_layer = self._resume_attempt = None
        self.query_one("#pr-offer", Label).update("")
        self.clear_error("slice")
        self.show_info(f"printing {Path(path).name}")
        self.progress_fraction = 0.0
        self.current_layer = -1
        self.query_one("#pr-bar", ProgressBar).update(total=100, progress=0)
        self.query_one("#pr-file", Label).update(f"file: {Path(path).name}")
        self._write(f"printing {path} on {port}")
        self.clock = JobClock(job, 0, time.monotonic())
        self._printed_on = port
        self._serve(Path(path), port, job, host=self.host_kind())
        self._read_layers(text)

    def _serve(self, path: Path, port: str, job, from_line: int | None = None, host: str | None = None) -> None:
        """The print in a process of its own (fab.tui.background), which this TUI attaches to: it
        goes on if the TUI goes. FabError, and the old job left as it was, if it cannot start."""
        from printer.server import RemoteJob, socket_path

        from fab.errors import FabError
        from fab.tui import background

        old = self.job
        if isinstance(old, RemoteJob) and old.connected:
            old.quit()  # an ended job's server: let it go
            old.detach()
        sock = socket_path()
        other = RemoteJob.attach(sock) if not (isinstance(old, RemoteJob) and old.connected) else None
        if other is not None:
            other.detach()
            if other.state not in TERMINAL:  # one printer, one job: another fab's print runs
                raise FabError(path, f"another fab's print runs ({Path(other.hello['file']).name} on {other.port}): "
                                     "reopen fab to attach to it, or wait for it to end")
            # an ended job's server lingers a moment: the new one takes the socket over
        process = background.start(path, self.app.printer_name, port, self.app.out_dir, socket=sock,
                                   from_line=from_line, host=host)
        remote = RemoteJob(sock, job=job)
        remote.on_event = self._post(remote)
        try:
            remote.connect(alive=lambda: process.poll() is None)
        except (OSError, ConnectionError) as err:
            log_path = self.app.out_dir / "print-server.log"
            said = log_path.read_text(errors="replace").strip().splitlines()[-1:] if log_path.exists() else []
            raise FabError(path, f"the print could not start ({said[0] if said else err}); see {log_path}") from None
        self.server = process
        self.job = remote
        self._on_host = host

    def _read_layers(self, text: str) -> None:
        from fab.tui.toolpaths import bounds_mm, from_gcode

        job = self.gcode_job

        def work(progress):
            layers = from_gcode(text.splitlines())
            return layers, bounds_mm(layers)

        def done(result):
            if job is self.gcode_job:
                self.layer_paths, self._layer_bounds = result
                self.show_layer()

        self.layer_paths = None
        self.run_job("reading the layers", work, done, group="layers", quiet=True)

    @guarded
    def action_pause_resume(self) -> None:
        if self.job is None:
            return
        if self._on_host is not None and self.printing():
            self.show_error(f"pausing is {ports.HOSTS[self._on_host].split()[0]}'s own: use its page (x cancels here)")
            return
        if self.state == "paused":
            self.job.resume()
        elif self.state == "printing":
            self.job.pause(park=True)

    @guarded
    def action_cancel_print(self) -> None:
        if self.printing():
            self._arm("cancel", "cancel the print? (heaters off, head lifted clear) press y")

    @guarded
    def action_emergency(self) -> None:
        if self.printing() or (self.console is not None and self.console.alive):
            self._arm("estop", "EMERGENCY STOP (M112)? the printer halts and must be reset: press y")

    def _arm(self, what: str, text: str) -> None:
        self.armed = (what, time.monotonic() + CONFIRM_S, text)
        self._tick()

    def _tick(self) -> None:
        """The confirmation's countdown; once it runs out the prompt goes and y does nothing."""
        label = self.query_one("#pr-confirm", Label)
        if self.armed is not None:
            left = self.armed[1] - time.monotonic()
            if left <= 0:
                self.armed = None
                self.show_info("not confirmed in time: nothing was done")
            else:
                label.update(f"{self.armed[2]} within {math.ceil(left)} s")
                label.remove_class("-empty")
        if self.armed is None and not label.has_class("-empty"):
            label.update("")
            label.add_class("-empty")
        self._refresh_charts()

    def _refresh_charts(self) -> None:
        """The charts' time axis moves on: drawn again while this step is on screen (a query of the
        whole app five times a second cost the other steps' previews their time)."""
        if self.app.current == "print":
            for chart in self._charts:
                chart.refresh()

    @guarded
    def action_confirm(self) -> None:
        if self.armed is None or time.monotonic() > self.armed[1]:
            self.armed = None
            self._tick()
            return
        what = self.armed[0]
        self.armed = None
        self._tick()
        if what == "cancel" and self.printing():
            self.job.cancel()
        elif what == "estop":
            if self.printing():
                self.job.emergency_stop()
            elif self.console is not None:
                self.console.emergency_stop()  # M112 at once, ahead of anything queued

    def check_action(self, action: str, parameters) -> bool | None:
        if action == "resume_from_layer":
            return self.resume_layer is not None
        return super().check_action(action, parameters)

    @guarded
    def action_resume_from_layer(self) -> None:
        """Reconnect (the port picked again) and go on from the start of the offered layer. A
        failed attempt leaves the offer as it was."""
        from fab.tui.monitor import JobClock

        from printer.server import RemoteJob

        layer = self.resume_layer
        if layer is None or self.gcode_job is None:
            return
        if self.printing():
            self.show_error("the job is running")
            return
        port = self._pick_port()
        if self.console is not None:
            self.console.close()
            self.console = None
        self._resume_attempt = layer
        self.query_one("#pr-offer", Label).update(f"resuming in layer {layer + 1} on {port} …")
        self._write(f"resuming in layer {layer + 1} on {port}")
        # within the layer: the first line the printer may not have run
        offered = self._kept_line if self.job is None or not self.job.connected else self.job.resume_line
        start = offered if offered is not None else self.gcode_job.layer_start(layer)
        self.clock = JobClock(self.gcode_job, start, time.monotonic())
        self._printed_on = port
        if isinstance(self.job, RemoteJob) and self.job.connected:
            self.job.resume_from(line=start, port=port)
        else:  # its job server has gone (it died, or ended while no fab was attached): a new one
            self._serve(self.print_path, port, self.gcode_job, from_line=start)

    # -- the console's keys ---------------------------------------------------------------------
    def _idle_only(self, what: str) -> bool:
        if self.printing():
            self.show_error(f"{what} is refused while a job prints")
            return False
        return True

    def _controls(self) -> dict:
        panels = self.query("#pr-controls")
        return dict(panels.first().values) if panels else {s.name: s.value for s in control_specs(self.app)}

    def on_jog_pad_jog(self, event: JogPad.Jog) -> None:
        event.stop()
        if self.printing():
            if event.axis == "Z" and self.app.printer.link.dialect == "marlin2":
                self._send([f"M290 Z{event.sign * BABYSTEP_MM:g}"])  # babystepping, Marlin 2 has it
            else:
                self.show_error("jogging is refused while a job prints" + (
                    " (Z babystepping needs Marlin 2's M290)" if event.axis == "Z" else ""))
            return
        self._send(commands.jog(event.axis, event.sign * float(self._controls()["jog_mm"]), self.app.printer))
        self._send(["M114"])

    def action_home(self, axes: str) -> None:
        if self._idle_only("homing"):
            self._send(commands.home(axes))

    def action_extrude(self, sign: int) -> None:
        if self._idle_only("extruding"):
            self._send(commands.extrude(sign * float(self._controls()["extrude_mm"]), self.app.printer))

    def action_motors_off(self) -> None:
        if self._idle_only("motors off"):
            self._send(commands.MOTORS_OFF)

    @guarded
    def action_preheat(self) -> None:
        import profiles

        material = profiles.load_material(self._controls()["preset"])
        hot, bed = float(material.material.hotend_c), float(material.material.bed_c)
        if self._send(commands.preheat(hot, bed)):
            panel = self.query_one("#pr-controls", ParamPanel)
            panel.set_value("hotend_c", hot)
            panel.set_value("bed_c", bed)
            self.show_info(f"preheating for {material.material.display_name}: hot end {hot:g} °C, bed {bed:g} °C")

    def action_cooldown(self) -> None:
        if self._send(commands.cooldown()):
            panel = self.query_one("#pr-controls", ParamPanel)
            panel.set_value("hotend_c", 0.0)
            panel.set_value("bed_c", 0.0)
            panel.set_value("fan_percent", 0.0)
            self.show_info("cooling down: heaters and fan off")

    def on_param_panel_changed(self, event: ParamPanel.Changed) -> None:
        if event.panel.id != "pr-controls":
            return
        event.stop()
        to_gcode = CONTROL_GCODE.get(event.name)
        if to_gcode is not None:
            self._send(to_gcode(float(event.value)))

    def action_focus_send(self) -> None:
        self.query_one(ContentSwitcher).current = "pr-terminal-view"
        self.query_one("#pr-send", Input).focus()

    def action_focus_jog(self) -> None:
        self.action_toggle_view("pr-controls-view")
        self.query_one(JogPad).focus()

    VIEWS = ("pr-terminal-view", "pr-controls-view", "pr-layer-view")

    def action_toggle_view(self, to: str | None = None) -> None:
        """v: the terminal, the console's controls, the layer printing, in turn."""
        switcher = self.query_one(ContentSwitcher)
        switcher.current = to or self.VIEWS[(self.VIEWS.index(switcher.current) + 1) % len(self.VIEWS)]
        if switcher.current == "pr-layer-view":
            self.call_after_refresh(self.show_layer)

    def action_toggle_travels(self) -> None:
        self.travels = not self.travels
        self.show_layer()

    def action_toggle_temperature_lines(self) -> None:
        self.show_temperature_lines = not self.show_temperature_lines
        self.show_info("temperature reports " + ("shown" if self.show_temperature_lines else "hidden")
                       + " in the terminal (f)")

    @guarded
    def on_input_submitted(self, event: Input.Submitted) -> None:
        if event.input.id != "pr-send":
            return
        event.stop()
        line = event.value.strip()
        event.input.value = ""
        if not line:
            return
        event.input.remember(line)
        self._send([line])

    # -- the terminal ---------------------------------------------------------------------------
    def _write(self, text: str) -> None:
        self.query_one("#pr-terminal", Terminal).add(text)

    def _shown(self, text: str) -> bool:
        if text == "ok" or not text.strip():
            return False
        return self.show_temperature_lines or not TEMPERATURE_REPORT.match(text)

    def _read_traffic(self) -> None:
        """The printer's replies from the link's traffic log (what was sent by hand is echoed when
        sent; the job's own lines are not shown)."""
        for source in (self.job, self.console):
            if source is None:
                continue
            traffic = source.traffic
            last = self._traffic_seen.get(id(source))
            new = _after(traffic, last)
            if new:
                self._traffic_seen[id(source)] = new[-1]
            for _, direction, text in new:
                if direction == "<-" and self._shown(text):
                    self._write(text)

    # -- events ---------------------------------------------------------------------------------
    def _draw_progress(self) -> None:
        pending, self._pending_progress = self._pending_progress, None
        if pending is not None:
            self.handle_event(*pending)
        self._read_traffic()
        if self.clock is not None and self.printing():
            self.query_one("#pr-clock", Label).update(self.clock.summary(time.monotonic()))

    @guarded
    def on_printer_event(self, message: PrinterEvent) -> None:
        self.handle_event(message.event, message.source)

    def handle_event(self, event, source=None) -> None:
        """One event of printer.stream (or the console), shown where it belongs."""
        kind = type(event).__name__
        if kind == "JobProgress":
            if source is not self.job:
                return
            self.progress_fraction = event.percent / 100.0
            if self.clock is not None:
                self.clock.acked(event.line - 1, time.monotonic())
            self.show_progress(self.progress_fraction, event.layer, event.layer_count)
            self._follow_layer(event.line - 1, event.layer)
        elif kind == "Temperatures":
            self.show_temperatures(event.hotend_c, event.hotend_target_c, event.bed_c, event.bed_target_c)
        elif kind == "Position":
            self.show_info(f"position X {event.x:.2f}  Y {event.y:.2f}  Z {event.z:.2f}  E {event.e:.2f}")
        elif kind == "StateChanged":
            if source is self.console:
                self._console_state(event)
            elif source is self.job:
                self._job_state(event)
        else:
            log.info("print event %r", event)

    def _console_state(self, event) -> None:
        if self.printing():
            return
        self._write(f"[{event.state}]" + (f" {event.reason}" if event.reason else ""))
        words = {"ready": "connected", "closed": "not connected"}
        self.show_console_state(words.get(event.state, event.state), event.reason)
        if event.state == "ready":
            self.clear_error("console")
        elif event.state in ("failed", "disconnected", "halted"):
            self.show_error(event.reason or f"printer {event.state}", source="console")

    def _job_state(self, event) -> None:
        self._draw_progress_now()
        state = event.state
        if self.clock is not None:
            now = time.monotonic()
            if state in ("pausing", "paused"):
                self.clock.paused(now)
            elif state == "printing":
                self.clock.resumed(now)
        self.show_state(state, event.reason)
        self._write(f"[{state}]" + (f" {event.reason}" if event.reason else ""))
        if state == "disconnected" and not getattr(self.job, "connected", True):
            self._offer_kept("the job server ended during the print")
            return
        if state == "printing":
            self.clear_error("job")
            if self._resume_attempt is not None:  # the resume took
                self._resume_attempt = None
                self.resume_layer = None
                self.query_one("#pr-offer", Label).update("")
                self.refresh_bindings()
        if state in TERMINAL:
            self.app.wrote([self.app.out_dir / "print-traffic.log"])  # the job server wrote it
            self.armed = None
            self._tick()
        if state == "done":
            self.progress_fraction = 1.0
            self.query_one("#pr-bar", ProgressBar).update(total=100, progress=100)
            self.show_info("print finished")
        elif state in RESUMABLE and event.resume_layer is not None:
            # a failed attempt to resume changes nothing: the same layer is offered again
            layer = self._resume_attempt if self._resume_attempt is not None else event.resume_layer
            self.offer_resume(layer, f"printer {state}")
        elif state in ("halted", "failed", "stopped"):
            self.show_error(event.reason or f"printer {state}", source="job")
        if state in ("done", "cancelled", "stopped", "halted") and self.console is None:
            # temperatures keep coming after the job: the console takes the port back
            self.set_timer(0.3, self._reconnect_after_job)

    def _reconnect_after_job(self) -> None:
        if self._on_host is not None or self.host_kind() is not None:
            return  # the host holds the printer
        if self.printing() or self.console is not None or self.job is None or self.job.state not in TERMINAL:
            return
        try:
            self.job.wait(5)
            self._open_console()
        except Exception as err:
            self._write(f"could not reconnect for temperatures: {err}")

    def _draw_progress_now(self) -> None:
        pending, self._pending_progress = self._pending_progress, None
        if pending is not None:
            self.handle_event(*pending)

    def show_temperatures(self, hotend_c, hotend_target_c, bed_c, bed_target_c) -> None:
        now = time.monotonic()
        if hotend_c is not None:
            self.query_one("#pr-hotend-chart", TemperatureChart).history.add(now, hotend_c, hotend_target_c)
            self.query_one("#pr-hotend", Label).update(f"hot end {hotend_c:6.1f} / {hotend_target_c or 0:.0f} °C")
        if bed_c is not None:
            self.query_one("#pr-bed-chart", TemperatureChart).history.add(now, bed_c, bed_target_c)
            self.query_one("#pr-bed", Label).update(f"bed     {bed_c:6.1f} / {bed_target_c or 0:.0f} °C")
        self._refresh_charts()

    def show_progress(self, fraction: float, layer: int | None, layers: int | None) -> None:
        self.query_one("#pr-bar", ProgressBar).update(total=100, progress=100 * fraction)
        parts = []
        if layer is not None:
            if layer < 0:
                parts.append("start code")
            else:
                parts.append(f"layer {layer + 1}/{layers}" if layers else f"layer {layer + 1}")
        parts.append(f"{100 * fraction:.0f} %")
        self.query_one("#pr-progress-text", Label).update(" · ".join(parts))

    def progress_line(self) -> str:
        return str(self.query_one("#pr-progress-text", Label).render())

    def show_state(self, state: str, text: str = "") -> None:
        """The job's state (and the console's, when it holds the port after the job)."""
        self.state = state
        self._job_words = f"{state.upper()}" + (f" — {text}" if text else "")
        self._show_states()

    def show_console_state(self, state: str, text: str = "") -> None:
        self.console_state = state
        self._console_words = state.upper() + (f" — {text}" if text and state != "connected" else "")
        if state == "connected":
            self._console_words = f"CONNECTED to {self.console.port if self.console else ''}".strip()
        self._show_states()

    def _show_states(self) -> None:
        job = getattr(self, "_job_words", "") if self.job is not None else ""
        link = getattr(self, "_console_words", "") if self.console is not None and not self.printing() else ""
        self.query_one("#pr-state", Label).update(" · ".join(filter(None, (job, link))))
        self.refresh_bindings()

    def offer_resume(self, layer: int, why: str) -> None:
        """The offer in a line of its own (the reason stands in the state above)."""
        self.resume_layer = layer
        self.refresh_bindings()
        text = f"{why}: press r to resume in layer {layer + 1}"
        self.query_one("#pr-offer", Label).update(text)
        self.show_info(text)

    # -- the layer printing ---------------------------------------------------------------------
    def _follow_layer(self, index: int, layer: int) -> None:
        self._acked_file_line = self.gcode_job.lines[index].file_line if self.gcode_job and index >= 0 else 0
        if layer != self.current_layer:
            self.current_layer = layer
        if self.query_one(ContentSwitcher).current == "pr-layer-view":
            self.show_layer()

    def show_layer(self) -> None:
        import numpy as np

        from fab.tui import toolpaths

        if not self.layer_paths:
            return
        layer = max(self.current_layer, 0)
        if layer >= len(self.layer_paths):
            layer = len(self.layer_paths) - 1
        paths = self.layer_paths[layer]
        upto, head = None, None
        if paths.file_lines is not None and self.current_layer >= 0:
            upto = int(np.searchsorted(paths.file_lines, getattr(self, "_acked_file_line", 0), side="right"))
            if upto > 0:
                head = tuple(paths.segments_mm[upto - 1, 2:])
        view = self.query_one("#pr-layer", ImageView)
        view.set_image(toolpaths.picture(self.layer_paths, layer, view.picture_size(), bounds=self._layer_bounds,
                                         travels=self.travels, head_mm=head, upto=upto))
        self.query_one("#pr-legend", Label).update(toolpaths.legend(paths, travels=self.travels))
        self.query_one("#pr-layer-label", Label).update(
            f"layer {layer + 1}/{len(self.layer_paths)} · z {paths.z_mm:.2f} mm"
            + (f" · head at X {head[0]:.1f} Y {head[1]:.1f}" if head else "") + " · t travels")

    def on_unmount(self) -> None:
        # however the app ends (not only by its quit key): no thread left polling; a print left to
        # its job server was let go already, and its simulated printer must go on
        if not self._backgrounded:
            self.stop_everything()

    def stop_everything(self, background: bool = False) -> None:
        """On quit: a running print goes on in its job server (``background``) or is cancelled
        (heaters off); the console is closed and the simulator stopped (but for a print in the
        background: it lives in this process and ends with it)."""
        printing = self.printing()
        self._backgrounded = printing and background
        try:
            if printing and background:
                self.job.detach()
            elif printing:
                self.job.cancel()
                self.job.wait(10)
            if self.job is not None and getattr(self.job, "connected", False):
                self.job.quit()  # an ended job's server has nothing left to do
                self.job.detach()
        except Exception:
            log.exception("leaving the print job")
        if self.console is not None:
            try:
                self.console.close()
            except Exception:
                log.exception("closing the console")
            self.console = None
        if self.simulator is not None and not (printing and background):
            try:
                self.simulator.stop()
            except Exception:
                log.exception("stopping the simulator")
            self.simulator = None


def _job_server_runs(pid: int) -> bool:
    """Whether process ``pid`` is a job server still (after a restart the number may be another's)."""
    import os

    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return b"fab.tui.background" in f.read()
    except FileNotFoundError:
        return False
    except OSError:  # no /proc (macOS): whether it exists at all
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True


def _after(traffic, last) -> list:
    """The entries of ``traffic`` (a deque another thread appends to) after ``last``."""
    items = list(traffic)
    if last is None:
        return items
    for i in range(len(items) - 1, -1, -1):
        if items[i] is last:
            return items[i + 1:]
    return items[-200:]
