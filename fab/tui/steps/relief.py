"""Step 2: the paper's parameters beside previews of D_orig, D_base, D_detail and D_final.

A change re-renders the previews at preview resolution (a few hundred pixels across) in a worker that
a newer change replaces; the full-resolution maps are computed, and written, when the person moves on.
The focal depth is set by clicking D_orig or by moving the cursor there and pressing Enter.
"""

from __future__ import annotations

import dataclasses
import time

import cv2
import numpy as np
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Grid, Horizontal, Vertical
from textual.widgets import Label

from fab.tui.image import ImageView
from fab.tui.params import ParamPanel, ParamSpec
from fab.tui.steps.base import Step, guarded

MAPS = (("orig", "D_orig"), ("base", "D_base"), ("detail", "D_detail"), ("final", "D_final"))
PREVIEW_MAX_PX = 192  # longest side of the preview maps: well inside the 200 ms budget on a small board


# The paper's symbols for the parameters that have one.
SYMBOLS = {"alpha": "α", "beta": "β", "gamma": "γ", "clip": "θ", "spread_k": "k", "dof_mu_px": "μ",
           "edge_sigma_px": "σ", "edge_tau": "τ", "bins": "B", "d_max": "D'max"}


def param_specs(params) -> list[ParamSpec]:
    """One row per field of the pipeline's parameter dataclass, with its own meaning and unit."""
    described = params.describe() if hasattr(params, "describe") else {}
    specs = []
    for f in dataclasses.fields(params):
        value = getattr(params, f.name)
        optional = value is None or "Optional" in str(f.type) or "None" in str(f.type)
        type_ = None
        if value is None:
            type_ = int if "int" in str(f.type) else float
        elif not isinstance(value, (int, float, bool, str)):
            continue
        info = described.get(f.name, "")
        if isinstance(info, str):
            info = {"meaning": info}
        elif isinstance(info, (tuple, list)):
            info = dict(zip(("meaning", "unit"), info))
        elif not isinstance(info, dict):
            info = {k: getattr(info, k) for k in ("meaning", "unit", "label", "low", "high") if hasattr(info, k)}
        specs.append(ParamSpec(
            name=f.name,
            value=value,
            label=info.get("label") or " ".join(filter(None, (SYMBOLS.get(f.name), f.name))),
            unit=info.get("unit", "") or "",
            meaning=info.get("meaning", "") or info.get("help", "") or "",
            low=info.get("low", info.get("min")),
            high=info.get("high", info.get("max")),
            optional=optional,
            type_=type_,
        ))
    return specs


def shrink(depth, max_px: int):
    """The inputs at preview resolution (area-averaged photo and depth, nearest-neighbour mask)."""
    rows, cols = depth.depth.shape
    factor = min(1.0, max_px / max(rows, cols))
    if factor >= 1.0:
        return depth.image_gray, depth.depth, depth.valid_mask, 1.0
    size = (max(1, round(cols * factor)), max(1, round(rows * factor)))
    image = cv2.resize(depth.image_gray, size, interpolation=cv2.INTER_AREA)
    d = cv2.resize(depth.depth, size, interpolation=cv2.INTER_AREA)
    mask = cv2.resize(depth.valid_mask.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST).astype(bool)
    return image, d, mask, factor


