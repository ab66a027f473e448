"""Progress events shared by the CLI (a text bar) and the TUI (a widget).

A long step calls ``progress(stage, fraction)`` with ``fraction`` in [0, 1], or ``None`` when the
amount of work is unknown. Stages are short human words ("depth-weighted CLAHE", "slicing").
"""

from __future__ import annotations

import sys
import time
from typing import Callable, Optional

Progress = Callable[[str, Optional[float]], None]


def no_progress(stage: str, fraction: Optional[float] = None) -> None:
    """The default: say nothing."""


class TextProgress:
    """A one-line progress bar on a terminal, plain lines when the stream is not a terminal."""

    def __init__(self, stream=None, width: int = 30):
        self.stream = stream or sys.stderr
        self.width = width
        self._stage = None
        self._start_s = time.monotonic()
        self._tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._last_draw_s = 0.0

    def __call__(self, stage: str, fraction: Optional[float] = None) -> None:
        now_s = time.monotonic()
        if stage != self._stage:
            if self._stage is not None and self._tty:
                self.stream.write("\n")
            self._stage = stage
            self._start_s = now_s
            if not self._tty:
                self.stream.write(f"{stage} ...\n")
                self.stream.flush()
        if not self._tty:
            return
        if fraction is not None and fraction < 1.0 and now_s - self._last_draw_s < 0.05:
            return
        self._last_draw_s = now_s
        elapsed_s = now_s - self._start_s
        if fraction is None:
            bar = f"{stage} ... {elapsed_s:5.1f} s"
        else:
            fraction = min(max(fraction, 0.0), 1.0)
            filled = int(round(fraction * self.width))
            bar = f"{stage:<28} [{'#' * filled}{'.' * (self.width - filled)}] {fraction * 100:5.1f} % {elapsed_s:5.1f} s"
        self.stream.write("\r" + bar)
        self.stream.flush()

    def close(self) -> None:
        if self._stage is not None and self._tty:
            self.stream.write("\n")
            self.stream.flush()
        self._stage = None
