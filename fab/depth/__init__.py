"""Depth maps: from files (files.py), phone depth photos (phone.py) and photo sequences (sequence.py)."""

from fab.depth.model import Depth
from fab.progress import Progress, no_progress

__all__ = ["Depth", "load_inputs"]


def load_inputs(paths, progress: Progress = no_progress, max_side_px: int = 1600) -> Depth:
    """The depth of what the operator gave: one phone depth photo, or 2–30 photos, or a folder of them."""
    from fab.depth.phone import read_phone_depth
    from fab.depth.sequence import depth_from_photos, photos_in
    from fab.errors import FabError

    if not paths:
        raise FabError(None, "no photos given: name one phone depth photo, or 2–30 photos, or a folder")
    files = photos_in(paths)
    if len(files) == 1:
        return read_phone_depth(files[0], progress)
    return depth_from_photos(files, progress=progress, max_side_px=max_side_px)
