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
    # both files appear only if the block finished without an exception (Ctrl-C and SIGTERM
    # included); the folder is made when the first file is about to be written, and a folder it
    # made is removed again if nothing was published in it
    """

    def __init__(self, directory):
        self.directory = Path(directory)
        self._pending: list[tuple[Path, Path]] = []
        self._made: list[Path] = []  # folders this set created, deepest last

    def path(self, name: str) -> Path:
        final = self.directory / name
        self._make_folder(final.parent)
        tmp = partial_path(final)
        self._pending.append((tmp, final))
        return tmp

    def _make_folder(self, folder: Path) -> None:
        # noted before they exist: a signal between the two would otherwise leave them behind
        self._made.extend(reversed([p for p in [folder, *folder.parents] if not p.exists()]))
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            from fab.errors import FabError

            raise FabError(folder, f"cannot create the output folder ({err.strerror})") from None

    def __enter__(self) -> "OutputSet":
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
        for folder in reversed(self._made):
            try:
                folder.rmdir()  # only if empty: never what someone else put there
            except OSError:
                pass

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
