"""What the Print step shows about a running job, worked out without I/O so that tests can drive it
with their own clock: the time left (from the file's own estimates, corrected by how fast the print
really goes, heating and pauses left out), elapsed time, filament used, and the temperature chart.
"""

from __future__ import annotations

import datetime
from collections import deque
from dataclasses import dataclass

import numpy as np
from rich.text import Text

from printer import gcode

HEATING_WAITS = ("M109", "M190", "M116")  # the printer answers these once it is hot
TRUST_ESTIMATE_S = 20.0  # estimated seconds printed before the speed of the print corrects the estimate


def format_hm(seconds: float) -> str:
    """``1:05 h`` for long jobs, ``12:05 min`` for short ones."""
    seconds = max(int(round(seconds)), 0)
    if seconds >= 3600:
        return f"{seconds // 3600}:{seconds % 3600 // 60:02d} h"
    return f"{seconds // 60}:{seconds % 60:02d} min"


def filament_per_line_mm(job: gcode.Job) -> np.ndarray:
    """Filament pushed (retractions and their recovery cancel out) up to and including each line."""
    out = np.zeros(len(job.lines))
    e = pushed = high = 0.0
    absolute = True
    for i, line in enumerate(job.lines):
        c = gcode.code(line.command)
        if c in ("G0", "G1", "G2", "G3"):
            w = gcode.words(line.command)
            if "E" in w:
                e = w["E"] if absolute else e + w["E"]
                if e > high:  # beyond what was pushed before: new filament
                    pushed += e - high
                    high = e
        elif c in ("M82", "G90"):
            absolute = True
        elif c in ("M83", "G91"):
            absolute = False
        elif c == "G92":
            w = gcode.words(line.command)
            if "E" in w or not any(a in w for a in "XYZ"):
                e = high = w.get("E", 0.0)
        out[i] = pushed
    return out


class JobClock:
    """Time and material of a job streamed from line ``start_line`` (0 for a new print, a layer's
    first line after resume-from-layer).

    ``acked(index, now_s)`` for every progress; ``paused(now_s)`` / ``resumed(now_s)``. The wall time
    between the acknowledgement before a heating wait (M109/M190) and that of the wait itself is
    heating; it is left out of the speed, as is the time paused. The estimate left is the file's
    (``;TIME_ELAPSED:``) from the line acknowledged to the end, times the print's measured pace."""

    def __init__(self, job: gcode.Job, start_line: int = 0, now_s: float = 0.0):
        self.job = job
        self.start_line = start_line
        self.started_s = now_s
        self.filament = filament_per_line_mm(job)
        self.estimate = np.array([np.nan if line.elapsed_s is None else line.elapsed_s for line in job.lines])
        known = np.flatnonzero(~np.isnan(self.estimate))
        if len(known):  # before the file's first ;TIME_ELAPSED: nothing of the estimate has passed
            self.estimate[: known[0]] = 0.0
        waits = [i for i, line in enumerate(job.lines) if gcode.code(line.command) in HEATING_WAITS]
        self._waits = np.asarray(waits, int)
        self.index = start_line - 1  # the last line acknowledged
        self.first_ack_s: float | None = None
        self.last_ack_s: float | None = None
        self.excluded_s = 0.0  # heating and pauses
        self.paused_since: float | None = None

    def acked(self, index: int, now_s: float) -> None:
        if index <= self.index:
            return
        if self.first_ack_s is None:
            self.first_ack_s = now_s
        elif self.paused_since is None:
            w = self._waits
            heated = len(w) and np.any((w > self.index) & (w <= index))
            if heated:
                self.excluded_s += now_s - self.last_ack_s
        self.index, self.last_ack_s = index, now_s

    def paused(self, now_s: float) -> None:
        if self.paused_since is None:
            self.paused_since = now_s

    def resumed(self, now_s: float) -> None:
        if self.paused_since is not None:
            self.excluded_s += now_s - self.paused_since
            self.paused_since = None

    def elapsed_s(self, now_s: float) -> float:
        return max(now_s - self.started_s, 0.0)

    def active_s(self, now_s: float) -> float:
        """Printing time since the first acknowledgement: heating and pauses left out."""
        if self.first_ack_s is None:
            return 0.0
        paused = now_s - self.paused_since if self.paused_since is not None else 0.0
        return max(now_s - self.first_ack_s - self.excluded_s - paused, 0.0)

    def _estimate_at(self, index: int) -> float | None:
        if not len(self.estimate):
            return None
        value = self.estimate[min(max(index, 0), len(self.estimate) - 1)]
        return None if np.isnan(value) else float(value)

    def pace(self, now_s: float) -> float:
        """Real seconds per estimated second, 1 until enough has been printed to tell."""
        start, here = self._estimate_at(self.start_line), self._estimate_at(self.index)
        if start is None or here is None or here - start < TRUST_ESTIMATE_S:
            return 1.0
        return self.active_s(now_s) / (here - start)

    def eta_s(self, now_s: float) -> float | None:
        """Seconds left, or None while nothing tells."""
        total = self.job.total_s
        here = self._estimate_at(self.index) if self.index >= 0 else self._estimate_at(self.start_line)
        if total and here is not None:
            return max(total - here, 0.0) * self.pace(now_s)
        # no estimates in the file: by bytes, at the pace so far
        lines = self.job.lines
        if not lines or self.index < self.start_line or self.first_ack_s is None:
            return None
        size = max(self.job.size_bytes, 1)
        start = lines[self.start_line].offset_bytes / size
        done = (lines[self.index].offset_bytes + len(lines[self.index].command) + 1) / size
        if done - start < 0.005:
            return None
        return self.active_s(now_s) * (1 - done) / (done - start)

    def filament_mm(self) -> float:
        if self.index < 0 or not len(self.filament):
            return 0.0
        base = self.filament[self.start_line - 1] if self.start_line > 0 else 0.0
        return float(self.filament[min(self.index, len(self.filament) - 1)] - base)

    def summary(self, now_s: float, wall_now: datetime.datetime | None = None) -> str:
        """``ETA 1:05 h (done ~14:32) · elapsed 0:12 min · filament 1.23 m``."""
        parts = []
        eta = self.eta_s(now_s)
        if eta is not None:
            wall_now = wall_now or datetime.datetime.now()
            finish = wall_now + datetime.timedelta(seconds=eta)
            parts.append(f"ETA {format_hm(eta)} (done ~{finish:%H:%M})")
        parts.append(f"elapsed {format_hm(self.elapsed_s(now_s))}")
        parts.append(f"filament {self.filament_mm() / 1000:.2f} m")
        return " · ".join(parts)


