"""Errors become one readable line on the screen; the details go to the log file."""

from __future__ import annotations

import logging
from pathlib import Path

from fab.errors import FabError
from fab.tui import config

log = logging.getLogger("fab.tui")
_log_path: Path | None = None


def setup_logging() -> Path:
    """Send the ``fab`` loggers to ``$XDG_STATE_HOME/fab/tui.log`` (once per process)."""
    global _log_path
    path = config.state_dir() / "tui.log"
    if _log_path == path:
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    handler = logging.FileHandler(path, encoding="utf-8")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger("fab")
    for old in [h for h in root.handlers if getattr(h, "_fab_tui", False)]:
        root.removeHandler(old)
        old.close()
    handler._fab_tui = True
    root.addHandler(handler)
    root.setLevel(logging.INFO)
    _log_path = path
    return path


def log_path() -> Path:
    return _log_path or setup_logging()


# The pipeline's errors name the command line's flags; on screen the person sees fields. Longest
# first, so "--relief-mm/--base-mm" is not read as "--relief-mm" followed by junk.
FIELDS_OF_FLAGS = {
    "--relief-mm/--base-mm": "relief or base (F3 Mesh)",
    "--flavor usb": "flavour usb (F4 Slice)",
    "--flavor": "flavour (F4 Slice)",
    "--width-mm": "width (F3 Mesh)",
    "--relief-mm": "relief (F3 Mesh)",
    "--base-mm": "base (F3 Mesh)",
    "--frame-mm": "frame w/frame h (F3 Mesh)",
    "--hole-mm": "hole (F3 Mesh)",
    "--fit": "fit bed (F3 Mesh)",
    "--layer-mm": "layer (F4 Slice)",
    "--focus": "focal depth (F2 Relief)",
    "--max-error-mm": "mesh tolerance",
}


def on_screen(text: str) -> str:
    """``text`` with the command line's flags replaced by the fields the TUI shows."""
    for flag, field in FIELDS_OF_FLAGS.items():
        text = text.replace(flag, field)
    return text


def describe(err: BaseException) -> str:
    """The line the operator reads; the traceback, if any, is written to the log."""
    if isinstance(err, FabError):
        log.warning("%s", err)
        return on_screen(str(err))
    log.error("internal error", exc_info=(type(err), err, err.__traceback__))
    return f"internal error: {type(err).__name__}: {err} (details in {log_path()})"
