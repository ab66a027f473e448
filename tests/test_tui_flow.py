"""The whole way in Textual's pilot, on the embedded sample, with the real pipeline:
input → relief (one parameter changed, focus set by a click) → mesh → slice → print on the simulated
printer to completion, with a pause and a resume on the way."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.tui_support import async_test, isolated, screen_text, wait_for  # noqa: F401 (fixture)

@async_test
async def test_the_whole_way_on_the_sample(isolated):
    from fab.relief.pipeline import focal_depth_at, normalize_depth
    from fab.tui.app import FabApp

    from fab.tui import config

    config.save({"slice": {"layer_mm": 0.3}})  # remembered from an earlier run: thick layers, a short print
    out = isolated / "out"
    app = FabApp(start_dir=isolated / "photos", out_dir=out, sim_time_scale=2000.0)
    async with app.run_test(size=(100, 32)) as pilot:
        # 1. input: the sample is one key away
        await pilot.press("s")
        await wait_for(pilot, lambda: app.depth is not None and "measured" in screen_text(app))
        rows, cols = app.depth.depth.shape
        assert f"{cols}×{rows} px" in screen_text(app)

        # 2. relief: previews appear, one parameter changed, focus set by a click
        await pilot.press("ctrl+n")
        await wait_for(pilot, lambda: app.current == "relief" and app.preview_depth is app.depth)
        assert "D_final" in screen_text(app) and "α alpha" in screen_text(app) and "μ dof_mu_px" in screen_text(app)
        # more room, more picture and the meanings in full
        final_view = app.step("relief").query_one("#rf-final")
        small = final_view.content_size
        await pilot.resize_terminal(180, 50)
        await pilot.pause(0.2)
        assert final_view.content_size.width > 1.5 * small.width and final_view.content_size.height > 1.5 * small.height
        assert "weight of the base map D_base in the blend" in screen_text(app)
        await pilot.resize_terminal(100, 32)
        await pilot.pause(0.2)
        first_final = app.step("relief").query_one("#rf-final")._rgb.copy()
        await pilot.click("#p-alpha")
        await pilot.pause()
        assert "weight of the base map D_base" in screen_text(app)  # the focused parameter's meaning in full
        await pilot.press("end", "ctrl+u", "2", ".", "5", "enter")
        await wait_for(pilot, lambda: app.params.alpha == 2.5 and not app.step("relief").busy())
        assert not np.array_equal(app.step("relief").query_one("#rf-final")._rgb, first_final)
        view = app.step("relief").query_one("#rf-orig")
        await pilot.click("#rf-orig", offset=(view.content_region.x - view.region.x + 3,
                                              view.content_region.y - view.region.y + 2))
        await wait_for(pilot, lambda: app.params.focal_depth is not None and not app.step("relief").busy())
        picked = view.cursor
        shown_cols, shown_rows = view.image_size
        x_px = int((picked[0] + 0.5) * cols / shown_cols)
        y_px = int((picked[1] + 0.5) * rows / shown_rows)
        expected = focal_depth_at(normalize_depth(app.depth.depth, app.depth.valid_mask), x_px, y_px)
        assert app.params.focal_depth == pytest.approx(expected)
        assert f"focus at ({x_px}, {y_px}) px" in screen_text(app)

        # on to the mesh: the full-resolution maps are written with the changed parameters
        await pilot.press("ctrl+n")
        await wait_for(pilot, lambda: app.current == "mesh", timeout_s=60)
        params_file = out / "relief" / "params.toml"
        assert params_file.exists() and "alpha = 2.5" in params_file.read_text()
        assert app.maps.final.shape == (rows, cols)

        # 3. mesh: a small relief so the print is short; fits, layers, triangles, preview
        await pilot.click("#p-width_mm")
        await pilot.press("end", "ctrl+u", "1", "2", "enter")
        await pilot.press("tab", "end", "ctrl+u", "1", ".", "5", "escape")  # past "fit bed" to the relief
        await wait_for(pilot, lambda: app.solid is not None and abs(app.solid.width_mm - 12) < 0.01
                       and app.solid.height_mm < 2.0 + 1.5 + 0.01 and not app.step("mesh").busy(), timeout_s=60)
        text = screen_text(app)
        assert "fits" in text and "triangles" in text and "layers" in text
        await pilot.press("w")
        await wait_for(pilot, lambda: (out / "mesh" / "relief.stl").exists() and (out / "mesh" / "relief.3mf").exists())
        import trimesh

        mesh = trimesh.load(out / "mesh" / "relief.stl")
        assert mesh.is_volume and mesh.bounds[1][0] - mesh.bounds[0][0] == pytest.approx(app.solid.width_mm, abs=0.01)

        # 4. slice: on arrival, at the remembered layer height; the layer slider; time and filament
        await pilot.press("ctrl+n")
        await wait_for(pilot, lambda: app.current == "slice" and app.slice_result is not None
                       and not app.step("slice").busy(), timeout_s=90)
        assert app.slice_result.settings.layer_mm == 0.3
        gcode = out / "relief-usb.gcode"
        assert gcode.exists() and app.gcode_path == gcode
        # the step's figures are drawn after the result is in: wait for them, do not race the redraw
        await wait_for(pilot, lambda: "filament" in screen_text(app)
                       and f"layer 1/{app.layer_count()}" in screen_text(app), timeout_s=30)
        await pilot.press("right_square_bracket", "right_square_bracket")
        assert f"layer 3/{app.layer_count()}" in screen_text(app)

        # 5. print on the simulated printer, pause and resume on the way, to completion
        await pilot.press("ctrl+n")
        await wait_for(pilot, lambda: app.current == "print")
        step = app.step("print")
        await pilot.press("s")
        await wait_for(pilot, lambda: step.state == "printing" and step.progress_fraction > 0.05, timeout_s=60)
        await pilot.press("p")
        await wait_for(pilot, lambda: step.state == "paused")
        assert "PAUSED" in screen_text(app)
        paused_at = step.progress_fraction
        await pilot.pause(0.3)
        assert step.progress_fraction == pytest.approx(paused_at, abs=0.01)
        await pilot.press("p")
        await wait_for(pilot, lambda: step.state == "done", timeout_s=120)
        text = screen_text(app)
        assert "DONE" in text and "100 %" in text
        layers = step.gcode_job.layer_count
        assert f"layer {layers}/{layers}" in text  # the last layer, counted from 1
        assert "hot end" in text and "°C" in text
        traffic = (out / "print-traffic.log").read_text()
        assert f"-> N{len(app.step('print').gcode_job.lines)}" in traffic  # the session's lines, numbered
        assert "<- ok" in traffic and "<- ok T:" in traffic  # the replies too, temperatures included

        await pilot.press("ctrl+q")

    remembered = json.loads((isolated / "config" / "fab" / "tui.json").read_text())
    assert remembered["printer"] == "ultimaker2" and remembered["material"] == "pla"
    assert remembered["port"] == "simulated" and remembered["relief"]["alpha"] == 2.5
    assert remembered["mesh"]["width_mm"] == 12.0 and remembered["slice"]["layer_mm"] == 0.3


@async_test
async def test_settings_come_back_on_the_next_run(isolated):
    from fab.tui import config
    from fab.tui.app import FabApp

    config.save({"printer": "ultimaker2", "material": "pla", "port": "simulated",
                 "relief": {"alpha": 1.75}, "mesh": {"width_mm": 42.0}, "slice": {"walls": 3}})
    app = FabApp(start_dir=isolated / "photos", out_dir=isolated / "out")
    async with app.run_test(size=(100, 32)) as pilot:
        await pilot.press("s")
        await wait_for(pilot, lambda: app.params is not None)
        assert app.params.alpha == 1.75
        assert app.step("mesh").mesh_values()["width_mm"] == 42.0
        assert app.step("slice").values()["walls"] == 3
