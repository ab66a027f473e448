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


class SliceStep(Step):
    HOME = "#sl-view"
    DEFAULT_CSS = """
    SliceStep #sl-left { width: 1fr; min-width: 38; }
    SliceStep #sl-info { height: auto; width: 1fr; padding: 1 0 0 0; }
    SliceStep #sl-layer { height: 1; }
    SliceStep #sl-right { width: 1fr; }
    SliceStep #sl-view { border: round $surface-lighten-2; }
    """

    BINDINGS = [Binding("e", "edit", "Edit"), 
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
        self.app.slice_result = None
        if self.app.solid is not None:
            self.debounce(0.4, self.action_slice)

    def entered(self) -> None:
        if self.app.solid is not None and self.app.slice_result is None:
            self.action_slice()

    @guarded
    def action_slice(self, then=None) -> None:
        if self.app.solid is None:
            self.show_error("no solid yet: go back to Mesh (F3)")
            return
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
            return

        def work(progress):
            result = slice_solid(solid, printer, material, settings=settings, progress=progress)
            progress("writing G-code", None)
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
        from slicer.preview import layer_image
        view = self.query_one("#sl-view", ImageView)
        picture = layer_image(self.app.slice_result, self.layer_index, max_px=max(160, 2 * view.content_size.width))
        view.set_image(picture[..., ::-1])  # BGR → RGB
        self.query_one("#sl-layer", Label).update(
            f"layer {self.layer_index + 1}/{self.app.layer_count()}  ([ ] or PgUp/PgDn)")

    def leave(self, go_on) -> None:
        if self.flush_debounce() or self.busy() or self.app.slice_result is None:
            self.action_slice(then=go_on)
            return
        go_on()
