"""The job state machine on a virtual clock, paired with the simulated firmware (no pty, no sleep):
the whole fault matrix, every kind × both dialects × many seeds, and its transition table.

Expected positions come from how the test job was written (``known_job``), not from the host's
G-code reading (``printer.gcode``) nor the firmware's (``printer.simulator.Planned``)."""

import random

import pytest

import profiles
from printer import gcode
from printer.job import (ACTIVE, SECURING, TERMINAL, TRANSITIONS, Cancel, EmergencyStop, JobControl, JobProgress, Manual,
                         Pause, Resume, StateChanged)
from printer.simulator import Faults
from tests.link_pair import LinkPair

UM2 = profiles.load_printer("ultimaker2")
M2 = profiles.load_printer("ultimaker2", overrides={"link.dialect": "marlin2", "link.command_slots": 4})
PROFILES = {"um2": UM2, "marlin2": M2}
SEEDS = range(8)


def known_job(moves=120, per_layer=30, seed=0):
    """A relief-like job (heat, home, layers of extruding moves with a relative retraction at each
    layer change) and the position (x, y, z, e) after each of its commands, as written."""
    rng = random.Random(seed)
    lines, at = [], []
    x = y = z = e = 0.0

    def put(line):
        lines.append(line)
        if not line.startswith(";"):
            at.append((x, y, z, e))

    for line in (";FLAVOR:Marlin", "M140 S60", "M104 S210", "G28", "M190 S60", "M109 S210", "G92 E0", "G90", "M82"):
        put(line)
    for i in range(moves):
        if i % per_layer == 0:
            layer = i // per_layer
            put(f";LAYER:{layer}")
            put("G91")
            e -= 1.5
            put("G1 E-1.5 F1800")
            z = round(0.2 + 0.1 * layer, 2)
            put(f"G1 Z{0.2 + 0.1 * layer:.2f} F600" if layer == 0 else "G1 Z0.1 F600")
            e += 1.5
            put("G1 E1.5 F1800")
            put("G90")
        x, y = round(rng.uniform(20, 200), 2), round(rng.uniform(20, 200), 2)
        e = round(e + 0.04, 4)
        put(f"G1 X{x:.2f} Y{y:.2f} E{e:.4f} F3000")
    put("M104 S0")
    put("M140 S0")
    return lines, at


def file_commands(lines):
    return [jl.command for jl in gcode.read_job(lines).lines]


def numbered_job_entries(executed):
    """What ran as numbered lines, without the protocol's M110/M105 and the job's final M400."""
    log = [e for e in executed if e.line_number is not None and not e.command.startswith(("M110", "M105"))]
    return log[:-1] if log and log[-1].command == "M400" else log


def numbered_job_log(executed):
    return [e.command for e in numbered_job_entries(executed)]


def position(planned):
    return (planned.x, planned.y, planned.z, planned.e)


def run_pair(dialect, faults, lines, **kw):
    pair = LinkPair(PROFILES[dialect], lines, faults, **kw)
    pair.open()
    return pair, pair.run()


RATE_FAULTS = {
    "corrupt": dict(corrupt_byte_rate=0.004),
    "corrupt replies": dict(corrupt_reply_rate=0.02),
    "dropped ok": dict(drop_ok_rate=0.05),
    "spurious resend": dict(spurious_resend_rate=0.05),
    "duplicated resend": dict(duplicate_resend_rate=1.0, corrupt_byte_rate=0.003),
    "everything at once": dict(corrupt_byte_rate=0.002, corrupt_reply_rate=0.005, drop_ok_rate=0.01,
                               spurious_resend_rate=0.01, duplicate_resend_rate=0.3),
}


