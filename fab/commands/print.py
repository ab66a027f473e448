"""`fab print FILE.gcode --port PORT [--profile ultimaker2] [--simulate]`: stream a job to the printer.

Pre-flight checks the file against the profile first (build volume, temperatures, USB flavour).
A live line on the terminal shows lines, percent, layer, ETA and temperatures. Ctrl-C cancels the
job (heaters off, head lifted); a second Ctrl-C sends an emergency stop.

A print the printer interrupted (reset, disconnect, its own stop, no reply) is kept on disk
(fab.print_state); ``--resume`` goes on from there and ``--resume-layer N`` from the start of layer N
(1-based, as the progress line counts), both with the re-home, heat and restore sequence of
``PrintJob.resume_from``. Exit status: 0 done, 2 bad input, 3 cancelled or stopped by the user,
4 a printer fault.

`--octoprint URL --api-key KEY` or `--moonraker URL` hand the checked file to a print host instead
(fab/commands/print_host.py), with the same live line; Ctrl-C cancels through the host.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from fab.commands.numbers import integer, real
from fab.errors import EXIT_CANCELLED, EXIT_PRINTER_FAULT, FabError, PrintStopped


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
    p.add_argument("--time-scale", type=real(0, 10000, above=True), default=20.0,
                   help="with --simulate: how much faster than real time the printer moves and heats (default: %(default)s)")
    p.add_argument("--log", help="write the session's serial traffic to this file as it goes")
    resume = p.add_mutually_exclusive_group()
    resume.add_argument("--resume-layer", type=integer(), metavar="N",
                        help="start at layer N (1-based), after re-homing XY, heating and restoring Z and E")
    resume.add_argument("--resume", action="store_true",
                        help="go on where the printer interrupted this file's last print (kept on disk)")
    from fab.commands.simulate import add_fault_arguments

    add_fault_arguments(p)  # with --simulate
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

    start_line = _resume_line(args, job, path)
    log_file = _open_log(args.log) if args.log else None

    sim = None
    port = args.port
    if args.simulate:
        from fab.commands.simulate import faults_from
        from printer.simulator import Simulator

        sim = Simulator(profile, time_scale=args.time_scale, faults=faults_from(args),
                        marlin_resend_ok=not args.no_resend_ok)
        port = sim.start()
        print(f"simulated {profile.printer.display_name} on {port} (time scale {args.time_scale:g})", file=sys.stderr)

    bar = _Bar(sys.stderr)

    pj = PrintJob(port, profile, job, on_event=bar.on_event, log_file=log_file)
    if start_line is None:
        pj.start()
    else:
        layer = job.lines[start_line].layer
        bar.message(f"resuming at line {start_line + 1} of {pj.total} (layer {max(layer, 0) + 1}/{job.layer_count}): "
                    "re-homing XY, heating, restoring Z and E")
        pj.resume_from(line=start_line)

    def interrupted(times):
        if times == 1:
            bar.message("cancelling (Ctrl-C again for an emergency stop)")
            pj.cancel()
        else:
            pj.emergency_stop()

    state = wait_for(pj, interrupted)
    bar.close()
    if log_file is not None:
        log_file.close()
    if sim is not None:
        time.sleep(0.05)
        sim.stop()
        print(f"the simulated printer executed {len(sim.executed)} commands", file=sys.stderr)
    return _outcome(args, pj, state, path, start_line or 0, port if not args.simulate else "simulated printer")


# The exit status of each way a print can end before its last line.
_ENDINGS = {
    "cancelled": EXIT_CANCELLED,
    "stopped": EXIT_CANCELLED,  # the emergency stop
    "reset": EXIT_PRINTER_FAULT,
    "disconnected": EXIT_PRINTER_FAULT,
    "halted": EXIT_PRINTER_FAULT,
    "failed": EXIT_PRINTER_FAULT,
}


def _outcome(args, pj, state: str, path: Path, start_line: int, where: str) -> int:
    """Exit 0 when done; else say how it ended, keep a resume point that this run made progress to
    (one that made none leaves the kept one as it was), and raise with the ending's exit status."""
    from fab import print_state

    if state == "done":
        print_state.clear(path)
        print(f"printed {path.name}: {pj.reason}")
        return 0
    # the stream's reset reason counts layers from 0: say it here, counted as people read them
    why = "the printer reset" if state == "reset" else f"print {state}: {pj.reason}"
    stopped_at = f"{pj.acked_index + 1} of {pj.total} lines acknowledged"
    if _ENDINGS.get(state) == EXIT_PRINTER_FAULT and pj.resume_line is not None and pj.acked_index >= start_line:
        print_state.save(print_state.of_job(pj, path, args.profile, sha256=print_state.file_sha256(path),
                                            line=pj.resume_line, layer=pj.resume_layer))
        raise PrintStopped(where, f"{why} ({stopped_at}); to go on from line {pj.resume_line + 1} "
                                  f"(layer {pj.resume_layer + 1}): "
                                  f"fab print {path} --resume (or --resume-layer N)", EXIT_PRINTER_FAULT)
    status = _ENDINGS.get(state, EXIT_PRINTER_FAULT)
    if status == EXIT_PRINTER_FAULT and start_line > 0:  # a resume that got nowhere: the same again
        again = "--resume" if args.resume else f"--resume-layer {args.resume_layer}"
        raise PrintStopped(where, f"{why} before any line of the resumed job; to try again: "
                                  f"fab print {path} {again}", status)
    raise PrintStopped(where, f"{why} ({stopped_at})", status)