class ReliefStep(Step):
    HOME = "#rf-orig"
    DEFAULT_CSS = """
    ReliefStep #rf-left { width: 1fr; min-width: 44; }
    ReliefStep #rf-maps { width: 1fr; grid-size: 2 2; grid-gutter: 0; }
    ReliefStep ImageView { border: round $surface-lighten-2; }
    ReliefStep ImageView:focus { border: round $accent; }
    ReliefStep #rf-params { height: 1fr; }
    ReliefStep #rf-help { height: auto; color: $text-muted; }
    ReliefStep #rf-timing { height: 1; color: $text-muted; }
    """

    BINDINGS = [Binding("e", "edit", "Edit"), Binding("f", "focus_picker", "Pick focus")]

    def body(self) -> ComposeResult:
        with Horizontal(classes="step-body"):
            with Vertical(id="rf-left"):
                yield Vertical(id="rf-params")
                yield Label("focus: click D_orig, or f, arrows, Enter", id="rf-help")
                yield Label("", id="rf-timing")
            with Grid(id="rf-maps"):
                for key, title in MAPS:
                    view = ImageView(placeholder=title, pickable=(key == "orig"), id=f"rf-{key}")
                    view.border_title = title
                    yield view

    # -- parameters -----------------------------------------------------------------------------
    def entered(self) -> None:
        if self.app.depth is not None and self.app.preview_depth is not self.app.depth:
            self._preview()

    async def reset_params(self, params) -> None:
        """Show a fresh panel for ``params`` (new input, or remembered values)."""
        holder = self.query_one("#rf-params")
        await holder.remove_children()
        await holder.mount(ParamPanel(param_specs(params), fill=True, check=self._check, id="rf-panel"))

    def _check(self, name: str, value) -> None:
        """The pipeline's own checks (e.g. bins from 2 to 4096, alpha not negative) flag the field."""
        if self.app.params is not None:
            dataclasses.replace(self.app.params, **{name: value})

    @guarded
    def on_param_panel_changed(self, event: ParamPanel.Changed) -> None:
        if event.panel.id != "rf-panel":
            return
        self.app.params = dataclasses.replace(self.app.params, **{event.name: event.value})  # checked
        self.app.remember()
        self._preview(changed_s=time.perf_counter())

    @guarded
    def on_image_view_picked(self, event: ImageView.Picked) -> None:
        """A point of the D_orig preview: its depth becomes the focal depth."""
        if event.view.id != "rf-orig" or self.app.depth is None:
            return
        from fab.relief.pipeline import focal_depth_at
        depth01 = self.full_depth01()
        rows, cols = depth01.shape
        shown_cols, shown_rows = event.view.image_size
        x_px = min(cols - 1, int((event.x_px + 0.5) * cols / shown_cols))
        y_px = min(rows - 1, int((event.y_px + 0.5) * rows / shown_rows))
        value = focal_depth_at(depth01, x_px, y_px)
        self.query_one("#rf-panel", ParamPanel).set_value("focal_depth", value, notify=True)
        self.show_info(f"focus at ({x_px}, {y_px}) px of the photo: focal depth {value:.3f}")

    def full_depth01(self):
        """D_orig at full resolution (0 = farthest, 1 = nearest), once per input."""
        depth = self.app.depth
        if getattr(self, "_depth01_for", None) is not depth:
            from fab.relief.pipeline import normalize_depth
            self._depth01 = normalize_depth(depth.depth, depth.valid_mask)
            self._depth01_for = depth
        return self._depth01

    def action_focus_picker(self) -> None:
        view = self.query_one("#rf-orig", ImageView)
        view.focus()
        if view.cursor is None:
            view.action_move(0, 0)

    def print_heights(self):
        """The print's vertical scale (the Mesh step's relief, the Slice step's layer), for β and γ
        given in mm or layers."""
        from fab.relief.heights import PrintHeights
        return PrintHeights(float(self.app.settings.get("mesh", {}).get("relief_mm", 3.0)), self.app.layer_mm())

    # -- previews and the full maps -------------------------------------------------------------
    latencies_s: list = []  # change → new previews on screen, for benchmarks/tui.py

    @guarded
    def _preview(self, changed_s: float | None = None) -> None:
        depth = self.app.depth
        if depth is None:
            return
        from fab.relief.pipeline import compute_relief as compute
        params = self.app.params
        image, d, mask, factor = shrink(depth, PREVIEW_MAX_PX)
        heights = self.print_heights()

        def work(progress):
            t0 = time.perf_counter()
            maps = compute(image, d, params, valid_mask=mask, progress=progress, heights=heights)
            return maps, time.perf_counter() - t0, d.shape

        def done(result):
            maps, seconds, shape = result
            self.app.preview_depth = depth
            self.show_maps(maps)
            shown_s = (time.perf_counter() - changed_s) if changed_s is not None else seconds
            if changed_s is not None:
                self.latencies_s = [*self.latencies_s, shown_s]
            self.query_one("#rf-timing", Label).update(
                f"preview {shape[1]}×{shape[0]} px in {shown_s * 1000:.0f} ms")

        self.run_job("preview", work, done, group="preview", quiet=True)

    def show_maps(self, maps) -> None:
        for key, _ in MAPS:
            self.query_one(f"#rf-{key}", ImageView).set_image(getattr(maps, key))

    def leave(self, go_on) -> None:
        depth = self.app.depth
        if depth is None:
            self.show_error("no depth yet: go back to Input (F1)")
            return
        from fab.relief.pipeline import compute_relief as compute
        from fab.relief.io import write_relief_outputs as write
        params = self.app.params
        out_dir = self.app.out_dir / "relief"
        heights = self.print_heights()

        def work(progress):
            maps = compute(depth.image_gray, depth.depth, params, valid_mask=depth.valid_mask, progress=progress,
                           heights=heights)
            written = write(depth, maps, params, out_dir)
            return maps, written

        def done(result):
            maps, written = result
            self.app.maps = maps
            self.app.wrote(written)
            self.show_info(f"full-resolution maps written to {out_dir}")
            go_on()

        self.run_job("relief at full resolution", work, done)
