"""`fab tui` (and `fab` alone): the terminal UI that walks from photos to a finished print."""

from __future__ import annotations

from pathlib import Path

from fab.commands.numbers import real


def register(sub) -> None:
    p = sub.add_parser("tui", help="the terminal UI: input → relief → mesh → slice → print")
    p.add_argument("-o", "--out", type=Path, default=Path("fab-out/tui"), help="where outputs are written (default: fab-out/tui)")
    p.add_argument("--dir", type=Path, default=None, help="folder the file tree starts in (default: the current one)")
    p.add_argument("--sim-time-scale", type=real(0, 10000, above=True), default=1.0,
                   help="the simulated printer runs this many times faster than real time (default: 1)")
    p.set_defaults(func=run)


def run(args) -> int:
    import sys

    from fab.errors import FabError

    if not (sys.stdin.isatty() and sys.stdout.isatty()):
        raise FabError("fab tui", "needs a terminal to draw in: run it in one, or use the subcommands (fab --help)")
    from fab.tui.app import FabApp

    app = FabApp(start_dir=args.dir, out_dir=args.out, sim_time_scale=args.sim_time_scale)
    app.run()
    return int(app.return_code or 0)
