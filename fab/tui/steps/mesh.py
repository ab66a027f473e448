"""Step 3: printer, material and size; whether it fits, layers spanned, triangles, a shaded preview;
STL/3MF on request."""

from __future__ import annotations

from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.widgets import Label, Select

from fab.tui.image import ImageView
from fab.tui.params import ParamPanel, ParamSpec
from fab.tui.steps.base import Step, guarded
from fab.tui.wiring import need

# The size of the object: the keywords of fab.solid.make_solid, as the person reads them.
MESH_PARAMS = [
    ParamSpec("width_mm", 100.0, "width", "mm", "width of the relief (height from the aspect ratio)", 5, 2000),
    ParamSpec("fit", False, "fit bed", "", "as large as the bed allows (ignores width)"),
    ParamSpec("relief_mm", 3.0, "relief", "mm", "height from the lowest to the highest point", 0.1, 200),
    ParamSpec("base_mm", 2.0, "base", "mm", "flat plate under the relief", 0.2, 100),
    ParamSpec("frame_width_mm", 0.0, "frame w", "mm", "raised border width (0: none)", 0, 100),
    ParamSpec("frame_height_mm", 0.0, "frame h", "mm", "border height above the base", 0, 200),
    ParamSpec("hole_diameter_mm", 0.0, "hole", "mm", "hanging hole near the top edge (0: none)", 0, 50),
]


class MeshStep(Step):
    HOME = "#ms-panel Input"
    DEFAULT_CSS = """
    MeshStep #ms-left { width: 1fr; min-width: 38; }
    MeshStep .ms-row { height: 1; }
    MeshStep .ms-row Label { width: 9; }
    MeshStep .ms-row Select { width: 1fr; height: 1; }
    MeshStep #ms-info { height: auto; padding: 1 0 0 0; }
    MeshStep #ms-preview { width: 1fr; border: round $surface-lighten-2; }
    """

    BINDINGS = [Binding("w", "write", "Write STL+3MF")]

    def body(self) -> ComposeResult:
        import profiles

        app = self.app
        with Horizontal(classes="step-body"):
            with Vertical(id="ms-left"):
                with Horizontal(classes="ms-row"):
                    yield Label("printer")
                    yield Select([(n, n) for n in profiles.printer_names()], compact=True, value=app.printer_name,
                                 allow_blank=False, id="ms-printer")
                with Horizontal(classes="ms-row"):
                    yield Label("material")
                    yield Select([(n, n) for n in profiles.material_names()], compact=True, value=app.material_name,
                                 allow_blank=False, id="ms-material")
                remembered = app.settings.get("mesh", {})
                specs = [ParamSpec(**{**s.__dict__, "value": type(s.value)(remembered.get(s.name, s.value))})
                         for s in MESH_PARAMS]
                yield ParamPanel(specs, id="ms-panel")
                yield Label("", id="ms-info")
            preview = ImageView(placeholder="shaded preview", id="ms-preview")
            preview.border_title = "preview"
            yield preview

    def mesh_values(self) -> dict:
        return dict(self.query_one("#ms-panel", ParamPanel).values)

    def entered(self) -> None:
        if self.app.maps is not None and self.app.solid_for is not self.app.maps:
            self._build()

    @guarded
    def on_select_changed(self, event: Select.Changed) -> None:
        if event.select.id == "ms-printer":
            self.app.set_printer(event.value)
        elif event.select.id == "ms-material":
            self.app.set_material(event.value)
        else:
            return
        self._build()

    @guarded
    def on_param_panel_changed(self, event: ParamPanel.Changed) -> None:
        self.app.settings["mesh"] = self.mesh_values()
        self.app.remember()
        self._build()

    @guarded
    def _build(self) -> None:
        maps = self.app.maps
        if maps is None:
            self.show_error("no relief yet: go back to Relief (F2) and move on with Ctrl+N")
            return
        make_solid = need("fab.solid", "make_solid", "mesh (issue 4)")
        build_mesh = need("fab.mesh", "build_mesh", "mesh (issue 4)")
        render = need("fab.mesh", "render_preview", "mesh (issue 4)")
        printer = self.app.printer
        values = self.mesh_values()
        fit = values.pop("fit")

        def work(progress):
            solid = make_solid(maps.final, printer, width_mm=None if fit else values["width_mm"], fit=fit,
                               **{k: v for k, v in values.items() if k != "width_mm"})
            mesh = build_mesh(solid, progress=progress)
            return solid, mesh, render(mesh)

        def done(result):
            solid, mesh, picture = result
            self.app.set_solid(maps, solid, mesh)
            self.query_one("#ms-preview", ImageView).set_image(picture)
            self.query_one("#ms-info", Label).update(self.app.solid_summary())

        self.run_job("building the mesh", work, done)

    @guarded
    def action_write(self) -> None:
        if self.app.mesh is None:
            self.show_error("no mesh yet")
            return
        export = need("fab.mesh", "export_mesh", "mesh (issue 4)")
        mesh, out = self.app.mesh, self.app.out_dir / "mesh"

        def work(progress):
            return [export(mesh, out / f"relief.{fmt}") for fmt in ("stl", "3mf")]

        def done(paths):
            self.app.wrote(paths)
            self.show_info("wrote " + ", ".join(str(p) for p in paths))

        self.run_job("writing STL and 3MF", work, done)

    def leave(self, go_on) -> None:
        if self.app.solid is None:
            self.show_error("no solid yet: wait for the mesh or fix the size")
            return
        go_on()
