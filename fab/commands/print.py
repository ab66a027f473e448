"""`fab print FILE.gcode --port PORT [--profile ultimaker2] [--simulate]`: stream a job to the printer.

Pre-flight checks the file against the profile first (build volume, temperatures, USB flavour).
A live line on the terminal shows lines, percent, layer, ETA and temperatures. Ctrl-C cancels the
job (heaters off, head lifted); a second Ctrl-C sends an emergency stop.

`--octoprint URL --api-key KEY` or `--moonraker URL` hand the checked file to a print host instead
(fab/commands/print_host.py), with the same live line; Ctrl-C cancels through the host.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from fab.errors import FabError


def register(sub) -> None:
    p = sub.add_parser("print", help="stream a G-code file to the printer (or to a simulated one)")
    p.add_argument("file", help="the G-code file (USB flavour)")
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--port", help="serial port or pyserial URL, e.g. /dev/ttyACM0")
    where.add_argument("--simulate", action="store_true", help="start a simulated printer and print to it")
    where.add_argument("--octoprint", metavar="URL", help="hand the job to OctoPrint at URL (needs --api-key)")
    where.add_argument("--moonraker", metavar="URL", help="hand the job to Klipper's Moonraker at URL")
    p.add_argument("--api-key", metavar="KEY", help="with --octoprint/--moonraker: the host's API key "
                   "(remembered for the URL, in a file only you can read)")
    p.add_argument("--profile", default="ultimaker2", help="printer profile (default: %(default)s)")
    p.add_argument("--time-scale", type=float, default=20.0,
                   help="with --simulate: how much faster than real time the printer moves and heats (default: %(default)s)")
    p.add_argument("--log", help="write the session's serial traffic to this file")
    p.set_defaults(func=run)


def run(args) -> int:
    import profiles
    from printer import gcode, preflight
    from printer.stream import PrintJob

    profile = profiles.load_printer(args.profile)
    path = Path(args.file)
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            job = gcode.read_job(f)
    except FileNotFoundError:
        raise FabError(path, "no such file") from None
    except OSError as err:
        raise FabError(path, f"cannot read: {err.strerror}") from None
    if not job.lines:
        raise FabError(path, "no G-code commands in the file")
    preflight.require_ok(job, profile, path)
    if args.octoprint or args.moonraker:
        from fab.commands.print_host import run_on_host

        return run_on_host(args, path)

    sim = None
    port = args.port
    if args.simulate:
        from printer.simulator import Simulator

        sim = Simulator(profile, time_scale=args.time_scale)
        port = sim.start()
        print(f"simulated {profile.printer.display_name} on {port} (time scale {args.time_scale:g})", file=sys.stderr)

    bar = _Bar(sys.stderr)

    pj = PrintJob(port, profile, job, on_event=bar.on_event)
    pj.start()

    def interrupted(times):
        if times == 1:
            bar.message("cancelling (Ctrl-C again for an emergency stop)")
            pj.cancel()
        else:
            pj.emergency_stop()

    state = wait_for(pj, interrupted)
    bar.close()
    if args.log:
        write_log(args.log, pj.traffic)
    if sim is not None:
        time.sleep(0.05)
        sim.stop()
        print(f"the simulated printer executed {len(sim.executed)} commands", file=sys.stderr)
    if state == "done":
        print(f"printed {path.name}: {pj.reason}")
        return 0
    where = port if not args.simulate else "simulated printer"
    if state == "reset" and pj.resume_layer is not None:
        raise FabError(where, f"{pj.reason} (the job stopped at line {pj.acked_index + 1} of {pj.total})")
    raise FabError(where, f"print {state}: {pj.reason}")


def wait_for(job, interrupted) -> str:
    """The job's final state; each Ctrl-C meanwhile calls ``interrupted(times so far)``."""
    times = 0
    while True:
        try:
            state = job.wait(0.2)
            if job._finished.is_set():
                return state
        except KeyboardInterrupt:
            times += 1
            interrupted(times)


def write_log(path, traffic) -> None:
    with open(path, "w", encoding="utf-8") as f:
        for t_s, direction, text in traffic:
            f.write(f"{t_s:.4f} {direction} {text}\n")


class _Bar:
    def __init__(self, stream, label: str = ""):
        self.stream = stream
        self.label = label  # said before each state: "OctoPrint: printing"
        self.tty = hasattr(stream, "isatty") and stream.isatty()
        self.progress = None
        self.temps = None
        self._last_s = 0.0
        self._drawn = False

    def line(self) -> str:
        p, t = self.progress, self.temps
        parts = []
        if p is not None:
            filled = int(p.percent / 100 * 24)
            parts.append(f"[{'#' * filled}{'.' * (24 - filled)}] {p.percent:5.1f} %")
            parts.append(f"line {p.line}/{p.total}")
            if p.layer_count > 0:
                parts.append(f"layer {max(p.layer, 0) + 1}/{p.layer_count}")
            if p.eta_s is not None:
                parts.append(f"ETA {int(p.eta_s // 60)}:{int(p.eta_s % 60):02d}")
        if t is not None and t.hotend_c is not None:
            parts.append(f"hot end {t.hotend_c:.0f}/{t.hotend_target_c or 0:.0f} °C")
            if t.bed_c is not None:
                parts.append(f"bed {t.bed_c:.0f}/{t.bed_target_c or 0:.0f} °C")
        return "  ".join(parts)

    def on_event(self, event) -> None:
        from printer.stream import Progress, StateChanged, TemperatureUpdate

        if isinstance(event, Progress):
            self.progress = event
            self.draw()
        elif isinstance(event, TemperatureUpdate):
            self.temps = event
            self.draw()
        elif isinstance(event, StateChanged) and event.state in ("printing", "pausing", "paused", "cancelling"):
            reason = f": {event.reason}" if event.reason else ""
            self.message(f"{self.label}{event.state}{reason}")  # the end says itself

    def draw(self) -> None:
        now = time.monotonic()
        if now - self._last_s < (0.1 if self.tty else 5.0):
            return
        self._last_s = now
        if self.tty:
            self.stream.write("\r\x1b[K" + self.line())
            self._drawn = True
        else:
            self.stream.write(self.line() + "\n")
        self.stream.flush()

    def message(self, text: str) -> None:
        if self.tty and self._drawn:
            self.stream.write("\r\x1b[K")
        self.stream.write(text + "\n")
        self.stream.flush()
        self._drawn = False

    def close(self) -> None:
        if self.progress is not None:
            self._last_s = 0.0
            if self.tty:
                self.draw()
                self.stream.write("\n")
            else:
                self.stream.write(self.line() + "\n")
            self.stream.flush()
