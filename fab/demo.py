"""The demo: each stage of the way, on the embedded sample, in order.

Each stage is a function of the previous stage's result that returns the files it wrote: photo and
depth, relief maps, mesh, slice (G-code and previews) and a time-scaled print of a small copy on the
simulated printer.
"""

from __future__ import annotations

from pathlib import Path

from fab.progress import Progress, no_progress


def relief_stage(out_dir: Path, progress: Progress = no_progress):
    """Photo + depth of the sample -> relief maps in ``out_dir``, made printable for the 100 mm
    Ultimaker 2 print of the later stages (D_printable.png, printability.png); returns (maps,
    written paths)."""
    import profiles
    from fab.depth.files import sample_depth
    from fab.relief.io import write_relief_outputs
    from fab.relief.params import ReliefParams
    from fab.relief.pipeline import compute_relief
    from fab.relief.printable import geometry_for

    progress("loading the sample", None)
    depth = sample_depth()
    params = ReliefParams()
    geometry = geometry_for(profiles.load_printer("ultimaker2"), depth.depth.shape[1], 100.0, 3.0, 2.0)
    maps = compute_relief(depth.image_gray, depth.depth, params, depth.valid_mask, progress=progress, printer=geometry)
    return maps, write_relief_outputs(depth, maps, params, out_dir)


def photo_depth_stage(out_dir: Path, progress: Progress = no_progress):
    """The photo path on the sample pair (fab's own SfM and stereo, as `fab depth` runs it) ->
    photos-depth.png and its confidence; the relief keeps the ground truth. Returns (depth, paths)."""
    from fab.depth.sequence import depth_from_images
    from fab.depth.write import write_depth
    from fab.sample import motorcycle

    sample = motorcycle()
    depth = depth_from_images([sample.left_bgr, sample.right_bgr], ["left photo", "right photo"], progress=progress,
                              source="the sample's photo pair")
    return depth, write_depth(depth, out_dir / "photos-depth.png")


def mesh_stage(maps, out_dir: Path, progress: Progress = no_progress):
    """D_final -> a 100 mm wide solid for the Ultimaker 2, its STL and 3MF and their preview;
    returns (solid, written paths). The solid is what later stages slice, so G-code and STL agree."""
    import cv2

    import profiles
    from fab.mesh import default_max_error_mm, relief_mesh, write_mesh
    from fab.mesh_preview import render_preview
    from fab.outputs import OutputSet
    from fab.solid import make_solid

    profile = profiles.load_printer("ultimaker2")
    solid = make_solid(maps.final, profile, width_mm=100.0, relief_mm=3.0, base_mm=2.0, progress=progress,
                       printer_aware=True)
    mesh = relief_mesh(solid, default_max_error_mm(profile), progress=progress)
    progress("writing the mesh", None)
    with OutputSet(out_dir) as out:
        write_mesh(mesh, out, "relief.stl")
        write_mesh(mesh, out, "relief.3mf")
        image = render_preview(mesh.vertices, mesh.triangles, title="demo relief", base_mm=solid.base_mm)
        if not cv2.imwrite(str(out.path("relief.preview.png")), image):
            raise OSError("could not write relief.preview.png")
    return solid, out.finals


def slice_stage(solid, out_dir: Path, progress: Progress = no_progress):
    """The solid -> G-code for USB (Marlin, what the simulated print streams) and for the UM2's SD card
    (UltiGCode), with toolpath previews of chosen layers and the as-printed render; returns
    (slice result, usb G-code path, written paths)."""
    import profiles
    import slicer
    from fab.outputs import OutputSet
    from slicer import gcode, preview

    profile = profiles.load_printer("ultimaker2")
    material = profiles.load_material("pla")
    result = slicer.slice_solid(solid, profile, material, slicer.SliceSettings(), progress=progress)
    progress("writing G-code", None)
    usb_text, _ = gcode.render(result, "usb")
    sd_text, _ = gcode.render(result, "sd")
    images = preview.previews(result)
    with OutputSet(out_dir) as out:
        out.path("relief.gcode").write_text(usb_text)
        out.path("relief.ultigcode.gcode").write_text(sd_text)
        for name, image in images.items():
            preview.write_png(out.path(f"slice_{name}"), image)
    return result, out_dir / "relief.gcode", out.finals


def print_stage(maps, out_dir: Path, progress: Progress = no_progress, *, width_mm: float = 20.0,
                time_scale: float = 400.0):
    """A small copy of the relief (``width_mm`` wide, so the demo stays short) sliced for USB and
    printed on the simulated Ultimaker 2 (moves and heating ``time_scale`` times faster than real,
    serial as fast as the pseudo-terminal goes); every executed line is reported in
    ``simulated_print.log``. Returns the written paths."""
    import profiles
    import slicer
    from fab.errors import FabError
    from fab.outputs import OutputSet
    from fab.solid import make_solid
    from printer import gcode as pgcode
    from printer import preflight
    from printer.simulator import Simulator
    from printer.job import JobProgress
    from printer.stream import PrintJob
    from slicer import gcode

    profile = profiles.load_printer("ultimaker2")
    material = profiles.load_material("pla")
    solid = make_solid(maps.final, profile, width_mm=width_mm, relief_mm=3.0, base_mm=2.0, printer_aware=True)
    result = slicer.slice_solid(solid, profile, material, slicer.SliceSettings(), progress=progress)
    text, stats = gcode.render(result, "usb")
    job = pgcode.read_job(text.splitlines())
    preflight.require_ok(job, profile, "print_demo.gcode")
    sim = Simulator(profile, time_scale=time_scale, baud=None)
    port = sim.start()

    def on_event(event):
        if isinstance(event, JobProgress):
            progress("printing on the simulated printer", event.percent / 100.0)

    try:
        pj = PrintJob(port, profile, job, on_event=on_event)
        pj.start()
        state = pj.wait(600)
    finally:
        sim.stop()
    if state != "done":
        raise FabError("simulated printer", f"the demo print ended {state}: {pj.reason}")
    executed = list(sim.executed)
    with OutputSet(out_dir) as out:
        out.path("print_demo.gcode").write_text(text)
        lines = [f"; simulated {profile.printer.display_name}, time scale {time_scale:g}: {len(executed)} commands "
                 f"executed for {len(job.lines)} job lines; estimate {stats.time_s:.0f} s real, "
                 f"{stats.time_s / time_scale:.1f} s scaled",
                 "; t_s line command"]
        t0 = executed[0].t_s if executed else 0.0
        lines += [f"{e.t_s - t0:.3f} {e.line_number if e.line_number is not None else '-'} {e.command}"
                  for e in executed]
        out.path("simulated_print.log").write_text("\n".join(lines) + "\n")
    return out.finals


def run_demo(out_dir: Path, progress: Progress = no_progress) -> list[Path]:
    out_dir = Path(out_dir)
    written: list[Path] = []
    _, paths = photo_depth_stage(out_dir, progress)
    written += paths
    maps, paths = relief_stage(out_dir, progress)
    written += paths
    solid, paths = mesh_stage(maps, out_dir, progress)
    written += paths
    _, gcode_path, paths = slice_stage(solid, out_dir, progress)
    written += paths
    written += print_stage(maps, out_dir, progress)
    return written