@pytest.mark.parametrize("dialect", ["um2", "marlin2"])
@pytest.mark.parametrize("kind", list(RATE_FAULTS))
def test_rate_faults_every_line_once_in_order(kind, dialect):
    for seed in SEEDS:
        lines, at = known_job(seed=seed)
        pair, state = run_pair(dialect, Faults(seed=seed, **RATE_FAULTS[kind]), lines)
        assert state == "done", (seed, pair.control.reason)
        assert numbered_job_log(pair.executed) == file_commands(lines), seed
        # Marlin 2 runs the tail of a line its buffer flush cut (it lost its N) before the host falls
        # back to one line in flight; the UM2 drops such a tail for its `*`
        tails = [e.command for e in pair.executed if e.line_number is None]
        assert len(tails) <= (1 if dialect == "marlin2" else 0), (seed, tails)
        assert position(pair.firmware.state) == pytest.approx(at[-1]), seed


def test_marlin_20x_resend_without_ok_many_seeds():
    for seed in SEEDS:
        lines, at = known_job(seed=seed)
        pair, state = run_pair("marlin2", Faults(seed=seed, corrupt_byte_rate=0.004), lines, marlin_resend_ok=False)
        assert state == "done", (seed, pair.control.reason)
        assert numbered_job_log(pair.executed) == file_commands(lines), seed
        assert pair.control.protocol.single_line


@pytest.mark.parametrize("dialect", ["um2", "marlin2"])
@pytest.mark.parametrize("kind", ["reset", "disconnect"])
def test_reset_or_disconnect_then_resume_from_the_offered_layer(kind, dialect):
    for seed in SEEDS:
        lines, at = known_job(seed=seed)
        want = file_commands(lines)
        after = 40 + 9 * seed
        pair, state = run_pair(dialect, Faults(seed=seed, **{f"{kind}_after": after}), lines)
        assert state == ("reset" if kind == "reset" else "disconnected"), (seed, pair.control.reason)
        ctl = pair.control
        # the first line the printer may not have run, within its layer (not the layer's start)
        assert ctl.resume_line == max(ctl.acked_index - ctl.unexecuted_margin_lines, 0)
        assert max(ctl.file.lines[ctl.resume_line].layer, 0) == ctl.resume_layer
        ran = numbered_job_log(pair.executed)
        assert ran == want[: len(ran)] and len(ran) >= after - 12
        n_before = len(pair.executed)
        start = ctl.resume_line
        pair.resume_from()
        assert pair.run() == "done", (seed, ctl.reason)
        tail = [e.command for e in pair.executed[n_before:] if e.line_number is not None]
        assert "G28 X0 Y0" in tail and "M109 S210" in tail and "M190 S60" in tail
        assert numbered_job_log(pair.executed[n_before:])[-(len(want) - start):] == want[start:]
        first = pair.executed.index(numbered_job_entries(pair.executed)[-(len(want) - start)])
        before = pair.executed[first - 1].state
        assert position(before) == pytest.approx(at[start - 1]), seed
        modes = [c for c in want[:start] if c in ("G90", "G91")]  # the file's mode there (it may be mid-layer)
        assert before.absolute_xyz == (modes[-1] == "G90"), seed
        assert position(pair.firmware.state) == pytest.approx(at[-1]), seed


@pytest.mark.parametrize("dialect", ["um2", "marlin2"])
@pytest.mark.parametrize("kind, words", [("kill", "kill() called"), ("thermal_runaway", None)])
def test_kill_and_thermal_runaway_halt_the_job(kind, words, dialect):
    """The printer stopped itself. One that still answers (the UM2 while "stopped") gets heaters off
    and the lift, and the reason says what happened; a killed Marlin answers nothing, and the reason
    says what to do. A heater fault offers no resume and says what to check."""
    words = words or ("MAXTEMP" if dialect == "um2" else "Thermal Runaway")
    answers = dialect == "um2" and kind == "thermal_runaway"
    for seed in SEEDS:
        lines, _ = known_job(seed=seed)
        after = 30 + 11 * seed
        pair, state = run_pair(dialect, Faults(seed=seed, corrupt_byte_rate=0.002, **{f"{kind}_after": after}), lines)
        reason = pair.control.reason
        assert state == "halted" and words in reason, (seed, reason)
        states = [e.state for e in pair.events if isinstance(e, StateChanged)]
        assert states[-2:] == ["halting", "halted"]
        ran = numbered_job_log(pair.executed)
        safe = ["M104 S0", "M140 S0", "G91", "G90"]  # and "G1 Z10 F900", which a stopped UM2 ignores
        if answers:
            assert ran[-len(safe):] == safe, seed  # the safe sequence ran, after the job's lines
            ran = ran[:-len(safe)]
            assert "the printer answered: heaters off" in reason and "ignores moves" in reason, reason
            left = iter(file_commands(lines))  # stopped, it skipped the job's moves still in its slots
            assert all(any(c == f for f in left) for c in ran), seed
        else:
            assert "no longer answers" in reason and "switch the printer off" in reason, reason
            assert ran == file_commands(lines)[: len(ran)]
        assert len(ran) < len(file_commands(lines))
        assert len(pair.executed) >= after
        assert pair.firmware.hotend_target_c == 0
        if kind == "thermal_runaway":
            assert pair.control.resume_line is None and "check the thermistor" in reason
        else:
            assert pair.control.resume_line is not None


