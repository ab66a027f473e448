"""The interrupted print kept on disk, so that `fab print FILE --resume` can go on where it stopped.

One JSON file in the user's state directory (``$XDG_STATE_HOME/fab/print-job.json``, by default
``~/.local/state/fab/print-job.json``), written when a print stops at a point it can be resumed
from (the printer reset, went away, stopped itself or stopped answering) and removed when that file
is printed to the end. It names the G-code file by its absolute path and its SHA-256, so that a
resume never continues a different or changed file.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Optional

from fab.errors import FabError
from fab.outputs import write_atomic


@dataclass(frozen=True)
class Interrupted:
    file: str  # absolute path of the G-code file
    sha256: str
    profile: str
    resume_line: int  # index of the job command to go on from (0-based, as PrintJob.resume_from)
    resume_layer: int  # the file's own layer number there (;LAYER:, 0-based); people read it +1
    state: str  # how the print ended: reset, disconnected, halted, failed
    reason: str
    lines_acked: int  # job commands the printer had acknowledged
    lines_total: int
    # kept by the TUI's job server while it prints (state "printing"): where to find it
    port: str = ""
    socket: str = ""
    pid: int = 0


def state_path() -> Path:
    from fab.tui.config import state_dir

    return state_dir() / "print-job.json"


def file_sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def of_job(job, file, profile: str, *, sha256: str, line: int, layer: int, **where) -> Interrupted:
    """What to keep of ``job`` (a PrintJob, or one served) to resume ``file`` at ``line``/``layer``."""
    return Interrupted(file=str(Path(file).resolve()), sha256=sha256, profile=profile, resume_line=line,
                       resume_layer=layer, state=job.state, reason=job.reason, lines_acked=job.acked_index + 1,
                       lines_total=job.total, **where)


def save(kept: Interrupted) -> Path:
    path = state_path()
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_atomic(path, json.dumps(asdict(kept), indent=2) + "\n")


def load() -> Optional[Interrupted]:
    """The kept print, or None if there is none (a FabError if the file is there but unreadable)."""
    path = state_path()
    try:
        data = json.loads(path.read_text())
        return Interrupted(**data)
    except FileNotFoundError:
        return None
    except (OSError, ValueError, TypeError) as err:
        raise FabError(path, f"the kept print job cannot be read ({err}); delete it and use --resume-layer N") from None


def clear(file) -> None:
    """Forget the kept print if it is of ``file`` (it has been printed to the end)."""
    try:
        kept = load()
    except FabError:
        kept = None
    if kept is not None and kept.file == str(Path(file).resolve()):
        state_path().unlink(missing_ok=True)
