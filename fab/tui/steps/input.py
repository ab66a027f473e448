"""Step 1: where the depth comes from — the sample, an image plus depth file, a phone depth photo, or
a folder of photos — picked from a file tree; reconstruction runs in a worker with its steps listed."""

from __future__ import annotations

from pathlib import Path

import cv2
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.widgets import DirectoryTree, Input, Label, RichLog, Switch

from fab.tui.image import ImageView
from fab.tui.steps.base import Step, guarded


class InputStep(Step):
    HOME = "#in-tree"
    DEFAULT_CSS = """
    InputStep #in-tree { width: 1fr; min-width: 24; height: 1fr; }
    InputStep #in-right { width: 2fr; }
    InputStep .in-row { height: 1; }
    InputStep .in-row .in-key { width: 9; }
    InputStep .in-row .in-note { width: 1fr; color: $text-muted; }
    InputStep .in-row Input, InputStep .in-row Input:focus { width: 1fr; height: 1; border: none; padding: 0 1; }
    InputStep .in-row Input:focus { background: $accent 30%; }
    InputStep .in-row Switch, InputStep .in-row Switch:focus { height: 1; border: none; padding: 0; width: 6; }
    InputStep #in-help { color: $text-muted; height: auto; width: 1fr; }
    InputStep #in-previews { height: 1fr; }
    InputStep #in-previews ImageView { margin: 0 1 0 0; }
    InputStep #in-steps { height: 4; }
    """

    BINDINGS = [
        Binding("e", "edit", "Edit"),
        Binding("s", "sample", "Sample"),
        Binding("i", "use_as('image')", "As image"),
        Binding("d", "use_as('depth')", "As depth"),
        Binding("l", "load", "Load"),
    ]

    def __init__(self, start_dir: Path, **kwargs):
        super().__init__(**kwargs)
        self.start_dir = Path(start_dir)

    def body(self) -> ComposeResult:
        with Horizontal(classes="step-body"):
            yield DirectoryTree(self.start_dir, id="in-tree")
            with Vertical(id="in-right"):
                yield Label(
                    "s: the embedded sample · i/d: the file under the cursor as image/depth · "
                    "l: load (image alone = phone depth photo, a folder = photo sequence)",
                    id="in-help",
                )
                with Horizontal(classes="in-row"):
                    yield Label("image", classes="in-key")
                    yield Input(compact=True, placeholder="photo, phone depth photo, or folder", id="in-image")
                with Horizontal(classes="in-row"):
                    yield Label("depth", classes="in-key")
                    yield Input(compact=True, placeholder="(optional) depth map file", id="in-depth")
                with Horizontal(classes="in-row"):
                    yield Label("distance", classes="in-key")
                    yield Switch(False, id="in-distance")
                    yield Label("the depth file holds distance (far = large)", classes="in-note")
                with Horizontal(id="in-previews"):
                    yield ImageView(placeholder="photo", id="in-photo")
                    yield ImageView(placeholder="depth", id="in-depthview")
                yield RichLog(id="in-steps", max_lines=200, wrap=False)

    def on_mount(self) -> None:
        self._mtimes: dict = {}
        self._watch_files()  # the folders' times as they are now: a file made before the first tick shows too
        self.set_interval(2.0, self._watch_files)

    def _watch_files(self) -> None:
        """Files made after the start (a depth map exported, a G-code copied) appear in the tree: a
        folder shown whose modification time changed is read again (a stat a folder, nothing more)."""
        tree = self.query_one(DirectoryTree)
        nodes = [tree.root] + [n for n in tree.root.children if n.is_expanded]
        for node in nodes:
            if node.data is None:
                continue
            try:
                mtime = Path(node.data.path).stat().st_mtime_ns
            except OSError:
                continue
            key = str(node.data.path)
            if key in self._mtimes and self._mtimes[key] != mtime:
                tree.reload_node(node)
            self._mtimes[key] = mtime

    # -- choosing -------------------------------------------------------------------------------
    def _cursor_path(self) -> Path | None:
        node = self.query_one(DirectoryTree).cursor_node
        return None if node is None or node.data is None else Path(node.data.path)

    @guarded
    def action_use_as(self, which: str) -> None:
        path = self._cursor_path()
        if path is not None:
            self.query_one(f"#in-{which}", Input).value = str(path)

    @guarded
    def on_directory_tree_file_selected(self, event: DirectoryTree.FileSelected) -> None:
        """Enter on a file: the first becomes the image, the next its depth map; a G-code file goes
        to the Print step, to be printed as it is."""
        event.stop()
        if event.path.suffix.lower() in (".gcode", ".gco", ".g"):
            self.app.step("print").chosen_file(event.path)
            self.app.action_goto("print")
            return
        image, depth = self.query_one("#in-image", Input), self.query_one("#in-depth", Input)
        if image.value and not depth.value and Path(image.value) != event.path:
            depth.value = str(event.path)
        else:
            image.value, depth.value = str(event.path), ""

    # -- loading --------------------------------------------------------------------------------
    @guarded
    def action_sample(self) -> None:
        from fab.depth.files import sample_depth
        self.query_one("#in-image", Input).value = ""
        self.query_one("#in-depth", Input).value = ""
        self._load("embedded sample", lambda progress: sample_depth())

    @guarded
    def action_load(self) -> None:
        image = self.query_one("#in-image", Input).value.strip()
        depth = self.query_one("#in-depth", Input).value.strip()
        distance = self.query_one("#in-distance", Switch).value
        if not image:
            self.show_error("choose an image (i), a phone depth photo or a photo folder first, or press s for the sample")
            return
        _check_readable(image)
        if depth:
            _check_readable(depth)
            from fab.depth.files import load_image_and_depth as load
            self._load(f"{Path(image).name} + {Path(depth).name}",
                       lambda progress: load(image, depth, depth_is_distance=distance))
        else:
            from fab.depth import load_inputs as load
            path = Path(image)
            self._load(path.name, lambda progress: _with_depth_hint(load, path, progress))

    def action_edit(self) -> None:
        self.query_one("#in-image", Input).focus()

    def _load(self, what: str, work) -> None:
        steps = self.query_one("#in-steps", RichLog)
        steps.clear()
        steps.write(f"loading {what}")
        seen = []

        def tracked(progress):
            def both(stage, fraction=None):
                progress(stage, fraction)
                if stage not in seen:
                    seen.append(stage)
                    self.app.call_from_thread(steps.write, f"· {stage}")
            return work(both)

        self.run_job(f"loading {what}", tracked, self._loaded)

    def _loaded(self, depth) -> None:
        self.app.set_depth(depth)
        self.show_depth(depth)

    def show_depth(self, depth) -> None:
        self.query_one("#in-photo", ImageView).set_image(depth.image_gray)
        self.query_one("#in-depthview", ImageView).set_image(depth.depth, colormap=cv2.COLORMAP_VIRIDIS)
        rows, cols = depth.depth.shape
        valid = 100.0 * float(depth.valid_mask.mean())
        self.query_one("#in-steps", RichLog).write(f"✓ {depth.source or 'depth'}: {cols}×{rows} px, {valid:.0f} % measured")
        self.show_info(f"{depth.source or 'depth'}: {cols}×{rows} px, {valid:.0f} % measured — Ctrl+N: on to the relief")

    def leave(self, go_on) -> None:
        if self.app.depth is None:
            self.show_error("no depth yet: press s for the sample or load a file")
            return
        go_on()


def _check_readable(path_text: str) -> None:
    """A file that is not there or holds nothing gets its own words, not a decoder's."""
    from fab.errors import FabError

    path = Path(path_text)
    if not path.exists():
        raise FabError(path, "no such file or folder")
    if path.is_file() and path.stat().st_size == 0:
        raise FabError(path, "the file is empty (0 bytes)")


def _with_depth_hint(load, path: Path, progress):
    """A photo without a depth map: say how to give it one here."""
    from fab.errors import FabError

    try:
        return load([path], progress=progress)
    except FabError as err:
        if "no embedded depth map" in err.problem:
            raise FabError(path, "this photo has no embedded depth map: pick its depth map file in the tree and "
                                 "press d (then l), or load a folder of 2 or more photos of the scene") from None
        raise
