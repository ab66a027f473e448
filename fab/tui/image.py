"""Pictures in the terminal: a numpy image drawn with half-block cells, with a cursor to pick a point,
or, where the terminal has an image protocol (``fab.tui.pictures``), in real pixels.

Each cell shows two image pixels: the upper one as the foreground of "▀", the lower one as the
background. The image is fitted to the widget keeping its aspect ratio. A click or the arrow keys
move a cursor; a click or Enter posts ``ImageView.Picked`` with the point in the original image's
pixel coordinates. A view to pick on stays in cells (the cursor and the click need the cell grid).
"""

from __future__ import annotations

import cv2
import numpy as np
from rich.color import Color
from rich.segment import Segment
from rich.style import Style
from textual import events
from textual.binding import Binding
from textual.geometry import Size
from textual.message import Message
from textual.reactive import reactive
from textual.strip import Strip
from textual.widget import Widget


def to_rgb(image: np.ndarray, colormap: int | None = None, mask: np.ndarray | None = None) -> np.ndarray:
    """Any (rows, cols) map or (rows, cols, 3) RGB image → uint8 RGB for display.

    A single-channel map is stretched from its minimum to its maximum (ignoring non-finite values and
    pixels outside ``mask``), optionally through an OpenCV colour map.
    """
    image = np.asarray(image)
    if image.ndim == 3 and image.dtype == np.uint8:
        return np.ascontiguousarray(image[..., :3])
    if image.ndim == 3:
        image = image[..., :3].astype(np.float32)
        return np.clip(image * (255.0 if image.max() <= 1.0 else 1.0), 0, 255).astype(np.uint8)
    values = image.astype(np.float32)
    good = np.isfinite(values) if mask is None else (np.isfinite(values) & mask)
    if good.any():
        low, high = float(values[good].min()), float(values[good].max())
    else:
        low, high = 0.0, 1.0
    scaled = (np.nan_to_num(values, nan=low, posinf=high, neginf=low) - low) / max(high - low, 1e-12)
    gray = np.clip(scaled * 255.0 + 0.5, 0, 255).astype(np.uint8)
    if colormap is None:
        rgb = np.repeat(gray[..., None], 3, axis=2)
    else:
        rgb = cv2.applyColorMap(gray, colormap)[..., ::-1]
    if mask is not None:
        rgb = rgb.copy()
        rgb[~mask] = (40, 0, 40)
    return np.ascontiguousarray(rgb)


