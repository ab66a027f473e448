"""The demo's last stages: slicing the solid, and a time-scaled print on the simulated printer that
executes every line of the G-code."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from fab.demo import print_stage


def test_print_stage_executes_every_line_of_the_gcode(tmp_path):
    c, r = np.meshgrid(np.linspace(0, 1, 40), np.linspace(0, 1, 30))
    maps = SimpleNamespace(final=(0.5 + 0.5 * np.sin(6 * c) * np.cos(5 * r)).astype(np.float32))
    written = print_stage(maps, tmp_path, width_mm=12.0, time_scale=2000.0)
    assert {p.name for p in written} == {"print_demo.gcode", "simulated_print.log"}
    code = [line.split(";", 1)[0].strip() for line in (tmp_path / "print_demo.gcode").read_text().splitlines()]
    code = [c for c in code if c]
    log = (tmp_path / "simulated_print.log").read_text().splitlines()
    executed = [line.split(" ", 2)[2] for line in log if not line.startswith(";")]
    executed = [c for c in executed if not c.startswith("M110")]  # the host's line-number reset
    # Every line of the file, in order (the host adds its own M105 temperature polls, and may end
    # with an M400 to know the last move is made).
    polls = [c for c in executed if c == "M105"]
    ran = [c for c in executed if c != "M105"]
    if ran and ran[-1] == "M400" and code[-1] != "M400":
        ran = ran[:-1]
    assert ran == [c for c in code if c != "M105"]
    assert len(polls) >= code.count("M105")
    times = [float(line.split(" ", 1)[0]) for line in log if not line.startswith(";")]
    assert times == sorted(times)
