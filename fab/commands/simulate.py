"""`fab simulate --profile ultimaker2`: a simulated printer on a pseudo-terminal until Ctrl-C.

Prints the pty path to connect to (pyserial, Printrun, OctoPrint, `fab print --port PATH`), and the
new path again when a ``--disconnect-after`` fault replaces the port. Every fault the simulated
printer has is a flag (``FAULT_FLAGS``), so that a fault seen at the printer can be reproduced from
the shell; ``--executed-log FILE`` writes the commands the printer executed as it executes them.
"""

from __future__ import annotations

import sys
import time

from fab.commands.numbers import integer, real

RATE = real(0, 1)  # per byte, line or reply
AFTER = integer(1)  # executed commands
FLAG = "flag"  # a fault that is there or not

# flag, Faults field, type, what it does: one row per fault of printer.simulator.Faults
FAULT_FLAGS = [
    ("--corrupt-rate", "corrupt_byte_rate", RATE, "corrupted bytes per byte sent to the printer (at most one a line)"),
    ("--corrupt-reply-rate", "corrupt_reply_rate", RATE, "corrupted bytes per byte the printer sends (at most one a line)"),
    ("--drop-ok-rate", "drop_ok_rate", RATE, "lost `ok`s per ok"),
    ("--spurious-resend-rate", "spurious_resend_rate", RATE, "per accepted line: a Resend for the next line, unasked"),
    ("--duplicate-resend-rate", "duplicate_resend_rate", RATE, "per Resend: sent twice"),
    ("--reset-after", "reset_after", AFTER, "the board reboots after N executed commands"),
    ("--disconnect-after", "disconnect_after", AFTER,
     "the port goes away after N executed commands (a new one appears; its path is printed)"),
    ("--kill-after", "kill_after", AFTER, "the firmware kills itself (Printer halted) after N executed commands"),
    ("--thermal-runaway-after", "thermal_runaway_after", AFTER, "a thermal-runaway error after N executed commands"),
    ("--open-sensor", "open_sensor", FLAG, "the hot end's sensor reads open: MINTEMP at boot (and after each M999)"),
    ("--broken-endstop", "broken_endstop", FLAG, "G28 finds no endstop: the printer says so and stops"),
    ("--seed", "seed", integer(0), "seed of the random faults (default: 0)"),
]


def add_fault_arguments(parser) -> None:
    """The simulated printer's faults as flags (also `fab print --simulate`'s)."""
    g = parser.add_argument_group("faults of the simulated printer")
    for flag, field, kind, text in FAULT_FLAGS:
        if kind == FLAG:
            g.add_argument(flag, dest=f"fault_{field}", action="store_const", const=True, default=None, help=text)
        else:
            g.add_argument(flag, dest=f"fault_{field}", type=kind, default=None,
                           metavar="RATE" if kind is RATE else "N", help=text)
    g.add_argument("--no-resend-ok", action="store_true",
                   help="marlin2: no `ok` after a Resend (as Marlin 2.0.x)")


def faults_from(args):
    """``Faults`` from the flags of ``add_fault_arguments`` (their values are checked by their types)."""
    from printer.simulator import Faults

    given = {field: getattr(args, f"fault_{field}") for _, field, _, _ in FAULT_FLAGS}
    return Faults(**{field: value for field, value in given.items() if value is not None})


def register(sub) -> None:
    p = sub.add_parser("simulate", help="run a simulated printer on a pseudo-terminal (prints its path)")
    p.add_argument("--profile", default="ultimaker2", help="printer profile (default: %(default)s)")
    p.add_argument("--dialect", choices=["um2", "marlin2", "prusa"], help="firmware dialect (default: the profile's)")
    p.add_argument("--time-scale", type=real(0, 10000, above=True), default=1.0,
                   help="how much faster than real time moves and heating run (default: %(default)s)")
    p.add_argument("--duration", type=real(0, 1e6, unit="s", above=True), default=None, help="stop after this many seconds (default: run until Ctrl-C)")
    p.add_argument("--executed-log", metavar="FILE",
                   help="write each command the printer executes to FILE as it runs "
                        "(seconds since start, N<line number> or -, the command)")
    add_fault_arguments(p)
    p.set_defaults(func=run)


def run(args) -> int:
    import profiles
    from fab.errors import FabError
    from printer.simulator import Simulator

    profile = profiles.load_printer(args.profile)
    faults = faults_from(args)
    log = None
    if args.executed_log:
        try:
            log = open(args.executed_log, "w", encoding="utf-8")
        except OSError as err:
            raise FabError(args.executed_log, f"cannot write: {err.strerror}") from None
    sim = Simulator(profile, dialect=args.dialect, time_scale=args.time_scale, faults=faults,
                    marlin_resend_ok=not args.no_resend_ok)
    path = sim.start()
    t0 = time.monotonic()
    print(path, flush=True)
    print(f"simulated {profile.printer.display_name} ({sim.dialect} firmware, {profile.link.baud} baud) on {path}; "
          "Ctrl-C to stop", file=sys.stderr, flush=True)
    end = time.monotonic() + args.duration if args.duration else None
    written = 0
    try:
        while end is None or time.monotonic() < end:
            time.sleep(0.1)
            written = _write_executed(log, sim.executed, written, t0)
            if sim.path != path:  # a disconnect fault: the printer is on a new port now
                path = sim.path
                print(path, flush=True)
                print(f"the simulated printer disconnected; it is on {path} now", file=sys.stderr, flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        sim.stop()
        _write_executed(log, sim.executed, written, t0)
        if log is not None:
            log.close()
        print(f"executed {len(sim.executed)} commands", file=sys.stderr)
    return 0


def _write_executed(log, executed: list, written: int, t0_s: float) -> int:
    """Append the commands executed since the last call (the printer thread only appends)."""
    if log is None:
        return len(executed)
    new = executed[written:]
    for e in new:
        number = f"N{e.line_number}" if e.line_number is not None else "-"
        log.write(f"{e.t_s - t0_s:.3f} {number} {e.command}\n")
    if new:
        log.flush()
    return written + len(new)
