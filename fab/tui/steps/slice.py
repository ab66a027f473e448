"""Step 4: layer height, walls, infill, flavour; slicing with progress; a layer slider with that
layer's toolpaths; estimated time and filament."""

from __future__ import annotations

from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.widgets import Label

from fab.tui.image import ImageView
from fab.tui.params import ParamPanel, ParamSpec
from fab.tui.steps.base import Step, guarded


# The slicer's choices shown here, with the words a person at the printer reads; their defaults and
# checks are the slicer's own (slicer.SliceSettings).
SHOWN = {
    "layer_mm": ("layer", "mm", "layer height (the relief's steps)"),
    "walls": ("walls", "", "perimeters around every region"),
    "infill_percent": ("infill", "%", "density inside the base"),
    "variable_layers": ("variable", "", "thick layers in the flat base, thin in the relief"),
    "adhesion": ("adhesion", "", "skirt, brim or none", ("skirt", "brim", "none")),
}


def slice_specs(printer, remembered: dict) -> list[ParamSpec]:
    from slicer import SliceSettings as settings_cls
    defaults = settings_cls()
    layers = printer.layers
    specs = []
    for name, (label, unit, meaning, *choices) in SHOWN.items():
        value = getattr(defaults, name)
        low = high = None
        if name == "layer_mm":
            value, low, high = value or layers.default_mm, layers.min_mm, layers.max_mm
        elif name == "walls":
            low, high = 0, 20
        elif name == "infill_percent":
            low, high = 1, 100
        value = remembered.get(name, value)
        specs.append(ParamSpec(name, value, label, unit, meaning, low, high, tuple(choices[0]) if choices else ()))
    flavor = remembered.get("flavor", "usb")
    specs.append(ParamSpec("flavor", flavor, "flavour", "", "usb: streamed by fab · sd: a file for the card",
                           choices=("usb", "sd")))
    return specs


def layer_pictures(box_id: str, view_id: str, legend_id: str, placeholder: str) -> ComposeResult:
    """A layer's picture with its colour legend beside it (never over it)."""
    with Horizontal(id=box_id):
        view = ImageView(placeholder=placeholder, id=view_id)
        view.border_title = "layer"
        yield view
        yield Label("", id=legend_id)


