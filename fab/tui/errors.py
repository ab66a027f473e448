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


def describe(err: BaseException) -> str:
    """The line the operator reads; the traceback, if any, is written to the log."""
    if isinstance(err, FabError):
        log.warning("%s", err)
        return str(err)
    log.error("internal error", exc_info=(type(err), err, err.__traceback__))
    return f"internal error: {type(err).__name__}: {err} (details in {log_path()})"
