"""The `fab` command: one subcommand per step, each in its own module under fab/commands/.

Exit status: 0 success, 2 bad input (one line naming the file and the problem), 1 internal error;
a print that did not finish: 3 cancelled or stopped on purpose, 4 a printer fault (fab.errors).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import signal
import sys
import traceback

from fab.errors import FabError

# Order is the order `fab --help` lists them: the way from photos to a print.
COMMANDS = ["demo", "depth", "relief", "mesh", "profiles", "slice", "simulate", "print", "tui"]

log = logging.getLogger("fab")


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse's own usage errors also exit 2, in one line
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="fab", description="From phone photos to a printed bas-relief.")
    parser.add_argument("--version", action="version", version=_version())
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMANDS:
        importlib.import_module(f"fab.commands.{name}").register(sub)
    return parser


def _version() -> str:
    from fab import __version__

    return f"fab {__version__}"


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    if not argv:
        argv = ["tui"]
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    # (the TUI's event loop keeps its own handlers)
    previous = _terminate_as_interrupt() if args.command != "tui" else None
    try:
        return int(args.func(args) or 0)
    except FabError as err:
        print(f"fab: error: {err}", file=sys.stderr)
        return err.exit_status
    except Terminated:
        print("fab: terminated", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print("fab: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `fab profiles | head`: the reader has gone, which is not an error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except Exception as err:  # an internal fault: one line for the operator, details on request
        if os.environ.get("FAB_DEBUG"):
            traceback.print_exc()
        print(
            f"fab: internal error: {type(err).__name__}: {err} (set FAB_DEBUG=1 for details)",
            file=sys.stderr,
        )
        return 1
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the program is, so that it unwinds as on Ctrl-C: partial outputs are
    removed (fab.outputs), a print in progress is stopped safely."""


def _terminate_as_interrupt():
    """Make SIGTERM raise ``Terminated``; the previous handler (None off the main thread)."""
    def raise_terminated(signum, frame):
        raise Terminated()

    try:
        return signal.signal(signal.SIGTERM, raise_terminated)
    except ValueError:  # not the main thread: leave the signal alone
        return None