class ImageView(Widget, can_focus=True):
    """An RGB image in half-block cells, with an optional cursor for picking a point."""

    DEFAULT_CSS = """
    ImageView { width: 1fr; height: 1fr; min-height: 4; min-width: 8; }
    ImageView:focus { border-title-style: bold reverse; }
    ImageView { align: center middle; }
    ImageView #iv-pixels { width: auto; height: auto; }
    """

    BINDINGS = [
        Binding("left", "move(-1, 0)", "←", show=False),
        Binding("right", "move(1, 0)", "→", show=False),
        Binding("up", "move(0, -1)", "↑", show=False),
        Binding("down", "move(0, 1)", "↓", show=False),
        Binding("shift+left", "move(-8, 0)", show=False),
        Binding("shift+right", "move(8, 0)", show=False),
        Binding("shift+up", "move(0, -4)", show=False),
        Binding("shift+down", "move(0, 4)", show=False),
        Binding("enter", "pick", "Pick point"),
    ]

    cursor: reactive[tuple[int, int] | None] = reactive(None)

    class Picked(Message):
        """A point of the image was chosen (original image pixels, x along columns)."""

        def __init__(self, view: "ImageView", x_px: int, y_px: int) -> None:
            super().__init__()
            self.view = view
            self.x_px = x_px
            self.y_px = y_px

        @property
        def control(self) -> "ImageView":
            return self.view

    def __init__(self, image: np.ndarray | None = None, *, pickable: bool = False, placeholder: str = "",
                 protocol: str | None | bool = True, **kwargs):
        """``protocol``: True for the terminal's own (``fab.tui.pictures.MODE``), a mode ("tgp",
        "sixel"), or None/False for half-block cells."""
        super().__init__(**kwargs)
        from fab.tui import pictures

        self.protocol = (pictures.MODE if protocol is True else protocol or None) if not pickable else None
        self.pickable = pickable
        self.placeholder = placeholder
        self._rgb: np.ndarray | None = None
        self._fitted: tuple[Size, np.ndarray, float, int] | None = None
        self._lines: dict[int, Strip] = {}
        if image is not None:
            self.set_image(image)

    def compose(self):
        if self.protocol:
            from fab.tui import pictures

            yield pictures.widget_class(self.protocol)(id="iv-pixels")

    # -- data -----------------------------------------------------------------------------------
    def set_image(self, image: np.ndarray | None, *, colormap: int | None = None, mask: np.ndarray | None = None) -> None:
        self._rgb = None if image is None else to_rgb(image, colormap, mask)
        if self._rgb is not None and self.cursor is not None:
            rows, cols = self._rgb.shape[:2]
            self.cursor = (min(self.cursor[0], cols - 1), min(self.cursor[1], rows - 1))
        self._invalidate()
        if self.protocol:
            self._show_pixels()

    def _show_pixels(self) -> None:
        """The picture, as pixels, to the protocol's widget (which fits it, keeping its aspect)."""
        if not self.is_mounted:
            self.call_after_refresh(self._show_pixels)
            return
        from PIL import Image

        self.query_one("#iv-pixels").image = None if self._rgb is None else Image.fromarray(self._rgb)

    def picture_size(self, oversample: int = 3, max_px: int = 960) -> tuple[int, int]:
        """(cols, rows) of pixels worth drawing for this widget as it is now: its cells' pixels
        (two a cell down) times ``oversample``, so that shrinking to fit smooths the lines."""
        size = self.content_size
        cols, rows = max(size.width, 8) * oversample, max(2 * size.height, 8) * oversample
        factor = min(1.0, max_px / max(cols, rows))
        return max(8, int(cols * factor)), max(8, int(rows * factor))

    @property
    def image_size(self) -> tuple[int, int] | None:
        """(cols, rows) of the image shown, or None."""
        return None if self._rgb is None else (self._rgb.shape[1], self._rgb.shape[0])

    def _invalidate(self) -> None:
        self._fitted = None
        self._lines.clear()
        self.refresh()

    def watch_cursor(self, old, new) -> None:
        self._lines.clear()
        self.refresh()

    def on_resize(self, event: events.Resize) -> None:
        self._invalidate()

    # -- geometry -------------------------------------------------------------------------------
    def _fit(self) -> tuple[np.ndarray, float, int] | None:
        """The image resized to the widget: (cells RGB pixels (2·rows, cols, 3), scale, x offset)."""
        if self._rgb is None:
            return None
        size = self.content_size
        if self._fitted is not None and self._fitted[0] == size:
            return self._fitted[1:]
        rows, cols = self._rgb.shape[:2]
        scale = min(size.width / cols, 2 * size.height / rows)
        if scale <= 0:
            return None
        out_cols = max(1, min(size.width, int(round(cols * scale))))
        out_rows = max(2, min(2 * size.height, int(round(rows * scale))))
        out_rows += out_rows % 2
        interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_NEAREST
        pixels = cv2.resize(self._rgb, (out_cols, out_rows), interpolation=interp)
        x0 = (size.width - out_cols) // 2
        self._fitted = (size, pixels, scale, x0)
        return self._fitted[1:]

    def cell_to_pixel(self, cx: int, cy: int) -> tuple[int, int] | None:
        """The original-image pixel under content cell (cx, cy), or None outside the image."""
        fitted = self._fit()
        if fitted is None:
            return None
        pixels, scale, x0 = fitted
        rows, cols = self._rgb.shape[:2]
        if not (0 <= cx - x0 < pixels.shape[1] and 0 <= 2 * cy < pixels.shape[0]):
            return None
        x = int((cx - x0 + 0.5) / scale)
        y = int((2 * cy + 1) / scale)
        return min(max(x, 0), cols - 1), min(max(y, 0), rows - 1)

    def pixel_to_cell(self, x: int, y: int) -> tuple[int, int] | None:
        fitted = self._fit()
        if fitted is None:
            return None
        pixels, scale, x0 = fitted
        cx = min(int(x * scale), pixels.shape[1] - 1) + x0
        cy = min(int(y * scale / 2), pixels.shape[0] // 2 - 1)
        return cx, cy

    # -- input ----------------------------------------------------------------------------------
    def check_action(self, action: str, parameters) -> bool | None:
        if action in ("pick", "move"):
            return self.pickable
        return True

    def on_click(self, event: events.Click) -> None:
        if not self.pickable:
            return
        offset = event.get_content_offset(self)
        if offset is None:
            return
        point = self.cell_to_pixel(offset.x, offset.y)
        if point is not None:
            self.cursor = point
            self.post_message(self.Picked(self, *point))

    def action_move(self, dx: int, dy: int) -> None:
        fitted = self._fit()
        if not self.pickable or fitted is None:
            return
        rows, cols = self._rgb.shape[:2]
        if self.cursor is None:
            self.cursor = (cols // 2, rows // 2)
            return
        _, scale, _ = fitted
        # one cell per key press: 1/scale pixels across, 2/scale down
        x = self.cursor[0] + (int(round(dx / scale)) or dx)
        y = self.cursor[1] + (int(round(2 * dy / scale)) or dy)
        self.cursor = (min(max(x, 0), cols - 1), min(max(y, 0), rows - 1))

    def action_pick(self) -> None:
        if self.pickable and self.cursor is not None:
            self.post_message(self.Picked(self, *self.cursor))

    # -- drawing --------------------------------------------------------------------------------
    def render_line(self, y: int) -> Strip:
        width = self.content_size.width
        if self.protocol:  # the pixels are the child's; here only the placeholder
            text = self.placeholder if self._rgb is None and y == self.content_size.height // 2 else ""
            return Strip([Segment(text.center(width)[:width], self.rich_style)], width)
        fitted = self._fit()
        if fitted is None:
            text = self.placeholder if y == self.content_size.height // 2 else ""
            return Strip([Segment(text.center(width)[:width], self.rich_style)], width)
        if y in self._lines:
            return self._lines[y]
        pixels, scale, x0 = fitted
        if 2 * y >= pixels.shape[0]:
            strip = Strip.blank(width, self.rich_style)
        else:
            top, bottom = pixels[2 * y], pixels[2 * y + 1]
            cursor_cell = self.pixel_to_cell(*self.cursor) if self.cursor is not None else None
            segments = [Segment(" " * x0, self.rich_style)] if x0 else []
            for cx in range(pixels.shape[1]):
                if cursor_cell == (cx + x0, y):
                    segments.append(Segment("╋", Style(color="red", bgcolor=_color(bottom[cx]), bold=True)))
                else:
                    segments.append(Segment("▀", Style(color=_color(top[cx]), bgcolor=_color(bottom[cx]))))
            strip = Strip(segments).extend_cell_length(width, self.rich_style)
        self._lines[y] = strip
        return strip


def _color(rgb) -> Color:
    return Color.from_rgb(int(rgb[0]), int(rgb[1]), int(rgb[2]))
