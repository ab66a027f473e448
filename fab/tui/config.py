"""What the TUI remembers between runs: last printer, material, port and parameters.

One JSON file in the user's config directory (``$XDG_CONFIG_HOME/fab/tui.json``, by default
``~/.config/fab/tui.json``). A missing or unreadable file means "nothing remembered", never an error
that keeps the UI from starting.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

from fab.outputs import write_atomic

log = logging.getLogger("fab.tui")


def config_dir() -> Path:
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "fab"


def state_dir() -> Path:
    """Where the log lives (``$XDG_STATE_HOME/fab``, by default ``~/.local/state/fab``)."""
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "fab"


def config_path() -> Path:
    return config_dir() / "tui.json"


def load() -> dict:
    path = config_path()
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        return {}
    except (OSError, ValueError) as err:
        log.warning("%s: ignored, not readable as JSON (%s)", path, err)
        return {}
    return data if isinstance(data, dict) else {}


def save(data: dict) -> Path:
    path = config_path()
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_atomic(path, json.dumps(data, indent=2, sort_keys=True, default=_plain) + "\n")


def _plain(value):
    # numpy scalars, tuples from frozen dataclasses, paths
    if hasattr(value, "item"):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"cannot remember a {type(value).__name__}")
