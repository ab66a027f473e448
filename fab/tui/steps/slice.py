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
from fab.tui.wiring import need


def slice_specs(printer, remembered: dict) -> list[ParamSpec]:
    layers = printer.layers
    specs = [
        ParamSpec("layer_mm", layers.default_mm, "layer", "mm", "layer height", layers.min_mm, layers.max_mm),
        ParamSpec("walls", 2, "walls", "", "perimeters around every region", 0, 20),
        ParamSpec("infill_percent", 20.0, "infill", "%", "inside the base and relief", 0, 100),
        ParamSpec("flavor", "usb", "flavour", "", "usb: streamed by fab; sd: a file for the card", choices=("usb", "sd")),
    ]
    return [ParamSpec(**{**s.__dict__, "value": type(s.value)(remembered.get(s.name, s.value))}) for s in specs]


class SliceStep(Step):
    HOME = "#sl-view"
    DEFAULT_CSS = """
    SliceStep #sl-left { width: 1fr; min-width: 38; }
    SliceStep #sl-info { height: auto; padding: 1 0 0 0; }
    SliceStep #sl-layer { height: 1; }
    SliceStep #sl-right { width: 1fr; }
    SliceStep #sl-view { border: round $surface-lighten-2; }
    """

    BINDINGS = [
        Binding("s", "slice", "Slice"),
        Binding("left_square_bracket,pageup", "layer(-1)", "Layer −"),
        Binding("right_square_bracket,pagedown", "layer(1)", "Layer +"),
        Binding("home", "layer(-100000)", show=False),
        Binding("end", "layer(100000)", show=False),
    ]

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.layer_index = 0

    def body(self) -> ComposeResult:
        with Horizontal(classes="step-body"):
            with Vertical(id="sl-left"):
                yield Vertical(id="sl-params")
                yield Label("", id="sl-info")
            with Vertical(id="sl-right"):
                view = ImageView(placeholder="toolpaths", id="sl-view")
                view.border_title = "layer"
                yield view
                yield Label("", id="sl-layer")

    async def reset_params(self, printer) -> None:
        holder = self.query_one("#sl-params")
        await holder.remove_children()
        await holder.mount(ParamPanel(slice_specs(printer, self.app.settings.get("slice", {})), id="sl-panel"))

    def values(self) -> dict:
        return dict(self.query_one("#sl-panel", ParamPanel).values)

    def on_param_panel_changed(self, event: ParamPanel.Changed) -> None:
        self.app.settings["slice"] = self.values()
        self.app.remember()
        self.app.slice_result = None

    def entered(self) -> None:
        if self.app.solid is not None and self.app.slice_result is None:
            self.action_slice()

    @guarded
    def action_slice(self, then=None) -> None:
        if self.app.solid is None:
            self.show_error("no solid yet: go back to Mesh (F3)")
            return
        slice_solid = need("slicer", "slice_solid", "slicer (issue 6)")
        settings_cls = need("slicer", "SliceSettings", "slicer (issue 6)")
        write_gcode = need("slicer.gcode", "write_gcode", "slicer (issue 6)")
        values = self.values()
        flavor = values.pop("flavor")
        solid, printer, material = self.app.solid, self.app.printer, self.app.material
        path = self.app.out_dir / f"relief-{flavor}.gcode"

        def work(progress):
            result = slice_solid(solid, printer, material, settings=settings_cls(**values), progress=progress)
            stats = write_gcode(result, path, flavor)
            return result, stats

        def done(out):
            result, stats = out
            self.app.set_sliced(result, stats, path, flavor)
            self.layer_index = 0
            self.query_one("#sl-info", Label).update(self.app.slice_summary())
            self.show_layer()
            self.show_info(f"G-code written to {path}")
            if then:
                then()

        self.run_job("slicing", work, done)

    def action_layer(self, delta: int) -> None:
        if self.app.slice_result is None:
            return
        count = self.app.layer_count()
        self.layer_index = min(max(self.layer_index + delta, 0), count - 1)
        self.show_layer()

    @guarded
    def show_layer(self) -> None:
        draw = need("slicer.preview", "render_layer", "slicer (issue 6)")
        result = self.app.slice_result
        self.query_one("#sl-view", ImageView).set_image(draw(result, self.layer_index))
        self.query_one("#sl-layer", Label).update(
            f"layer {self.layer_index + 1}/{self.app.layer_count()}  ([ ] or PgUp/PgDn)")

    def leave(self, go_on) -> None:
        if self.app.slice_result is None:
            self.action_slice(then=go_on)
            return
        go_on()
