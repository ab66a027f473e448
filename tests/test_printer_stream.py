"""Print jobs over a real pty to the simulated printer: the fault matrix, job control, pre-flight."""

import os
import pty
import random
import threading

import pytest

import profiles
from printer import gcode, preflight
from printer.simulator import Faults, Simulator
from printer.job import JobProgress, StateChanged
from printer.protocol import Temperatures
from printer.stream import PrintJob
from tests.conftest import assert_one_line_error, run_fab

UM2 = profiles.load_printer("ultimaker2")
M2 = profiles.load_printer("ultimaker2", overrides={"link.dialect": "marlin2", "link.command_slots": 4})
WAIT_S = 40  # bound on every print; they take well under a few seconds


def relief_job(moves=160, per_layer=40, seed=3, heat=True):
    rng = random.Random(seed)
    out = [";FLAVOR:Marlin", "M140 S60", "M104 S210", "G28", "M190 S60", "M109 S210", "G92 E0", "G90", "M82"]
    if not heat:
        out = [c for c in out if not c.startswith(("M190", "M109"))]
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


def assert_each_line_once_in_order(sim, lines, dialect):
    """Every file line ran once, in order, as the numbered line it was sent as. Marlin 2 may also
    have run the tail of one line cut by its buffer flush (it lost its N: unchecked) before the
    host fell back to one line in flight; the UM2 drops such a tail for its `*`."""
    numbered = [e for e in sim.executed if e.line_number is not None]
    log = [e.command for e in numbered if not e.command.startswith(("M110", "M105"))]
    assert (log[:-1] if log and log[-1] == "M400" else log) == file_commands(lines)
    tails = [e.command.split("*")[0].strip() for e in sim.executed if e.line_number is None]
    assert len(tails) <= (1 if dialect == "marlin2" else 0), tails
    assert set(tails) <= set(file_commands(lines)), tails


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


PROFILES = {"um2": UM2, "marlin2": M2}
MATRIX = [
    ("corrupt", dict(corrupt_byte_rate=0.001)),
    ("corrupt", dict(corrupt_byte_rate=0.004)),
    ("corrupt replies", dict(corrupt_reply_rate=0.003)),
    ("corrupt replies", dict(corrupt_reply_rate=0.02)),
    ("dropped ok", dict(drop_ok_rate=0.01)),
    ("dropped ok", dict(drop_ok_rate=0.05)),
    ("spurious resend", dict(spurious_resend_rate=0.01)),
    ("spurious resend", dict(spurious_resend_rate=0.05)),
    ("duplicated resend", dict(duplicate_resend_rate=0.5, corrupt_byte_rate=0.003)),
    ("duplicated resend", dict(duplicate_resend_rate=1.0, corrupt_byte_rate=0.003)),
]


@pytest.mark.parametrize("name, fault", MATRIX, ids=[f"{n}-{list(f.values())[0]}" for n, f in MATRIX])
def test_fault_matrix_completes_with_exact_log(name, fault):
    dialect = "um2" if MATRIX.index((name, fault)) % 2 == 0 else "marlin2"
    lines = relief_job()
    sim, job, state, _ = run(PROFILES[dialect], lines, Faults(seed=7, **fault))
    try:
        assert state == "done", (dialect, job.state, job.reason)
        assert_each_line_once_in_order(sim, lines, dialect)
    finally:
        sim.stop()


def test_marlin_20x_resend_without_ok_with_corruption():
    lines = relief_job()
    sim, job, state, _ = run(M2, lines, Faults(seed=3, corrupt_byte_rate=0.004), sim_kw={"marlin_resend_ok": False})
    try:
        assert state == "done", job.reason
        assert job.protocol.stats.resends > 0 and job.protocol.single_line
        assert_each_line_once_in_order(sim, lines, "marlin2")
    finally:
        sim.stop()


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


@pytest.mark.parametrize("fault, state, words", [
    ("kill_after", "halted", "Printer halted. kill() called!"),
    ("thermal_runaway_after", "halted", "MAXTEMP"),
])
def test_kill_and_thermal_runaway_stop_safely_and_say_why(fault, state, words):
    lines = relief_job()
    sim, job, got, _ = run(UM2, lines, Faults(**{fault: 60}))
    try:
        assert got == state and words in job.reason, job.reason
        done = job_log(sim)
        if fault == "thermal_runaway_after":  # the UM2 still answers while "stopped": made safe, and said
            assert "the printer answered: heaters off" in job.reason and "check the thermistor" in job.reason
            assert job.resume_line is None  # a hardware fault: no resume
            done = done[: done.index("M104 S0", 55)]  # then the safe sequence
            left = iter(file_commands(lines))  # stopped, it ignored the moves still in its slots
            assert all(any(c == f for f in left) for c in done)
            done = done[:55]
        else:  # killed: nothing answers any more, and the reason says what to do
            assert "no longer answers" in job.reason and "switch the printer off" in job.reason, job.reason
        assert done == file_commands(lines)[: len(done)] and 55 <= len(done) < len(file_commands(lines))
        assert sim.firmware.hotend_target_c == 0 and sim.firmware.bed_target_c == 0
    finally:
        sim.stop()


