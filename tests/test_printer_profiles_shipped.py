"""The shipped Ender-3 V2, Ender-3 S1 and Prusa i3 MK3S+ profiles: fab slices for each, and streams
the job over a real pty to the simulated printer at the profile's own baud, receive buffer and
command slots, in its dialect."""

from __future__ import annotations

import pytest

import profiles
import slicer
from fab.solid import make_solid
from printer import gcode, preflight
from printer.simulator import Simulator
from printer.stream import PrintJob
from slicer import gcode as sgcode

NEW = ["creality_ender3_v2", "creality_ender3_s1", "prusa_i3_mk3s"]


def _small_job(printer) -> list[str]:
    import numpy as np

    c, r = np.meshgrid(np.arange(40), np.arange(30))
    relief = (0.5 + 0.5 * np.sin(c / 5.0) * np.cos(r / 4.0)).astype(np.float32)
    solid = make_solid(relief, printer, width_mm=10.0, relief_mm=1.0, base_mm=0.6)
    settings = slicer.SliceSettings(layer_mm=0.3, first_layer_mm=0.3, walls=1, infill_percent=10, adhesion="none")
    result = slicer.slice_solid(solid, printer, profiles.load_material("pla"), settings)
    text, _ = sgcode.render(result, "usb")
    return text.splitlines()


@pytest.mark.parametrize("name", NEW)
def test_shipped_profile_streams_a_job_to_the_simulator_in_its_dialect(name):
    printer = profiles.load_printer(name)
    assert printer.link.baud == 115200 and printer.link.command_slots == 4 and printer.link.rx_buffer_bytes == 128
    lines = _small_job(printer)
    job = gcode.read_job(lines)
    assert preflight.check(job, printer) == []
    sim = Simulator(printer, time_scale=400.0)  # at the profile's baud, its dialect and slots
    try:
        assert sim.dialect == printer.link.dialect and sim.firmware.slots == printer.link.command_slots
        port = sim.start()
        pj = PrintJob(port, printer, lines, timeout_s=1.0)
        pj.start()
        state = pj.wait(240)
        assert state == "done", (state, pj.reason)
        host_own = ("M110", "M105", "M400")  # the host's line numbering, polling and final sync
        executed = [e.command for e in sim.executed if not e.command.startswith(host_own)]
        assert executed == [jl.command for jl in job.lines if not jl.command.startswith("M105")]  # once, in order
        # the profile's own start code reached the printer, after fab's heating
        first_start = gcode.strip(printer.gcode.start_usb[0])
        assert executed.index(first_start) > executed.index(next(c for c in executed if c.startswith("M109")))
    finally:
        sim.stop()


def test_the_prusa_profile_sets_the_machine_limits_it_claims():
    p = profiles.load_printer("prusa_i3_mk3s")
    start = list(p.gcode.start_usb)
    m = p.motion
    assert f"M203 X{m.max_feedrate_x_mm_s:g} Y{m.max_feedrate_y_mm_s:g} Z{m.max_feedrate_z_mm_s:g} E{m.max_feedrate_e_mm_s:g}" in start
    assert "M201 X{:g} Y{:g} Z{:g} E{:g}".format(*m.max_acceleration_mm_s2) in start
    assert f"M205 X{m.jerk_xy_mm_s:g} Y{m.jerk_xy_mm_s:g} Z{m.jerk_z_mm_s:g} E{m.jerk_e_mm_s:g}" in start
    assert "M83" not in start  # fab's extrusion is absolute
