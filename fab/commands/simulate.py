"""`fab simulate --profile ultimaker2`: a simulated printer on a pseudo-terminal until Ctrl-C.

Prints the pty path to connect to (pyserial, Printrun, OctoPrint, `fab print --port PATH`).
"""

from __future__ import annotations

import sys
import time

from fab.commands.numbers import real


def register(sub) -> None:
    p = sub.add_parser("simulate", help="run a simulated printer on a pseudo-terminal (prints its path)")
    p.add_argument("--profile", default="ultimaker2", help="printer profile (default: %(default)s)")
    p.add_argument("--dialect", choices=["um2", "marlin2"], help="firmware dialect (default: the profile's)")
    p.add_argument("--time-scale", type=real(0, 10000, above=True), default=1.0,
                   help="how much faster than real time moves and heating run (default: %(default)s)")
    p.add_argument("--corrupt-rate", type=real(0, 1), default=0.0, help="fault: corrupted bytes per byte sent to the printer")
    p.add_argument("--duration", type=real(0, 1e6, unit="s", above=True), default=None, help="stop after this many seconds (default: run until Ctrl-C)")
    p.set_defaults(func=run)


def run(args) -> int:
    import profiles
    from printer.simulator import Faults, Simulator

    profile = profiles.load_printer(args.profile)
    sim = Simulator(profile, dialect=args.dialect, time_scale=args.time_scale,
                    faults=Faults(corrupt_byte_rate=args.corrupt_rate))
    path = sim.start()
    print(path, flush=True)
    print(f"simulated {profile.printer.display_name} ({sim.dialect} firmware, {profile.link.baud} baud) on {path}; "
          "Ctrl-C to stop", file=sys.stderr, flush=True)
    end = time.monotonic() + args.duration if args.duration else None
    try:
        while end is None or time.monotonic() < end:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        sim.stop()
        print(f"executed {len(sim.executed)} commands", file=sys.stderr)
    return 0