def test_marlin2_thermal_runaway_message():
    sim, job, got, _ = run(M2, relief_job(), Faults(thermal_runaway_after=60))
    try:
        assert got == "halted" and "Thermal Runaway" in job.reason
        assert sim.firmware.hotend_target_c == 0 and sim.firmware.killed
    finally:
        sim.stop()


def test_reset_mid_print_offers_resume_and_resume_from_layer_completes():
    lines = relief_job(moves=200, per_layer=40)
    want = file_commands(lines)
    sim, job, state, events = run(UM2, lines, Faults(reset_after=120))
    try:
        assert state == "reset" and f"printer reset — offer resume at line {job.resume_line + 1}, layer " \
            f"{job.resume_layer + 1}" in job.reason  # counted from 1, as people read them
        assert job.resume_line == max(job.acked_index - job.control.unexecuted_margin_lines, 0)
        before = job_log(sim)
        assert before == want[: len(before)]
        n_before = len(sim.executed)
        layer = job.resume_layer
        start = job.job.layer_start(layer)
        job.resume_from(layer=layer)
        assert job.wait(WAIT_S) == "done", job.reason
        after = job_log_since(sim, n_before)
        # the resume sequence: heat, Z as it was, lift, home XY, wait for heat, back, then the file on
        assert "G28 X0 Y0" in after and "M109 S210" in after and "M190 S60" in after
        assert after[-(len(want) - start):] == want[start:]
        st = gcode.state_after(want[:start])
        first_job = [e for e in sim.executed[n_before:] if e.command == want[start]][0]
        prev = sim.executed[sim.executed.index(first_job) - 1].state
        assert (prev.x, prev.y, prev.z, prev.e) == pytest.approx((st.x, st.y, st.z, st.e))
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


def test_pause_parks_and_resume_restores_position():
    lines = relief_job(moves=240, heat=False)
    want = file_commands(lines)
    sim = Simulator(UM2, time_scale=200.0)  # ~10 ms a move: the pause lands mid-job
    path = sim.start()
    paused, reached = threading.Event(), threading.Event()

    def on_event(e):
        if isinstance(e, JobProgress) and e.line >= 100:
            reached.set()
        if isinstance(e, StateChanged) and e.state == "paused":
            paused.set()

    job = PrintJob(path, UM2, lines, on_event=on_event, timeout_s=1.0)
    try:
        job.start()
        assert reached.wait(WAIT_S)
        job.pause(park=True)
        assert paused.wait(WAIT_S), job.state
        fw = sim.firmware
        assert (fw.state.x, fw.state.y) == (1.0, 222.0)  # parked clear, back left
        k = next((i for i, (a, b) in enumerate(zip(job_log(sim), want)) if a != b), len(job_log(sim)))
        job.resume()
        assert job.wait(WAIT_S) == "done", job.reason
        log = job_log(sim)
        # the file up to the pause, the park and unpark moves, then the rest of the file, exactly
        assert log[:k] == want[:k]
        assert log[-(len(want) - k):] == want[k:]
        middle = log[k: len(log) - (len(want) - k)]
        assert middle[:2] == ["G91", "G1 E-4.5 F1500"] and "G1 X1 Y222 F9000" in middle and "M400" in middle
        # position just before the file goes on = where the file had left it
        first_after = [e for e in sim.executed if e.command == want[k]][-1]
        prev = sim.executed[sim.executed.index(first_after) - 1].state
        st = gcode.state_after(want[:k])
        assert (prev.x, prev.y, prev.z, prev.e, prev.f) == pytest.approx((st.x, st.y, st.z, st.e, st.f))
        assert (prev.absolute_xyz, prev.absolute_e) == (st.absolute_xyz, st.absolute_e)
    finally:
        job.cancel()
        job.wait(5)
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


# -- issue 19 end to end: never hung, never left hot, never claiming a stop that did not happen ------------


