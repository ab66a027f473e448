"""Depth maps: from files (files.py), phone depth photos (phone.py) and photo sequences (sequence.py)."""

from fab.depth.model import Depth

__all__ = ["Depth"]
