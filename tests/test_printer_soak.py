"""Soak: many print jobs on the virtual clock (``tests.link_pair``) under a random mix of every fault
the simulated printer has, both dialects and three wordings of its line errors. Bounded: the
simulated printing (the printer's own clock) adds up to well over 10 minutes, in a few seconds of
wall time.

Each run ends done, or halted with the heaters off; it never hangs (``LinkPair.run`` raises past
its virtual bound); within each session every job line the printer runs, runs once and in order
(the session's numbered log is the resume sequence, then the file from the resume point on); and a
resume after a reset or a disconnect skips nothing and lays again at most the lines the printer can
hold unexecuted."""

import random

import pytest

from printer.simulator import ERROR_WORDINGS, Faults
from tests.link_pair import LinkPair
from tests.test_printer_job import PROFILES, file_commands, known_job

RUNS = 48
MAX_RESUMES = 3
SAFE = ("M104 S0", "M140 S0", "G91", "G90")  # the safe sequence after a halt (and its lift)


ONCE = (None, "reset", "disconnect", "kill", "thermal_runaway", "open_sensor", "broken_endstop")
STATES = ("open_sensor", "broken_endstop")  # faults there from the start, not after N commands


def random_faults(rng: random.Random, moves: int, once) -> Faults:
    """Each rate fault on or off at random, and the once-only fault ``once`` somewhere in the job."""
    def maybe(rate):
        return rate * rng.random() if rng.random() < 0.5 else 0.0

    after = {once: True} if once in STATES else {f"{once}_after": rng.randint(15, moves)} if once else {}
    return Faults(seed=rng.randrange(1 << 30), corrupt_byte_rate=maybe(0.004), corrupt_reply_rate=maybe(0.01),
                  drop_ok_rate=maybe(0.03), spurious_resend_rate=maybe(0.03), duplicate_resend_rate=maybe(0.5),
                  **after)


def plan(run: int):
    """The run's printer and job: dialect, error wording, faults, EMERGENCY_PARSER, moves."""
    rng = random.Random(1000 + run)
    dialect = ("um2", "marlin2")[run % 2]
    wording = sorted(ERROR_WORDINGS)[(run // 2) % 3]
    moves = rng.randint(80, 200)
    faults = random_faults(rng, moves, ONCE[(run // 2) % len(ONCE)])  # each dialect meets each in turn
    return dialect, wording, faults, rng.random() < 0.5, moves


def test_the_soak_mix_has_every_fault_in_both_dialects_and_every_wording():
    plans = [plan(run) for run in range(RUNS)]
    for dialect in ("um2", "marlin2"):
        mine = [p for p in plans if p[0] == dialect]
        assert {p[1] for p in mine} == set(ERROR_WORDINGS)
        for once in ("reset_after", "disconnect_after", "kill_after", "thermal_runaway_after") + STATES:
            assert sum(getattr(p[2], once) not in (None, False) for p in mine) >= 2, (dialect, once)
        for rate in ("corrupt_byte_rate", "corrupt_reply_rate", "drop_ok_rate", "spurious_resend_rate",
                     "duplicate_resend_rate"):
            assert sum(getattr(p[2], rate) > 0 for p in mine) >= 6, (dialect, rate)


def session_log(executed):
    """What a session ran as numbered lines, without the protocol's M110/M105 and the final M400."""
    log = [e.command for e in executed if e.line_number is not None and not e.command.startswith(("M110", "M105"))]
    return log[:-1] if log and log[-1] == "M400" else log


def check_session(pair, executed, want, start, prelude, halted):
    """The session ran its resume sequence, then want[start:end] once each in order: returns end."""
    log = session_log(executed)
    assert log[: len(prelude)] == prelude
    log = log[len(prelude):]
    if halted:  # the safe sequence went after the job's lines; a stopped UM2 skips moves meanwhile
        cut = max((i for i in range(len(log)) if log[i] == "M104 S0" and log[i + 1: i + 2] == ["M140 S0"]),
                  default=len(log))
        log = log[:cut]
        if pair.firmware.stopped:
            left = iter(want[start:])
            assert all(any(c == f for f in left) for c in log)
            return start + len(log)
    assert log == want[start: start + len(log)]
    return start + len(log)


@pytest.mark.parametrize("chunk", range(4))
def test_soak_every_fault_both_dialects_three_wordings(chunk):
    printed_s = 0.0
    endings = {}
    for run in range(chunk, RUNS, 4):
        dialect, wording, faults, parser, moves = plan(run)
        lines, at = known_job(moves=moves, seed=run)
        want = file_commands(lines)
        pair = LinkPair(PROFILES[dialect], lines, faults, time_scale=5.0)
        pair.firmware.error_wording = wording
        pair.firmware.emergency_parser = parser
        margin = pair.control.unexecuted_margin_lines
        what = (run, dialect, wording, faults)
        start, prelude, resumes, n0 = 0, [], 0, 0
        pair.open()
        while True:
            state = pair.run(max_s=pair.now_s + 3600.0)
            end = check_session(pair, pair.executed[n0:], want, start, prelude, state == "halted")
            if state not in ("reset", "disconnected") or resumes == MAX_RESUMES:
                break
            resumes += 1
            ctl = pair.control
            start = ctl.resume_from()
            assert start <= end and end - start <= 2 * margin, (what, start, end)  # no gap, bounded overlap
            prelude = list(ctl._prelude)
            n0 = len(pair.executed)
            pair.open(start)
        endings[state] = endings.get(state, 0) + 1
        assert state in ("done", "halted"), (what, state, pair.control.reason)
        if state == "done":
            assert end == len(want), what
            assert (pair.firmware.state.x, pair.firmware.state.y, pair.firmware.state.z, pair.firmware.state.e) \
                == pytest.approx(at[-1]), what
        else:
            assert pair.firmware.hotend_target_c == 0 and pair.firmware.bed_target_c == 0, what
            assert "heaters" in pair.control.reason, (what, pair.control.reason)
        printed_s += pair.now_s * pair.firmware.time_scale
    assert printed_s >= 600.0 / 4, printed_s  # the four chunks: over 10 minutes of the printer's time
    assert endings.get("done", 0) >= 3, endings
    print(f"soak chunk {chunk}: {printed_s:.0f} s of the printer's time, endings {endings}")
