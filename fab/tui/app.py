"""The fab app: five steps in order, keyboard first, keys in the footer.

Holds what the steps hand to each other (depth → relief maps → solid and mesh → sliced G-code) and
what is remembered between runs; the steps themselves call the pipeline.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.containers import Vertical
from textual.screen import ModalScreen
from textual.widgets import Footer, Label, TabbedContent, TabPane

from fab.tui import config
from fab.tui.errors import describe, setup_logging
from fab.tui.steps.input import InputStep
from fab.tui.steps.mesh import MeshStep
from fab.tui.steps.print import PrintStep
from fab.tui.steps.relief import ReliefStep
from fab.tui.steps.slice import SliceStep

log = logging.getLogger("fab.tui")

STEPS = ("input", "relief", "mesh", "slice", "print")
TITLES = {"input": "Input", "relief": "Relief", "mesh": "Mesh", "slice": "Slice", "print": "Print"}


class StepTabs(TabbedContent):
    """The steps' tabs, switched by keys and clicks only. Textual also switches to the tab of
    whatever widget gets focus; a focus that arrives late (the step just left, typed F2 F1 fast)
    would switch back to it and swallow the key."""

    def _on_tab_pane_focused(self, event: TabPane.Focused) -> None:
        event.stop()
        event.prevent_default()


class StepFooter(Footer):
    """The footer, laid out again only when the keys it shows change. Textual's own rebuilds
    itself at every focus change; moving from one field to the next (Enter in a form) then cost
    the screen a new layout while the relief preview was being computed."""

    _shown: tuple | None = None

    def bindings_changed(self, screen) -> None:
        shown = tuple((b.key, b.description, b.action, enabled, tooltip)
                      for _, b, enabled, tooltip in screen.active_bindings.values() if b.show)
        if shown != self._shown or not self._bindings_ready:
            self._shown = shown if screen.app.app_focus else None  # unfocused, it does not rebuild
            super().bindings_changed(screen)


class QuitScreen(ModalScreen[str]):
    """Ctrl+Q during a print: ask first. b leaves it printing in its job server, y cancels it."""

    DEFAULT_CSS = """
    QuitScreen { align: center middle; }
    QuitScreen > Vertical { width: 60; max-width: 100%; height: auto; border: thick $warning; padding: 0 1;
                            background: $surface; }
    QuitScreen Label { width: 1fr; }
    """
    BINDINGS = [Binding("b", "answer('background')", "Keep printing, quit"),
                Binding("y", "answer('cancel')", "Cancel print and quit"),
                Binding("escape,n", "answer(None)", "Stay")]

    def __init__(self, progress: str, simulated: bool = False):
        super().__init__()
        self.progress = progress
        self.simulated = simulated

    def compose(self) -> ComposeResult:
        with Vertical():
            yield Label("A print is running" + (f" ({self.progress})" if self.progress else "") + ".")
            yield Label("b: quit and keep it printing in the background; fab shows it again when reopened"
                        + (" (the simulated printer, though, ends with fab)" if self.simulated else ""))
            yield Label("y: cancel the print (heaters off, head lifted clear) and quit")
            yield Label("Esc or n: stay in fab")
        yield Footer()

    def action_answer(self, answer: str | None) -> None:
        self.dismiss(answer)


class FabApp(App):
    TITLE = "fab"
    ENABLE_COMMAND_PALETTE = False
    CSS = """
    Screen { layout: vertical; }
    TabbedContent { height: 1fr; }
    TabbedContent > ContentSwitcher { height: 1fr; }
    TabPane { padding: 0; height: 1fr; }
    """

    BINDINGS = [
        Binding("ctrl+n", "next", "Next", priority=True),
        Binding("ctrl+b", "back", "Back", priority=True),
        *[Binding(f"f{i + 1}", f"goto('{name}')", TITLES[name], show=False, priority=True)
          for i, name in enumerate(STEPS)],
        Binding("ctrl+q", "quit", "Quit", priority=True),
    ]

    def __init__(self, *, start_dir: Path | None = None, out_dir: Path | None = None,
                 sim_time_scale: float = 1.0, sim_baud: int | None | str = "profile",
                 simulator_options: dict | None = None):
        super().__init__()
        self.log_path = setup_logging()
        from fab.tui import pictures

        pictures.detect()  # before the app runs: the terminal is asked on stdin
        self.start_dir = Path(start_dir or Path.cwd())
        self.out_dir = Path(out_dir or Path.cwd() / "fab-out" / "tui")
        # the simulated printer: faster than life for demos and tests, its link as slow as the profile's
        self.simulator_options = {"time_scale": sim_time_scale, "baud": sim_baud, **(simulator_options or {})}
        self.settings = config.load()
        self.written: list[Path] = []
        # what the steps hand on
        self.depth = None
        self.preview_depth = None
        self.params = None
        self.maps = None
        self.solid = None
        self.solid_for = None
        self.mesh = None
        self.slice_result = None
        self.slice_stats = None
        self.gcode_path: Path | None = None
        self.gcode_flavor: str | None = None
        self.printer_name = self.settings.get("printer", "ultimaker2")
        self.material_name = self.settings.get("material", "pla")
        self._load_profiles()

    def _load_profiles(self) -> None:
        import profiles

        if self.printer_name not in profiles.printer_names():
            self.printer_name = "ultimaker2"
        if self.material_name not in profiles.material_names():
            self.material_name = "pla"
        self.printer = profiles.load_printer(self.printer_name)
        self.material = profiles.load_material(self.material_name)

    def compose(self) -> ComposeResult:
        with StepTabs(initial="input", id="steps"):
            for i, name in enumerate(STEPS):
                cls = {"input": InputStep, "relief": ReliefStep, "mesh": MeshStep, "slice": SliceStep,
                       "print": PrintStep}[name]
                with TabPane(f"F{i + 1} {TITLES[name]}", id=name):
                    yield cls(**({"start_dir": self.start_dir} if name == "input" else {}), id=f"step-{name}")
        yield StepFooter(compact=True)

    async def on_mount(self) -> None:
        await self.query_one(SliceStep).reset_params(self.printer)
        self.step(self.current).focus_home()  # a key (or a test) may have moved on meanwhile

    # -- moving between steps -------------------------------------------------------------------
    @property
    def current(self) -> str:
        return self.query_one(TabbedContent).active

    def step(self, name: str):
        return self.query_one(f"#step-{name}")

    def action_goto(self, name: str) -> None:
        self.query_one(TabbedContent).active = name

    def on_tabbed_content_tab_activated(self, event: TabbedContent.TabActivated) -> None:
        name = event.pane.id
        if name != self.current:
            return  # a later key (F2 then F1, typed fast) has moved on already
        step = self.step(name)
        if self.focused is None or step not in self.focused.ancestors_with_self:
            step.focus_home()
        try:
            step.entered()
        except Exception as err:
            self.step(name).show_error(err)

    def action_next(self) -> None:
        name = self.current
        index = STEPS.index(name)
        if index + 1 >= len(STEPS):
            return
        errors = self.step(name).field_errors()
        if errors:  # an invalid field blocks the way on: what it shows is not what would be used
            self.step(name).show_error(f"{errors[0]} — correct it to go on")
            return
        try:
            self.step(name).leave(lambda: self.action_goto(STEPS[index + 1]))
        except Exception as err:
            self.step(name).show_error(err)

    def action_back(self) -> None:
        index = STEPS.index(self.current)
        if index:
            self.action_goto(STEPS[index - 1])

    # -- what the steps hand on -----------------------------------------------------------------
    def set_depth(self, depth) -> None:
        self.depth = depth
        self.preview_depth = None
        self.maps = self.solid = self.mesh = None
        self.slice_stale()
        self.run_worker(self._fresh_params(), exclusive=True, group="params")

    async def _fresh_params(self) -> None:
        from fab.relief.params import ReliefParams

        params = ReliefParams()
        remembered = self.settings.get("relief", {})
        names = {f.name for f in dataclasses.fields(params)}
        try:
            params = dataclasses.replace(params, **{k: v for k, v in remembered.items() if k in names})
        except (TypeError, ValueError) as err:
            log.warning("remembered relief parameters ignored: %s", err)
        self.params = params
        await self.step("relief").reset_params(params)
        if self.current == "relief":
            self.step("relief").entered()

    def set_printer(self, name: str) -> None:
        import profiles

        self.printer = profiles.load_printer(name)
        self.printer_name = name
        self.solid = self.mesh = None
        self.slice_stale()
        self.remember()
        self.run_worker(self.query_one(SliceStep).reset_params(self.printer), group="params")

    def set_material(self, name: str) -> None:
        import profiles

        self.material = profiles.load_material(name)
        self.material_name = name
        self.slice_stale()
        self.remember()

    def set_solid(self, maps, solid, mesh) -> None:
        self.solid_for, self.solid, self.mesh = maps, solid, mesh
        self.slice_stale()

    def slice_stale(self) -> None:
        """What was sliced no longer matches the values on screen: nothing of it may be printed."""
        self.slice_result = self.slice_stats = None
        self.gcode_path = self.gcode_flavor = None

    def set_sliced(self, result, stats, path: Path, flavor: str) -> None:
        self.slice_result, self.slice_stats = result, stats
        self.gcode_path, self.gcode_flavor = path, flavor
        self.wrote([path])

    def layer_mm(self) -> float:
        return self.settings.get("slice", {}).get("layer_mm") or self.printer.layers.default_mm

    def solid_summary(self) -> str:
        """Size and fit, layers spanned, triangles, and the mesher's warnings."""
        from fab.solid import solid_warnings

        solid, m = self.solid, self.printer.machine
        layer_mm = self.layer_mm()
        span_mm = float(solid.top_mm.max() - solid.top_mm.min())
        lines = [
            f"{solid.width_mm:.1f} × {solid.depth_mm:.1f} × {solid.height_mm:.2f} mm: fits the "
            f"{m.width_mm:g} × {m.depth_mm:g} × {m.height_mm:g} mm build volume",
            f"relief spans {span_mm / layer_mm:.0f} layers at {layer_mm:g} mm",
            f"{len(self.mesh.triangles):,} triangles",
        ]
        lines += [f"⚠ {w}" for w in solid_warnings(solid, self.printer, layer_mm)]
        return "\n".join(lines)

    def slice_summary(self) -> str:
        from slicer.estimate import format_duration

        st = self.slice_stats
        return "\n".join([
            f"{st.layer_count} layers, {st.lines:,} G-code lines ({self.gcode_flavor})",
            f"estimated time {format_duration(st.time_s)}",
            f"filament {st.filament_mm / 1000:.2f} m, {st.mass_g:.1f} g of {self.material.material.display_name}",
        ])

    def layer_count(self) -> int:
        return self.slice_result.layer_count

    def wrote(self, paths) -> None:
        for path in paths:
            self.written.append(Path(path))
            log.info("wrote %s", path)

    # -- memory ---------------------------------------------------------------------------------
    def remember(self) -> None:
        data = dict(self.settings)
        data["printer"] = self.printer_name
        data["material"] = self.material_name
        if self.params is not None:
            data["relief"] = {f.name: getattr(self.params, f.name) for f in dataclasses.fields(self.params)
                              if isinstance(getattr(self.params, f.name), (int, float, bool, str))}
        self.settings = data
        try:
            config.save(data)
        except OSError as err:
            log.warning("could not remember settings: %s", err)

    # -- the end --------------------------------------------------------------------------------
    async def action_quit(self) -> None:
        """Quit; while a print runs, only after asking (the print would end with fab)."""
        step = self.query_one(PrintStep)
        if step.printing():
            if not isinstance(self.screen, QuitScreen):
                self.push_screen(QuitScreen(step.progress_line(), step.simulator is not None), self._quit_answered)
            return
        step.stop_everything()
        self.exit()

    def _quit_answered(self, answer: str | None) -> None:
        if answer in ("cancel", "background"):
            self.query_one(PrintStep).stop_everything(background=answer == "background")
            self.exit()

    def _fatal_error(self) -> None:
        """An internal fault: one readable line on exit, the traceback in the log (not on screen)."""
        from rich.text import Text

        error = self._exception
        line = describe(error) if error is not None else "internal error"
        self.bell()
        self._exit_renderables.append(Text(f"fab: {line}"))
        self._close_messages_no_wait()