def test_a_misread_halt_on_a_live_printer_turns_the_heaters_off_and_lifts_the_head():
    """The printer did not stop: an Error the host takes for a halt (here a reply the firmware
    prints as it goes on). A stopped job on a printer that still answers makes it safe and says so."""
    lines, _ = known_job(moves=120)
    for dialect in ("um2", "marlin2"):
        pair = LinkPair(PROFILES[dialect], lines)
        pair.open()
        pair.run(until=lambda p: p.control.acked_index >= 40)
        z = pair.firmware.state.z
        pair.firmware._say("Error:MINTEMP triggered, system stopped! Heater_ID: bed")  # and it goes on
        assert pair.run() == "halted"
        reason = pair.control.reason
        assert "the printer answered: heaters off, head lifted 10 mm" in reason, reason
        assert pair.firmware.hotend_target_c == 0 and pair.firmware.bed_target_c == 0
        assert pair.firmware.state.z == pytest.approx(z + 10)


# -- job control on the virtual clock ---------------------------------------------------------------


@pytest.mark.parametrize("dialect", ["um2", "marlin2"])
def test_pause_park_resume_cancel(dialect):
    lines, at = known_job(moves=200, seed=1)
    want = file_commands(lines)
    pair = LinkPair(PROFILES[dialect], lines)
    pair.open()
    pair.run(until=lambda p: p.control.acked_index >= 80)
    pair.command(Pause(park=True))
    assert pair.run(until=lambda p: p.control.state == "paused") == "paused"
    assert (pair.firmware.state.x, pair.firmware.state.y) == (1.0, 222.0)  # back left, clear of the part
    log = numbered_job_log(pair.executed)
    k = next((i for i, (a, b) in enumerate(zip(log, want)) if a != b), len(log))  # where the park began
    assert log[k:k + 3] == ["G91", "M83", "G1 E-4.5 F1500"] and "G1 X1 Y222 F9000" in log[k:]
    pair.command(Pause(park=True))  # no row for it: ignored
    pair.command(Resume())
    pair.run(until=lambda p: p.control.acked_index >= k + 20)
    parked_at = max(i for i, e in enumerate(pair.executed) if e.command == "G1 X1 Y222 F9000")
    first = next(i for i in range(parked_at, len(pair.executed)) if pair.executed[i].command == want[k])
    assert position(pair.executed[first - 1].state) == pytest.approx(at[k - 1])
    assert numbered_job_log(pair.executed[first:]) == want[k: k + len(numbered_job_log(pair.executed[first:]))]
    pair.command(Cancel())
    assert pair.run() == "cancelled"
    assert pair.firmware.hotend_target_c == 0 and pair.firmware.bed_target_c == 0
    assert [e.command for e in pair.executed][-7:] == ["M104 S0", "M140 S0", "M107", "G91", "G1 Z10 F900", "G90", "M84"]


@pytest.mark.parametrize("dialect, said", [("marlin2", "kill() called"), ("um2", "restarted")])
def test_emergency_stop_halts_or_resets_the_board(dialect, said):
    lines, _ = known_job(moves=200)
    pair = LinkPair(PROFILES[dialect], lines)
    pair.open()
    pair.run(until=lambda p: p.control.acked_index >= 40)
    pair.command(EmergencyStop())
    assert pair.run() == "stopped"
    assert "M112" in pair.control.reason and said in pair.control.reason, pair.control.reason
    assert pair.firmware.hotend_target_c == 0