class SliceStep(Step):
    HOME = "#sl-view"
    DEFAULT_CSS = """
    SliceStep #sl-left { width: 1fr; min-width: 38; }
    SliceStep #sl-info { height: auto; width: 1fr; padding: 1 0 0 0; }
    SliceStep #sl-layer { height: auto; width: 1fr; }
    SliceStep #sl-right { width: 1fr; }
    SliceStep #sl-pictures { height: 1fr; }
    SliceStep #sl-view { border: round $surface-lighten-2; }
    SliceStep #sl-legend { width: 15; height: auto; padding: 1 0 0 1; }
    """

    BINDINGS = [Binding("e", "edit", "Edit"),
        Binding("s", "slice", "Slice"),
        Binding("left_square_bracket,pageup", "layer(-1)", "Layer −"),
        Binding("right_square_bracket,pagedown", "layer(1)", "Layer +"),
        Binding("t", "toggle_travels", "Travels", show=False),
        Binding("home", "layer(-100000)", show=False),
        Binding("end", "layer(100000)", show=False),
    ]

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.layer_index = 0  # 0-based, as the G-code counts; shown + 1
        self.travels = False
        self.paths = None  # the sliced layers' toolpaths (fab.tui.toolpaths)
        self._waiters: list = []  # (then, failed) to call once the running slice ends

    def body(self) -> ComposeResult:
        with Horizontal(classes="step-body"):
            with Vertical(id="sl-left"):
                yield Vertical(id="sl-params")
                yield Label("", id="sl-info")
            with Vertical(id="sl-right"):
                yield from layer_pictures("sl-pictures", "sl-view", "sl-legend", "toolpaths")
                yield Label("", id="sl-layer")

    async def reset_params(self, printer) -> None:
        holder = self.query_one("#sl-params")
        await holder.remove_children()
        try:
            specs = slice_specs(printer, self.app.settings.get("slice", {}))
        except Exception as err:
            self.show_error(err)
            return
        await holder.mount(ParamPanel(specs, id="sl-panel"))

    def values(self) -> dict:
        panels = self.query("#sl-panel")
        return dict(panels.first().values) if panels else {}

    def on_param_panel_changed(self, event: ParamPanel.Changed) -> None:
        self.app.settings["slice"] = self.values()
        self.app.remember()
        self.app.slice_stale()
        self.show_summary()
        if self.app.solid is not None:
            self.debounce(0.4, self.action_slice)

    def entered(self) -> None:
        if self.app.solid is not None and self.app.slice_result is None and not self.busy():
            self.action_slice()
        self.show_summary()

    def pending(self) -> bool:
        """A slice for the values on screen is still to come (changed, waiting, or running)."""
        waiting = getattr(self, "_debounced", None) is not None
        return self.busy() or waiting or (self.app.solid is not None and self.app.slice_result is None)

    def when_sliced(self, then, failed=None) -> None:
        """``then()`` once the G-code of the values on screen is written (slicing now if need be);
        ``failed()`` if that slice fails or is cancelled."""
        self._waiters.append((then, failed))
        if not self.busy():
            self.action_slice()

    def show_summary(self) -> None:
        """What the G-code on disk holds, only if it was sliced from the values on screen."""
        if self.app.slice_result is not None and self.app.slice_stats is not None:
            text = self.app.slice_summary()
        elif self.busy():
            text = "slicing these values …"
        elif self.app.solid is None:
            text = ""
        else:
            text = "not sliced for these values: s slices"
        self.query_one("#sl-info", Label).update(text)

    def _end_waiters(self, ok: bool) -> None:
        waiters, self._waiters = self._waiters, []
        for then, failed in waiters:
            callback = then if ok else failed
            if callback is not None:
                callback()

    def action_cancel_job(self) -> None:
        super().action_cancel_job()
        self.show_summary()
        self._end_waiters(False)

    @guarded
    def action_slice(self, then=None) -> None:
        if then is not None:
            self._waiters.append((then, None))
        self.flush_debounce()
        if self.app.solid is None:
            self.show_error("no solid yet: go back to Mesh (F3)")
            self._end_waiters(False)
            return
        errors = self.field_errors()
        if errors:
            self.show_error(f"{errors[0]} — correct it to slice", source="fields")
            self._end_waiters(False)
            return
        self.clear_error("fields")
        from slicer import slice_solid
        from slicer import SliceSettings as settings_cls
        from slicer.gcode import write_gcode
        values = self.values()
        flavor = values.pop("flavor")
        solid, printer, material = self.app.solid, self.app.printer, self.app.material
        path = self.app.out_dir / f"relief-{flavor}.gcode"

        try:
            settings = settings_cls(**values)
        except (TypeError, ValueError) as err:
            self.show_error(f"slice settings: {err}")
            self._end_waiters(False)
            return

        def work(progress):
            from fab.tui.toolpaths import from_slice

            result = slice_solid(solid, printer, material, settings=settings, progress=progress)
            progress("writing G-code", None)
            stats = write_gcode(result, path, flavor)
            return result, stats, from_slice(result)

        def done(out):
            if isinstance(out, BaseException):  # the job failed: nothing waits on it any more
                self.show_summary()
                self._end_waiters(False)
                return
            result, stats, paths = out
            self.app.set_sliced(result, stats, path, flavor)
            self.paths = paths
            self.layer_index = min(self.layer_index, len(paths) - 1) if self.layer_index else 0
            self.show_summary()
            self.show_layer()
            self.show_info(f"G-code written to {path}")
            self._end_waiters(True)

        self.app.slice_stale()
        self.run_job("slicing", work, done, failed=done)
        self.show_summary()

    def action_layer(self, delta: int) -> None:
        if self.app.slice_result is None or not self.paths:
            return
        self.layer_index = min(max(self.layer_index + delta, 0), len(self.paths) - 1)
        self.show_layer()

    def action_toggle_travels(self) -> None:
        self.travels = not self.travels
        if self.paths:
            self.show_layer()

    def on_resize(self, event) -> None:
        if self.paths and self.app.slice_result is not None:
            self.call_after_refresh(self.show_layer)

    @guarded
    def show_layer(self) -> None:
        from fab.tui import toolpaths

        view = self.query_one("#sl-view", ImageView)
        layer = self.paths[self.layer_index]
        bounds = getattr(self, "_bounds_for", (None, None))
        if bounds[0] is not self.paths:
            bounds = (self.paths, toolpaths.bounds_mm(self.paths))
            self._bounds_for = bounds
        view.set_image(toolpaths.picture(self.paths, self.layer_index, view.picture_size(), bounds=bounds[1],
                                         travels=self.travels, width_mm=self._line_width_mm()))
        self.query_one("#sl-legend", Label).update(toolpaths.legend(layer, travels=self.travels))
        self.query_one("#sl-layer", Label).update(
            f"layer {self.layer_index + 1}/{len(self.paths)} · z {layer.z_mm:.2f} mm  "
            f"([ ] PgUp/PgDn · t travels {'on' if self.travels else 'off'})")

    def _line_width_mm(self) -> float:
        layers = self.app.slice_result.layers if self.app.slice_result is not None else ()
        return float(layers[0].width_mm) if len(layers) else 0.4

    def leave(self, go_on) -> None:
        if self.pending():
            self.when_sliced(go_on)
            return
        go_on()
