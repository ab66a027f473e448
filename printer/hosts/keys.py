"""Print hosts' API keys, remembered by URL in ``$XDG_CONFIG_HOME/fab/hosts.json`` (mode 0600).

Keys never go into a log: the HTTP traffic log (``printer.hosts.http``) records no headers.
"""

from __future__ import annotations

import json
import os
from pathlib import Path


def path() -> Path:
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "fab" / "hosts.json"


def _read() -> dict:
    try:
        data = json.loads(path().read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def load(url: str) -> str | None:
    entry = _read().get(url.rstrip("/"))
    return entry.get("api_key") if isinstance(entry, dict) else None


def save(url: str, api_key: str) -> Path:
    """Remember ``api_key`` for ``url``; the file is created 0600 and replaced whole."""
    data = _read()
    data[url.rstrip("/")] = {"api_key": api_key}
    target = path()
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.{os.getpid()}.partial")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(json.dumps(data, indent=2, sort_keys=True) + "\n")
    os.chmod(tmp, 0o600)
    os.replace(tmp, target)
    return target