def _resume_line(args, job, path: Path):
    """The job command to start at for --resume-layer / --resume (None: from the beginning)."""
    from fab import print_state

    if args.resume_layer is not None:
        if job.layer_count == 0:
            raise FabError(path, "has no ;LAYER: comments, so there is no layer to resume at")
        if not 1 <= args.resume_layer <= job.layer_count:
            raise FabError("--resume-layer", f"{path.name} has layers 1 to {job.layer_count}, not {args.resume_layer}")
        return job.layer_start(args.resume_layer - 1)
    if not args.resume:
        return None
    kept = print_state.load()
    if kept is None:
        raise FabError(path, f"no interrupted print is kept ({print_state.state_path()}): "
                             "use --resume-layer N to choose the layer")
    if kept.file != str(path.resolve()):
        raise FabError(path, f"the interrupted print kept is of {kept.file}, not this file; "
                             "resume that one, or use --resume-layer N")
    if kept.sha256 != print_state.file_sha256(path) or kept.lines_total != len(job.lines):
        raise FabError(path, "has changed since its print was interrupted: use --resume-layer N to choose the layer")
    if kept.profile != args.profile:
        raise FabError("--profile", f"the interrupted print ran with --profile {kept.profile}, not {args.profile}")
    if kept.state == "printing" and kept.socket:
        from printer.job import TERMINAL
        from printer.server import RemoteJob

        running = RemoteJob.attach(kept.socket)
        if running is not None:
            running.detach()
            if running.state not in TERMINAL:
                raise FabError(path, f"fab's job server is printing it now, on {running.port} (open fab to see "
                                     "it); --resume is for a print that stopped")
    return kept.resume_line


def _open_log(path: str):
    """The session log, written line by line as the print goes (a killed print still leaves it)."""
    try:
        return open(path, "w", encoding="utf-8", buffering=1)
    except OSError as err:
        raise FabError(path, f"cannot write the log: {err.strerror}") from None


def wait_for(job, interrupted) -> str:
    """The job's final state; each Ctrl-C meanwhile calls ``interrupted(times so far)``."""
    times = 0
    while True:
        try:
            state = job.wait(0.2)
            if job.finished:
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
        from printer.job import JobProgress, StateChanged
        from printer.protocol import Temperatures

        if isinstance(event, JobProgress):
            self.progress = event
            self.draw()
        elif isinstance(event, Temperatures):
            self.temps = event
            self.draw()
        elif isinstance(event, StateChanged) and event.state in ("printing", "pausing", "paused", "cancelling",
                                                                   "halting", "failing"):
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
