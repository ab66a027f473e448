"""The demo: each stage of the way, on the embedded sample, in order.

Each stage is a function of the previous stage's result that returns the files it wrote; later
issues append stages (mesh, slice, simulated print).
"""

from __future__ import annotations

from pathlib import Path

from fab.progress import Progress, no_progress


def run_demo(out_dir: Path, progress: Progress = no_progress) -> list[Path]:
    raise NotImplementedError("the relief stage is not built yet")