def test_manual_lines_go_in_order_and_progress_is_monotonic():
    lines, _ = known_job(moves=60)
    pair = LinkPair(UM2, lines)
    pair.open()
    pair.run(until=lambda p: p.control.acked_index >= 20)
    pair.command(Manual("M117 hello ; a comment"))
    assert pair.run() == "done"
    assert "M117 hello" in [e.command for e in pair.executed]
    progress = [e.line for e in pair.events if isinstance(e, JobProgress)]
    assert progress == sorted(progress) and progress[-1] == len(file_commands(lines))
    states = [e.state for e in pair.events if isinstance(e, StateChanged)]
    assert states == ["connecting", "printing", "done"]


def test_a_board_that_never_says_start_is_printed_to_after_the_boot_wait():
    lines, _ = known_job(moves=10)
    pair = LinkPair(UM2, lines, boot_wait_s=0.5)
    pair.open()
    pair.firmware.booting_until = None  # no reset on open: no `start` will come
    assert pair.run() == "done"


def test_cancel_and_estop_while_connecting():
    for command, state in ((Cancel(), "cancelled"), (EmergencyStop(), "stopped")):
        control = JobControl(gcode.read_job(["G28"]), UM2)
        control.open("port", 0.0)
        events = control.command(command, 0.1)
        assert [(e.state, e.reason) for e in events] == [(state, "before the job started")]


def test_the_table():
    states = {s for s, _ in TRANSITIONS} | {t for t, _ in TRANSITIONS.values()}
    assert states == {"new", "connecting", "stopping", *ACTIVE, *SECURING, *TERMINAL}
    for (state, what), (target, action) in TRANSITIONS.items():
        assert callable(getattr(JobControl, action)), action
    for state in TERMINAL:  # an ended job only opens again
        assert [w for s, w in TRANSITIONS if s == state] == ["open"]
    for state in ACTIVE:  # whatever the job is doing, the printer can still stop it
        for what in ("estop", "printer reset", "printer halted", "link lost", "port lost"):
            assert (state, what) in TRANSITIONS


def test_resume_point_comes_from_the_profile():
    job = gcode.read_job(known_job(moves=120)[0])
    for slots, blocks in ((8, 16), (4, 32)):
        overrides = {"link.command_slots": slots, "link.planner_blocks": blocks}
        profile = profiles.load_printer("ultimaker2", overrides=overrides)
        control = JobControl(job, profile)
        assert control.unexecuted_margin_lines == slots + blocks
        control.acked_index = 100
        line, layer = control.resume_point()
        assert line == 100 - slots - blocks and job.lines[line].layer == layer


# -- issue 19: stops that make the printer safe, and say only what happened ------------------------------


def heating(command):
    return lambda p: p.firmware.blocked is not None and p.firmware.blocked[0] == "heat" \
        and p.firmware.blocked[1][1] == command


@pytest.mark.parametrize("dialect, parser", [("marlin2", True), ("marlin2", False), ("um2", False)])
def test_cancel_during_heat_up(dialect, parser):
    """Marlin 2 with EMERGENCY_PARSER breaks off M109 on M108; without it (and on the UM2, which
    has no M108) the cancel waits for the target, and says about how long, here within 40 %."""
    lines = [c for c in known_job(moves=60)[0] if c not in ("M104 S210", "M140 S60", "M190 S60")]  # M109 from cold
    pair = LinkPair(PROFILES[dialect], lines)
    pair.firmware.emergency_parser = parser
    pair.open()
    pair.run(until=lambda p: heating("M109 S210")(p) and p.firmware.hotend_c > 80)  # reports: a rate to go by
    cancelled_s = pair.now_s
    pair.command(Cancel())
    reason = next(e.reason for e in pair.events if isinstance(e, StateChanged) and e.state == "cancelling")
    assert pair.run() == "cancelled"
    took_s = pair.now_s - cancelled_s
    assert pair.firmware.hotend_target_c == 0 and pair.firmware.bed_target_c == 0
    assert "M108" in reason and "M109 S210" in reason, reason
    if parser:
        assert took_s < 0.5 and pair.firmware.hotend_c < 150, took_s
    else:
        said_s = float(reason.split("about ")[1].split(" s")[0])
        heat_s = next(e.t_s for e in pair.executed if e.command == "M104 S0") - cancelled_s
        assert said_s == pytest.approx(heat_s, rel=0.4), (said_s, heat_s, reason)


