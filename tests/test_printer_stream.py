"""Print jobs over a real pty to the simulated printer, end to end: a clean print, a pulled cable and
the resume on the new port, cancel and emergency stop from another thread, no reply, pre-flight.
The fault matrix and the job's control run on the virtual clock (tests/test_printer_job.py,
tests/test_printer_soak.py)."""

import os
import pty
import random
import threading

import pytest

import profiles
from printer import gcode, preflight
from printer.simulator import Faults, Simulator
from printer.job import JobProgress
from printer.protocol import Temperatures
from printer.stream import PrintJob
from tests.conftest import assert_one_line_error, run_fab

UM2 = profiles.load_printer("ultimaker2")
M2 = profiles.load_printer("ultimaker2", overrides={"link.dialect": "marlin2", "link.command_slots": 4})
WAIT_S = 40  # bound on every print; they take well under a few seconds


def relief_job(moves=160, per_layer=40, seed=3, heat=True):
    rng = random.Random(seed)
    out = [";FLAVOR:Marlin", "M140 S60", "M104 S210", "G28", "M190 S60", "M109 S210", "G92 E0", "G90", "M82"]
    if not heat:  # no bed wait; the hot end still heats first (the printer extrudes nothing cold)
        out = [c for c in out if not c.startswith("M190")]
    e = 0.0
    for i in range(moves):
        if i % per_layer == 0:
            out += [f";LAYER:{i // per_layer}", f"G1 Z{0.2 + 0.1 * (i // per_layer):.2f} F600"]
        e += 0.04
        out.append(f"G1 X{rng.uniform(20, 200):.2f} Y{rng.uniform(20, 200):.2f} E{e:.4f} F3000")
    return out + ["M104 S0", "M140 S0"]


def file_commands(lines):
    return [jl.command for jl in gcode.read_job(lines).lines]


def job_log(sim):
    """What the printer executed, without the protocol's own M110/M105 and the job's final M400."""
    log = [e.command for e in sim.executed if not e.command.startswith(("M110", "M105"))]
    return log[:-1] if log and log[-1] == "M400" else log


def job_log_since(sim, n):
    log = [e.command for e in sim.executed[n:] if not e.command.startswith(("M110", "M105"))]
    return log[:-1] if log and log[-1] == "M400" else log


def run(profile, lines, faults=None, time_scale=400.0, sim_kw=None, **kw):
    sim = Simulator(profile, time_scale=time_scale, faults=faults, **(sim_kw or {}))
    path = sim.start()
    events = []
    job = PrintJob(path, profile, lines, on_event=events.append, timeout_s=kw.pop("timeout_s", 0.25), **kw)
    job.start()
    state = job.wait(WAIT_S)
    return sim, job, state, events


def test_clean_print_both_dialects_progress_and_temperatures():
    for profile in (UM2, M2):
        lines = relief_job(moves=80)
        sim, job, state, events = run(profile, lines, poll_s=0.05)
        try:
            assert state == "done"
            assert job_log(sim) == file_commands(lines)
            progress = [e for e in events if isinstance(e, JobProgress)]
            assert progress[-1].line == progress[-1].total == len(file_commands(lines))
            assert progress[-1].percent == 100.0 and progress[-1].layer_count == 2
            assert [p.line for p in progress] == sorted(p.line for p in progress)
            temps = [e for e in events if isinstance(e, Temperatures)]
            assert max(t.hotend_c or 0 for t in temps) >= 208 and max(t.bed_target_c or 0 for t in temps) == 60
            assert any(t.startswith("N1 M140 S60*") for _, d, t in job.traffic if d == "->")
        finally:
            sim.stop()


def test_disconnect_then_resume_on_the_new_port():
    lines = relief_job(moves=200)
    want = file_commands(lines)
    sim, job, state, _ = run(UM2, lines, Faults(disconnect_after=100))
    try:
        assert state == "disconnected" and "reconnect and resume" in job.reason
        assert sim.disconnects == 1
        n_before = len(sim.executed)
        line = job.resume_line
        assert 0 < line <= 100
        job.resume_from(line=line, port=sim.path)
        assert job.wait(WAIT_S) == "done", job.reason
        tail = job_log_since(sim, n_before)
        assert tail[-(len(want) - line):] == want[line:]
    finally:
        sim.stop()


def started_until(profile, lines, line):
    """A job on a simulator (moves ~10 ms each), returned once the printer acknowledged ``line``."""
    sim = Simulator(profile, time_scale=200.0)
    path = sim.start()
    reached = threading.Event()
    job = PrintJob(path, profile, lines, timeout_s=1.0,
                   on_event=lambda e: isinstance(e, JobProgress) and e.line >= line and reached.set())
    job.start()
    assert reached.wait(WAIT_S), job.reason
    return sim, job