def test_a_printer_that_talks_but_never_acknowledges_is_given_up_on():
    """The other end of the pty answers `start` and M110, then only says `wait`, busy and
    temperatures: bytes arrive, nothing is acknowledged. The job gives up within its bound and
    says what to do, since the printer could not be made safe."""
    master, slave = pty.openpty()
    path = os.ttyname(slave)
    stop = threading.Event()

    def chatter():
        os.write(master, b"start\n")
        while not stop.wait(0.05):
            data = b""
            try:
                while True:
                    ready = __import__("select").select([master], [], [], 0)[0]
                    if not ready:
                        break
                    data += os.read(master, 4096)
            except OSError:
                return
            if b"M110 N0" in data:
                os.write(master, b"ok\n")
            os.write(master, b"wait\necho:busy: processing\n T:20.0 /0.0 B:20.0 /0.0 @:0 B@:0\n")

    talker = threading.Thread(target=chatter, daemon=True)
    talker.start()
    try:
        # no command that waits (M109, G28 ...): a printer in one may talk without an ok for up to
        # the protocol's wait_limit_s; this one has nothing to wait for
        lines = [c for c in relief_job(moves=5, heat=False) if c != "G28"]
        job = PrintJob(path, UM2, lines, timeout_s=0.2, max_timeouts=3, boot_wait_s=0.5, secure_wait_s=2.0)
        job.start()
        assert job.wait(WAIT_S) == "failed", job.reason
        assert "no reply from the printer" in job.reason and "switch the printer off" in job.reason, job.reason
        assert job.acked_index == -1
    finally:
        stop.set()
        talker.join(2)
        os.close(slave)
        os.close(master)


def test_a_line_the_printer_cuts_is_resent_ten_times_then_the_job_stops_and_makes_it_safe():
    """Marlin 2 cuts a line longer than its buffer (pre-flight refuses such a file; here it is
    streamed anyway): every try is a checksum error. The resends stop at 10, the reason names the
    line, and the printer, which still answers, gets its heaters off and the head lifted."""
    lines = relief_job(moves=30, heat=False)
    lines.insert(20, "M117 " + "0" * 115)
    sim, job, state, events = run(M2, lines)
    try:
        assert state == "failed", job.reason
        assert "rejected line" in job.reason and "11 times" in job.reason, job.reason
        assert "the printer answered: heaters off, head lifted 10 mm" in job.reason, job.reason
        assert job.protocol.stats.resends == 11
        assert sim.firmware.hotend_target_c == 0 and sim.firmware.bed_target_c == 0
        assert [s.state for s in events if isinstance(s, StateChanged)][-2:] == ["failing", "failed"]
    finally:
        sim.stop()


@pytest.mark.parametrize("profile, words", [(UM2, "has no M108"), (M2, "M108 sent")])
def test_cancel_during_heat_up_says_how_long_or_breaks_the_wait(profile, words):
    lines = [c for c in relief_job(moves=40) if c not in ("M104 S210", "M140 S60", "M190 S60")]  # M109 from cold
    sim = Simulator(profile, time_scale=20.0)
    sim.firmware.emergency_parser = True
    path = sim.start()
    events = []
    job = PrintJob(path, profile, lines, on_event=events.append, timeout_s=0.5)
    try:
        job.start()
        for _ in range(1000):
            if sim.firmware.blocked and sim.firmware.blocked[0] == "heat" and sim.firmware.hotend_c > 60:
                break
            threading.Event().wait(0.005)
        job.cancel()
        assert job.wait(WAIT_S) == "cancelled", job.reason
        said = next(e.reason for e in events if isinstance(e, StateChanged) and e.state == "cancelling")
        assert words in said, said
        assert sim.firmware.hotend_target_c == 0 and sim.firmware.bed_target_c == 0
        if profile is M2:
            assert sim.firmware.hotend_c < 200  # the wait was broken off before the target
        else:
            assert "about" in said and sim.firmware.hotend_c > 205  # it heated to the target first
    finally:
        sim.stop()


def test_an_emergency_stop_the_printer_never_reads_is_not_called_a_stop():
    """Marlin 2 without EMERGENCY_PARSER at real time: stuck in M109 it reads no M112."""
    lines = [c for c in relief_job(moves=40) if c not in ("M104 S210", "M140 S60", "M190 S60")]
    sim = Simulator(M2, time_scale=1.0)
    path = sim.start()
    job = PrintJob(path, M2, lines, timeout_s=0.5)
    try:
        job.start()
        for _ in range(1000):
            if sim.firmware.blocked and sim.firmware.blocked[0] == "heat":
                break
            threading.Event().wait(0.005)
        job.emergency_stop()
        assert job.wait(WAIT_S) == "stopped"
        assert "may still be heating" in job.reason and not sim.firmware.killed, job.reason
    finally:
        sim.stop()
