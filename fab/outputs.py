"""Outputs appear whole or not at all.

Every file is written under a hidden temporary name in its own folder and renamed into place only
when all of a command's outputs are complete, so a failure never leaves half a result.
"""

from __future__ import annotations

import os
from pathlib import Path


def partial_path(final: Path) -> Path:
    """A hidden sibling of ``final`` that keeps its suffix (OpenCV picks the encoder by suffix)."""
    final = Path(final)
    return final.with_name(f".{final.stem}.partial-{os.getpid()}{final.suffix}")


class OutputSet:
    """Collects a command's output files and publishes them together.

    >>> with OutputSet(out_dir) as out:
    ...     cv2.imwrite(str(out.path("D_final.png")), image)
    ...     out.path("params.toml").write_text(text)
    # both files appear only if the block finished without an exception
    """

    def __init__(self, directory):
        self.directory = Path(directory)
        self._pending: list[tuple[Path, Path]] = []

    def path(self, name: str) -> Path:
        final = self.directory / name
        tmp = partial_path(final)
        self._pending.append((tmp, final))
        return tmp

    def __enter__(self) -> "OutputSet":
        self.directory.mkdir(parents=True, exist_ok=True)
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None:
            missing = [final.name for tmp, final in self._pending if not tmp.exists()]
            if missing:
                self._discard()
                raise RuntimeError(f"outputs were never written: {', '.join(missing)}")
            for tmp, final in self._pending:
                os.replace(tmp, final)
        else:
            self._discard()
        return False

    def _discard(self) -> None:
        for tmp, _ in self._pending:
            tmp.unlink(missing_ok=True)

    @property
    def finals(self) -> list[Path]:
        return [final for _, final in self._pending]


def write_atomic(final, data: bytes | str) -> Path:
    """Write one file whole or not at all."""
    with OutputSet(Path(final).parent) as out:
        tmp = out.path(Path(final).name)
        if isinstance(data, str):
            tmp.write_text(data)
        else:
            tmp.write_bytes(data)
    return Path(final)
