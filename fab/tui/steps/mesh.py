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
    HOME = "#ms-preview"
    DEFAULT_CSS = """
    MeshStep #ms-left { width: 1fr; min-width: 38; }
    MeshStep .ms-row { height: 1; }
    MeshStep .ms-row Label { width: 9; }
    MeshStep .ms-row Select { width: 1fr; height: 1; }
    MeshStep #ms-info { height: auto; width: 1fr; padding: 1 0 0 0; }
    MeshStep #ms-preview { width: 1fr; border: round $surface-lighten-2; }
    """

    BINDINGS = [Binding("e", "edit", "Edit"), Binding("w", "write", "Write STL+3MF")]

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
        if event.select.id == "ms-printer" and event.value != self.app.printer_name:
            self.app.set_printer(event.value)
        elif event.select.id == "ms-material" and event.value != self.app.material_name:
            self.app.set_material(event.value)
        else:
            return
        if self.app.maps is not None:
            self._build()

    @guarded
    def on_param_panel_changed(self, event: ParamPanel.Changed) -> None:
        self.app.settings["mesh"] = self.mesh_values()
        self.app.remember()
        self.debounce(0.3, self._build)

    @guarded
    def _build(self, then=None) -> None:
        maps = self.app.maps
        if maps is None:
            self.show_error("no relief yet: go back to Relief (F2) and move on with Ctrl+N")
            return
        from fab.solid import make_solid
        from fab.mesh import relief_mesh
        from fab.mesh import default_max_error_mm as max_error_mm
        from fab.mesh_preview import render_preview as render
        printer = self.app.printer
        values = self.mesh_values()
        fit = values.pop("fit")
        width_mm = values.pop("width_mm")
        preview_px = max(160, 2 * self.query_one("#ms-preview").content_size.width)

        def work(progress):
            # the printable relief, as fab mesh and fab slice make it: the screen shows what prints
            solid = make_solid(maps.final, printer, width_mm=None if fit else width_mm, fit=fit, progress=progress,
                               printer_aware=True, footprint=maps.footprint, **values)
            mesh = relief_mesh(solid, max_error_mm(printer), progress=progress)
            picture = render(mesh.vertices, mesh.triangles, width_px=preview_px, base_mm=solid.base_mm)
            return solid, mesh, picture[..., ::-1]  # BGR → RGB

        built_for = self._inputs()

        def done(result):
            solid, mesh, picture = result
            self._built_for = built_for
            self.app.set_solid(maps, solid, mesh)
            self.query_one("#ms-preview", ImageView).set_image(picture)
            self.query_one("#ms-info", Label).update(self.app.solid_summary())
            self.show_info("w writes STL and 3MF · Ctrl+N: on to slicing")
            if then:
                then()

        def failed(err):
            self.app.set_solid(maps, None, None)
            self.query_one("#ms-info", Label).update("")
            self.query_one("#ms-preview", ImageView).set_image(None)

        self.run_job("building the mesh", work, done, failed=failed)

    @guarded
    def action_write(self) -> None:
        if self.app.mesh is None:
            self.show_error("no mesh yet")
            return
        from fab.mesh import write_mesh
        from fab.outputs import OutputSet

        mesh, folder = self.app.mesh, self.app.out_dir / "mesh"

        def work(progress):
            progress("writing STL and 3MF", None)
            with OutputSet(folder) as out:
                for name in ("relief.stl", "relief.3mf"):
                    write_mesh(mesh, out, name)
            return out.finals

        def done(paths):
            self.app.wrote(paths)
            self.show_info("wrote " + ", ".join(str(p) for p in paths))

        self.run_job("writing STL and 3MF", work, done)

    def _inputs(self):
        return (self.app.maps, self.app.printer_name, tuple(sorted(self.mesh_values().items())))

    def leave(self, go_on) -> None:
        """Move on with the solid of the values on screen (building it first if a change is pending)."""
        self.flush_debounce()
        if self.app.solid is None or self.busy() or getattr(self, "_built_for", None) != self._inputs():
            self._build(then=go_on)
            return
        go_on()