# -- the temperature chart -----------------------------------------------------------------------------

ROOM_C = 20.0
HISTORY_S = 30 * 60.0
LEVELS = "▁▂▃▄▅▆▇█"


@dataclass
class TemperatureHistory:
    """Readings with their targets over the last ``span_s`` (about 30 minutes)."""

    span_s: float = HISTORY_S

    def __post_init__(self):
        self.samples: deque = deque()  # (t_s, reading_c, target_c)

    def add(self, t_s: float, reading_c: float, target_c: float | None) -> None:
        self.samples.append((t_s, float(reading_c), float(target_c or 0.0)))
        while self.samples and self.samples[0][0] < t_s - self.span_s:
            self.samples.popleft()

    def columns(self, width: int, now_s: float) -> list:
        """Per column (oldest left, now at the right edge): (reading, target) of the newest sample
        in its stretch of time, or None where there is none; each column ``span_s / width`` long."""
        out: list = [None] * width
        if width <= 0:
            return out
        dt = self.span_s / width
        for t_s, reading, target in self.samples:
            c = int((t_s - (now_s - self.span_s)) // dt)
            if 0 <= c < width:
                out[c] = (reading, target)
            elif c == width:  # exactly now
                out[width - 1] = (reading, target)
        return out


def chart_lines(history: TemperatureHistory, width: int, height: int, now_s: float, *, low_c: float = ROOM_C,
                high_c: float = 260.0, colour: str = "red") -> list[Text]:
    """The chart as ``height`` rows of text (a scale column at the left, a time axis below): each
    reading a mark at its level on a fixed scale from ``low_c`` to ``high_c`` (a steady temperature
    is a flat line, a 1 °C change one step at most), the target a dashed line."""
    label_w = 4
    plot_w = max(width - label_w, 1)
    rows = max(height - 1, 1)
    steps = rows * len(LEVELS)
    grid = [[" "] * plot_w for _ in range(rows)]
    kinds = [[None] * plot_w for _ in range(rows)]

    def level(value: float) -> int:
        return int(np.clip((value - low_c) / max(high_c - low_c, 1e-6) * steps, 0, steps - 1))

    for c, sample in enumerate(history.columns(plot_w, now_s)):
        if sample is None:
            continue
        reading, target = sample
        if target > 0:
            t = level(target)
            r = rows - 1 - t // len(LEVELS)
            grid[r][c], kinds[r][c] = "╌", "target"
        v = level(reading)
        r = rows - 1 - v // len(LEVELS)
        grid[r][c], kinds[r][c] = LEVELS[v % len(LEVELS)], "reading"
    out = []
    for r in range(rows):
        line = Text()
        label = f"{high_c:3.0f}┤" if r == 0 else (f"{low_c:3.0f}┤" if r == rows - 1 else "   │")
        line.append(label[:label_w].rjust(label_w), style="dim")
        for c in range(plot_w):
            style = colour if kinds[r][c] == "reading" else ("dim" if kinds[r][c] == "target" else "")
            line.append(grid[r][c], style=style)
        out.append(line)
    minutes = history.span_s / 60
    left, right = f"-{minutes:.0f} min", "now"
    axis = " " * label_w + left + " " * max(plot_w - len(left) - len(right), 1) + right
    out.append(Text(axis[:width], style="dim"))
    return out
