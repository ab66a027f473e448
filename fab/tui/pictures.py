"""How pictures reach the terminal: real pixels through an image protocol where the terminal has one
(Kitty's graphics protocol or Sixel, both through textual-image, which asks the terminal), else
half-block cells (two pixels a cell), which every colour terminal shows.

``detect()`` must run before the app starts: the terminal is asked on stdin, which Textual takes
over once it runs. ``FAB_PICTURES=cells`` keeps half-blocks whatever the terminal can do.
"""

from __future__ import annotations

import logging
import os
import sys

log = logging.getLogger("fab.tui")
MODE: str | None = None  # "tgp", "sixel", or None for half-block cells


def detect() -> str | None:
    """The image protocol of this terminal (once per process), or None."""
    global MODE
    if getattr(detect, "_done", False):
        return MODE
    detect._done = True
    MODE = None
    if os.environ.get("FAB_PICTURES", "").lower() in ("cells", "halfblocks", "half-blocks"):
        return MODE
    if not (sys.__stdout__ and sys.__stdout__.isatty() and sys.__stdin__ and sys.__stdin__.isatty()):
        return MODE
    try:
        from textual_image import renderable
        from textual_image.renderable.sixel import Image as Sixel
        from textual_image.renderable.tgp import Image as TGP
        import textual_image.widget  # noqa: F401  (asks for the cell size while it still can)
    except Exception as err:  # not installed, or the terminal answered nonsense: cells it is
        log.info("pictures in half-block cells (%s)", err)
        return MODE
    MODE = {TGP: "tgp", Sixel: "sixel"}.get(renderable.Image)
    log.info("pictures: %s", MODE or "half-block cells")
    return MODE


def widget_class(mode: str):
    """The textual-image widget for ``mode``."""
    from textual_image.widget import SixelImage, TGPImage

    return {"tgp": TGPImage, "sixel": SixelImage}[mode]
