"""`python -m benchmarks resume`: what a resume after a reset lays on the part twice.

Slices a small relief (the bumps case of the slicer tests) for the Ultimaker 2, prints it on the
virtual clock (``tests.link_pair``: the job machine and the simulated firmware, no pty) with the
board reset in the middle of a layer, and resumes it twice from the same interruption: at the line
offered (the oldest line the printer may have acknowledged without running, within the layer) and
at the start of that layer (what fab did before). Each run's executed commands are read back
(``slicer.readback``) into the material laid per 0.4 mm cell; against the uninterrupted print it
reports the filament laid again, the area it covers twice and the thickest excess there, in layer
heights.
"""

from __future__ import annotations

import math
import sys

import numpy as np

CELL_MM = 0.4


def _laid_mm(commands: list, printer, shape, origin) -> np.ndarray:
    """Material laid per cell as a height (mm): each extruding segment's filament volume spread
    along it in steps of at most half a cell."""
    from slicer import readback

    m = readback.read_moves("\n".join(commands))
    area_mm2 = math.pi * (printer.machine.filament_mm / 2) ** 2
    n = np.maximum(np.ceil(m.length / (CELL_MM / 2)), 1).astype(int)
    t = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n) + 0.5) / np.repeat(n, n)
    x = np.repeat(m.x0, n) + t * np.repeat(m.x1 - m.x0, n)
    y = np.repeat(m.y0, n) + t * np.repeat(m.y1 - m.y0, n)
    vol = np.repeat(np.maximum(m.e, 0.0) * area_mm2 / n, n)
    col = np.clip(((x - origin[0]) / CELL_MM).astype(int), 0, shape[1] - 1)
    row = np.clip(((y - origin[1]) / CELL_MM).astype(int), 0, shape[0] - 1)
    out = np.zeros(shape)
    np.add.at(out, (row, col), vol)
    return out / CELL_MM ** 2


def _job_commands(executed) -> list:
    return [e.command for e in executed if not e.command.startswith(("M110", "M105"))]


def main(argv) -> int:
    import profiles
    import slicer
    from printer import gcode
    from printer.simulator import Faults
    from slicer import gcode as slicer_gcode
    from slicer import readback
    from tests.link_pair import LinkPair
    from tests.slicer_cases import CASES

    printer = profiles.load_printer("ultimaker2")
    result = slicer.slice_solid(CASES["bumps"](), printer, profiles.load_material("pla"), slicer.SliceSettings())
    text, _ = slicer_gcode.render(result, "usb")
    job = gcode.read_job(text.splitlines())
    layer = job.layer_count // 2
    start, end = job.layer_start(layer), job.layer_start(layer + 1)
    reset_after = (start + end) // 2
    layer_mm = result.layers[layer].height_mm

    clean = LinkPair(printer, job)
    clean.open()
    assert clean.run(max_s=1e6) == "done", clean.control.reason
    laid = [_job_commands(clean.executed)]
    m = readback.read_moves("\n".join(laid[0]))
    origin = (min(m.x0.min(), m.x1.min()) - CELL_MM, min(m.y0.min(), m.y1.min()) - CELL_MM)
    shape = (int((max(m.y0.max(), m.y1.max()) - origin[1]) / CELL_MM) + 3,
             int((max(m.x0.max(), m.x1.max()) - origin[0]) / CELL_MM) + 3)
    reference = _laid_mm(laid[0], printer, shape, origin)
    print(f"relief: {len(job.lines)} lines, {job.layer_count} layers of {layer_mm * 1000:.0f} µm; reset after "
          f"{reset_after} executed commands, in layer {layer + 1} (its lines {start + 1}-{end})")
    for name in ("line offered", "layer start", "first line not run"):
        pair = LinkPair(printer, job, Faults(reset_after=reset_after))
        pair.open()
        assert pair.run(max_s=1e6) == "reset", pair.control.reason
        offered = pair.control.resume_line
        n0 = len(pair.executed)
        ran = sum(1 for e in pair.executed[:n0] if e.line_number is not None
                  and not e.command.startswith(("M110", "M105")))  # job lines run before the reset
        # the last: what only the firmware knows, as a control (what is left is the method's own)
        at = {"line offered": offered, "layer start": job.layer_start(pair.control.resume_layer),
              "first line not run": ran}[name]
        pair.resume_from(line=at)
        assert pair.run(max_s=1e6) == "done", pair.control.reason
        commands = _job_commands(pair.executed[:n0]) + _job_commands(pair.executed[n0:])
        excess = _laid_mm(commands, printer, shape, origin) - reference
        twice = excess > 0.5 * layer_mm
        again_mm = excess[excess > 0].sum() * CELL_MM ** 2 / (math.pi * (printer.machine.filament_mm / 2) ** 2)
        print(f"resume at the {name} (line {at + 1}): {max(ran - at, 0)} lines laid again, "
              f"{again_mm:.2f} mm of filament, covering {twice.sum() * CELL_MM ** 2:.1f} mm² twice, "
              f"{excess[twice].mean() / layer_mm if twice.any() else 0:.1f} layer heights thicker there on average")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