def test_cancel_turns_heaters_off():
    lines = relief_job(moves=300, heat=False)
    sim, job = started_until(UM2, lines, 30)
    try:
        assert sim.firmware.hotend_target_c == 210.0
        job.cancel()
        assert job.wait(WAIT_S) == "cancelled"
        fw = sim.firmware
        assert fw.hotend_target_c == 0 and fw.bed_target_c == 0
        log = job_log(sim)
        assert log[-7:] == ["M104 S0", "M140 S0", "M107", "G91", "G1 Z10 F900", "G90", "M84"]
        done = log[:-7]
        assert done == file_commands(lines)[: len(done)] and len(done) < len(file_commands(lines)) - 2
    finally:
        sim.stop()


@pytest.mark.parametrize("profile, killed", [(M2, True), (UM2, False)])
def test_emergency_stop_sends_m112_at_once(profile, killed):
    sim, job = started_until(profile, relief_job(moves=300, heat=False), 20)
    try:
        job.emergency_stop()
        assert job.wait(WAIT_S) == "stopped"
        assert ("->", "M112") in [(d, t) for _, d, t in job.traffic]
        assert "M112" in job.reason
        if killed:
            for _ in range(200):
                if sim.firmware.killed:
                    break
                threading.Event().wait(0.01)
            assert sim.firmware.killed
        else:
            assert "ignores M112" in job.reason
    finally:
        sim.stop()


def test_no_reply_gives_up_with_a_clear_error():
    master, slave = pty.openpty()
    path = os.ttyname(slave)
    try:
        job = PrintJob(path, UM2, relief_job(moves=5), timeout_s=0.1, max_timeouts=3, boot_wait_s=0.1)
        job.start()
        assert job.wait(WAIT_S) == "failed"
        assert "no reply from the printer" in job.reason and "cable" in job.reason
        # then the safe sequence is tried, and the reason says that it could not be, and what to do
        assert "no longer answers" in job.reason and "switch the printer off" in job.reason, job.reason
        assert job.protocol.stats.timeouts == 4 + 4
    finally:
        os.close(slave)
        os.close(master)


def test_unopenable_port_fails_clearly():
    job = PrintJob("/dev/fab-no-such-port", UM2, relief_job(moves=5))
    job.start()
    assert job.wait(WAIT_S) == "failed" and "cannot open the port" in job.reason


# -- pre-flight ---------------------------------------------------------------------------------


def test_preflight_accepts_a_good_file():
    assert preflight.check(gcode.read_job(relief_job()), UM2) == []


@pytest.mark.parametrize("bad, words", [
    (["G28", "G1 X230 Y10"], "outside the build volume"),
    (["G28", "G91", "G1 Z150", "G1 Z60"], "Z=210.00"),
    (["G28", "G92 X-100", "G1 X150"], "X=250.00"),
    (["M104 S290"], "hot end 290 °C is over the printer's maximum 275 °C"),
    (["M190 S140"], "bed 140 °C is over the printer's maximum 130 °C"),
    ([";FLAVOR:UltiGCode", ";TIME:100", "G1 X10 E5"], "print it cold and over-extrude"),
])
def test_preflight_rejects(bad, words):
    problems = preflight.check(gcode.read_job(bad), UM2)
    assert problems and words in problems[0][1], problems


def test_fab_print_refuses_ultigcode_in_one_line(tmp_path):
    f = tmp_path / "sd.gcode"
    f.write_text(";FLAVOR:UltiGCode\n;TIME:10\nG1 X10 E5\n")
    assert_one_line_error(run_fab("print", f, "--simulate", timeout=60), "sd.gcode", "cold", "over-extrude")
    f2 = tmp_path / "far.gcode"
    f2.write_text("G28\nG1 X500\n")
    assert_one_line_error(run_fab("print", f2, "--port", "/dev/null", timeout=60), "far.gcode", "outside the build volume")
    assert_one_line_error(run_fab("print", tmp_path / "none.gcode", "--simulate", timeout=60), "none.gcode", "no such file")


def test_fab_print_simulate_end_to_end(tmp_path):
    f = tmp_path / "job.gcode"
    f.write_text("\n".join(relief_job(moves=60)) + "\n")
    result = run_fab("print", f, "--simulate", "--time-scale", "500", timeout=60)
    assert result.returncode == 0, result.stderr
    assert "printed job.gcode" in result.stdout
    assert "100.0 %" in result.stderr


def test_fab_simulate_prints_its_pty_path():
    result = run_fab("simulate", "--duration", "0.3", timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip().startswith("/dev/pts/")


