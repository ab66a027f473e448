"""Step 5: port (pyserial's list, or the simulated printer), connect and print; temperatures with
targets and history; progress with layer, percent and ETA; pause, resume, cancel, emergency stop
(one confirming key); a terminal pane for G-code by hand; resume from the last layer after a reset."""

from __future__ import annotations

import logging
import time
from collections import deque

from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.message import Message
from textual.widgets import Input, Label, ProgressBar, RichLog, Select, Sparkline

from fab.tui import ports
from fab.tui.steps.base import Step, guarded

log = logging.getLogger("fab.tui")
TERMINAL = ("idle", "done", "cancelled", "stopped", "halted", "reset", "disconnected", "failed")
HISTORY = 60  # temperature samples kept for the graphs
CONFIRM_S = 5.0  # how long "press y to confirm" stays armed


class PrinterEvent(Message):
    """An event of the print job, carried from the job's thread to the UI."""

    def __init__(self, event) -> None:
        super().__init__()
        self.event = event


class PrintStep(Step):
    HOME = "#pr-port"
    DEFAULT_CSS = """
    PrintStep #pr-left { width: 1fr; min-width: 38; }
    PrintStep #pr-right { width: 1fr; }
    PrintStep .pr-row { height: 1; }
    PrintStep .pr-row Label { width: 9; }
    PrintStep .pr-row Select { width: 1fr; height: 1; }
    PrintStep .pr-temp { height: 1; }
    PrintStep Sparkline { height: 2; margin: 0 0 1 0; }
    PrintStep #pr-state { height: auto; text-style: bold; }
    PrintStep #pr-progress-text { height: 1; }
    PrintStep #pr-offer { height: auto; color: $warning; }
    PrintStep #pr-terminal { height: 1fr; border: round $surface-lighten-2; }
    PrintStep #pr-send, PrintStep #pr-send:focus { height: 1; border: none; padding: 0 1; }
    PrintStep #pr-send:focus { background: $accent 30%; }
    """

    BINDINGS = [
        Binding("c", "connect", "Connect+print"),
        Binding("p", "pause_resume", "Pause/resume"),
        Binding("space", "pause_resume", show=False),
        Binding("x", "cancel_print", "Cancel"),
        Binding("exclamation_mark", "emergency", "E-stop"),
        Binding("y", "confirm", "Confirm", show=False),
        Binding("r", "resume_from_layer", "Resume at layer", show=False),
        Binding("g", "focus_send", "G-code"),
        Binding("o", "refresh_ports", "Ports", show=False),
    ]

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.job = None
        self.simulator = None
        self.hotend = deque(maxlen=HISTORY)
        self.bed = deque(maxlen=HISTORY)
        self.armed: tuple[str, float] | None = None
        self.resume_layer: int | None = None
        self.state = "idle"
        self.progress_fraction = 0.0
        self.gcode_job = None

    def body(self) -> ComposeResult:
        with Horizontal(classes="step-body"):
            with Vertical(id="pr-left"):
                with Horizontal(classes="pr-row"):
                    yield Label("port")
                    yield Select(self._port_options(), compact=True, value=self._remembered_port(), allow_blank=False, id="pr-port")
                yield Label("", id="pr-state")
                yield Label("hot end  –", id="pr-hotend", classes="pr-temp")
                yield Sparkline([], id="pr-hotend-graph")
                yield Label("bed      –", id="pr-bed", classes="pr-temp")
                yield Sparkline([], id="pr-bed-graph")
                yield ProgressBar(total=100, show_eta=False, id="pr-bar")
                yield Label("", id="pr-progress-text")
                yield Label("", id="pr-offer")
            with Vertical(id="pr-right"):
                terminal = RichLog(id="pr-terminal", max_lines=500, wrap=False)
                terminal.border_title = "printer"
                yield terminal
                yield Input(compact=True, placeholder="G-code to send (g), Enter sends", id="pr-send")

    # -- ports ----------------------------------------------------------------------------------
    def _port_options(self):
        return ports.list_ports()

    def _remembered_port(self):
        port = self.app.settings.get("port", ports.SIMULATED)
        return port if port in {device for _, device in self._port_options()} else ports.SIMULATED

    def action_refresh_ports(self) -> None:
        select = self.query_one("#pr-port", Select)
        current = select.value
        select.set_options(self._port_options())
        select.value = current if current in {d for _, d in self._port_options()} else ports.SIMULATED

    def on_select_changed(self, event: Select.Changed) -> None:
        if event.select.id == "pr-port":
            self.app.settings["port"] = event.value
            self.app.remember()

    # -- the job --------------------------------------------------------------------------------
    def _post(self, event) -> None:
        """From the job's thread. Progress comes with every acknowledged line (thousands a second on
        a fast link): only the newest is kept and drawn ten times a second; the rest go at once."""
        if type(event).__name__ == "JobProgress":
            self._pending_progress = event
        else:
            self.post_message(PrinterEvent(event))

    def on_mount(self) -> None:
        self._pending_progress = None
        self.set_interval(0.1, self._draw_progress)

    def _draw_progress(self) -> None:
        event, self._pending_progress = self._pending_progress, None
        if event is not None:
            self.handle_event(event)

    @guarded
    def action_connect(self, from_layer: int | None = None) -> None:
        if self.job is not None and self.state not in TERMINAL:
            self.show_error("a job is running: pause (p) or cancel (x) it first")
            return
        if self.app.gcode_path is None:
            self.show_error("no G-code yet: go back to Slice (F4)")
            return
        from printer.stream import PrintJob
        from printer.gcode import read_job
        from printer.preflight import require_ok
        port = self.query_one("#pr-port", Select).value
        profile = self.app.printer
        path = self.app.gcode_path
        if from_layer is None or self.job is None:
            with open(path, encoding="utf-8", errors="replace") as f:
                self.gcode_job = read_job(f)
            require_ok(self.gcode_job, profile, path)  # nothing is sent unless the file suits the printer
        if port == ports.SIMULATED:
            port = self._start_simulator(profile)
        self.resume_layer = None
        self.query_one("#pr-offer", Label).update("")
        self.progress_fraction = 0.0
        self._write(f"connecting to {port}")
        if from_layer is not None and self.job is not None:
            self.job.resume_from(port=port)  # at the line offered (within layer from_layer)
            return
        self.job = PrintJob(port, profile, self.gcode_job, on_event=self._post)
        self.job.start()

    def _start_simulator(self, profile) -> str:
        if self.simulator is None:
            from printer.simulator import Simulator
            self.simulator = Simulator(profile, **self.app.simulator_options)
            path = self.simulator.start()
            self._write(f"simulated printer on {path}")
            self.simulator_path = path
        return self.simulator_path

    @guarded
    def action_pause_resume(self) -> None:
        if self.job is None:
            return
        if self.state == "paused":
            self.job.resume()
        elif self.state == "printing":
            self.job.pause(park=True)

    @guarded
    def action_cancel_print(self) -> None:
        if self.job is not None:
            self._arm("cancel", "cancel the print? press y to confirm (heaters off, safe end)")

    @guarded
    def action_emergency(self) -> None:
        if self.job is not None:
            self._arm("estop", "EMERGENCY STOP (M112)? press y — the printer halts and must be reset")

    def _arm(self, what: str, text: str) -> None:
        self.armed = (what, time.monotonic())
        self.query_one("#pr-offer", Label).update(text)

    @guarded
    def action_confirm(self) -> None:
        if self.armed is None or time.monotonic() - self.armed[1] > CONFIRM_S:
            self.armed = None
            return
        what, _ = self.armed
        self.armed = None
        self.query_one("#pr-offer", Label).update("")
        if what == "cancel":
            self.job.cancel()
        elif what == "estop":
            self.job.emergency_stop()

    @guarded
    def action_resume_from_layer(self) -> None:
        if self.resume_layer is not None:
            self.action_connect(from_layer=self.resume_layer)

    def action_focus_send(self) -> None:
        self.query_one("#pr-send", Input).focus()

    @guarded
    def on_input_submitted(self, event: Input.Submitted) -> None:
        if event.input.id != "pr-send":
            return
        line = event.value.strip()
        event.input.value = ""
        if not line:
            return
        if self.job is None:
            self.show_error("not connected: press c to connect")
            return
        self._write(f"> {line}")  # the printer's answer comes back as a message event
        self.job.send_manual(line)

    # -- events from the job --------------------------------------------------------------------
    def _write(self, text: str) -> None:
        self.query_one("#pr-terminal", RichLog).write(text)

    @guarded
    def on_printer_event(self, message: PrinterEvent) -> None:
        self.handle_event(message.event)

    def handle_event(self, event) -> None:
        """One event of printer.stream, shown where it belongs."""
        kind = type(event).__name__
        if kind == "JobProgress":
            self.progress_fraction = event.percent / 100.0
            self.show_progress(self.progress_fraction, event.layer, event.layer_count, event.eta_s)
        elif kind == "Temperatures":
            self.show_temperatures(event.hotend_c, event.hotend_target_c, event.bed_c, event.bed_target_c)
        elif kind == "PrinterMessage":
            self._write(event.text)
        elif kind == "StateChanged":
            self._draw_progress()  # the last line's progress before the new state
            self.show_state(event.state, event.reason)
            self._write(f"[{event.state}]" + (f" {event.reason}" if event.reason else ""))
            if event.state in TERMINAL:
                self._save_traffic()
            if event.state == "done":
                self.progress_fraction = 1.0
                self.query_one("#pr-bar", ProgressBar).update(total=100, progress=100)
                self.show_info("print finished")
            elif event.state in ("reset", "disconnected", "failed", "halted") and event.resume_layer is not None:
                self.offer_resume(event.resume_layer, event.reason or f"printer {event.state}")
            elif event.state in ("halted", "failed", "stopped"):
                self.show_error(event.reason or f"printer {event.state}")
        else:
            log.info("print event %r", event)

    def _save_traffic(self) -> None:
        """The session's traffic, for when something went wrong (out/print-traffic.log)."""
        from fab.outputs import write_atomic

        t0 = self.job.traffic[0][0] if self.job.traffic else 0.0
        text = "".join(f"{t_s - t0:10.3f} {direction} {line}\n" for t_s, direction, line in list(self.job.traffic))
        path = write_atomic(self.app.out_dir / "print-traffic.log", text)
        self.app.wrote([path])

    def show_temperatures(self, hotend_c, hotend_target_c, bed_c, bed_target_c) -> None:
        if hotend_c is not None:
            self.hotend.append(hotend_c)
            self.query_one("#pr-hotend", Label).update(f"hot end {hotend_c:6.1f} / {hotend_target_c or 0:.0f} °C")
            self.query_one("#pr-hotend-graph", Sparkline).data = list(self.hotend)
        if bed_c is not None:
            self.bed.append(bed_c)
            self.query_one("#pr-bed", Label).update(f"bed     {bed_c:6.1f} / {bed_target_c or 0:.0f} °C")
            self.query_one("#pr-bed-graph", Sparkline).data = list(self.bed)

    def show_progress(self, fraction: float, layer: int | None, layers: int | None, eta_s: float | None) -> None:
        self.query_one("#pr-bar", ProgressBar).update(total=100, progress=100 * fraction)
        parts = []
        if layer is not None:
            shown = max(layer, 0) + 1  # the job counts layers from 0, people from 1
            parts.append(f"layer {shown}/{layers}" if layers else f"layer {shown}")
        parts.append(f"{100 * fraction:.0f} %")
        if eta_s is not None:
            parts.append(f"ETA {int(eta_s // 60)}:{int(eta_s % 60):02d}")
        self.query_one("#pr-progress-text", Label).update(" · ".join(parts))

    def show_state(self, state: str, text: str = "") -> None:
        self.state = state
        self.query_one("#pr-state", Label).update(f"{state.upper()}" + (f" — {text}" if text else ""))

    def offer_resume(self, layer: int, why: str) -> None:
        self.resume_layer = layer
        self.query_one("#pr-offer", Label).update(f"{why}: press r to resume in layer {layer + 1}")
        self.show_info(f"{why}: press r to resume in layer {layer + 1}")

    def stop_everything(self) -> None:
        """On quit: a running print is cancelled (heaters off), the simulator stopped."""
        if self.job is not None and self.job.state not in TERMINAL:
            try:
                self.job.cancel()
                self.job.wait(10)
            except Exception:
                log.exception("cancelling the print job")
        if self.simulator is not None:
            try:
                self.simulator.stop()
            except Exception:
                log.exception("stopping the simulator")
            self.simulator = None