def test_an_emergency_stop_the_printer_never_read_says_it_may_still_be_heating():
    """Marlin 2 without EMERGENCY_PARSER reads no serial while M109 waits: M112 stays unread and
    the printer keeps reporting. The job must not say it stopped."""
    lines = [c for c in known_job(moves=60)[0] if c not in ("M104 S210", "M140 S60", "M190 S60")]  # M109 from cold
    pair = LinkPair(M2, lines, time_scale=1.0)  # at real time, as the issue saw it
    pair.open()
    pair.run(until=heating("M109 S210"))
    pair.command(EmergencyStop())
    assert pair.run() == "stopped"
    reason = pair.control.reason
    assert "may still be heating" in reason and "switch it off" in reason, reason
    assert not pair.firmware.killed and pair.firmware.hotend_target_c == 210  # it was indeed still heating


def test_an_emergency_stop_read_at_once_says_the_printer_halted():
    lines, _ = known_job(moves=60)
    pair = LinkPair(M2, lines)
    pair.firmware.emergency_parser = True
    pair.open()
    pair.run(until=heating("M109 S210"))
    pair.command(EmergencyStop())
    assert pair.run() == "stopped"
    assert "kill() called" in pair.control.reason and "may still" not in pair.control.reason
    assert pair.firmware.killed


def long_line_job():
    lines, _ = known_job(moves=40)
    lines.insert(20, "M117 " + "0" * 115)  # pre-flight refuses it: streamed anyway here
    return lines


def test_a_line_rejected_every_time_stops_after_ten_resends_and_makes_the_printer_safe():
    pair = LinkPair(M2, long_line_job())
    pair.open()
    assert pair.run(max_s=600) == "failed"
    reason = pair.control.reason
    assert "rejected line" in reason and "M117 000" in reason and "11 times" in reason, reason
    assert "the printer answered: heaters off, head lifted 10 mm" in reason, reason
    assert pair.control.protocol.stats.resends == 11
    assert pair.firmware.hotend_target_c == 0 and pair.firmware.bed_target_c == 0


def test_cancel_ends_a_resend_storm():
    """Ctrl-C is a Cancel: it must end the job whatever the link is doing."""
    pair = LinkPair(M2, long_line_job())
    pair.open()
    pair.run(until=lambda p: p.control.protocol.stats.resends >= 3)
    pair.command(Cancel())
    assert pair.run(max_s=600) == "cancelled"
    assert pair.control.protocol.stats.resends < 11
    assert pair.firmware.hotend_target_c == 0 and pair.firmware.bed_target_c == 0


@pytest.mark.parametrize("dialect", ["um2", "marlin2"])
def test_a_long_heating_wait_is_not_taken_for_a_hang(dialect):
    """At real time, M109 from cold takes a minute with no ok; the UM2 acknowledges the moves behind
    it on receipt (those oks are credited to the M109), so the wait is known by what was sent, and its
    reports (one a second) count as progress. With a 2.5 s reply timeout and 3 probes, it ends done."""
    lines = [";FLAVOR:Marlin", "G28", "M109 S210"] + [f"G1 X{10 + i} Y10 F3000" for i in range(12)] + ["M104 S0"]
    pair = LinkPair(PROFILES[dialect], lines, time_scale=1.0, timeout_s=2.5, max_timeouts=3)
    pair.open()
    assert pair.run(max_s=3600) == "done", pair.control.reason
    m109 = next(e.t_s for e in pair.executed if e.command == "M109 S210")
    after = next(e.t_s for e in pair.executed if e.command == "G1 X10 Y10 F3000")
    assert after - m109 > 30  # it did wait that long
