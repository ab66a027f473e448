"""The sans-I/O host protocol on scripted exchanges (both dialects) and on arbitrary bytes."""

import re

from hypothesis import given, settings
from hypothesis import strategies as st

from printer import protocol as P
from printer.protocol import Protocol, frame

FRAME = re.compile(rb"^N(-?\d+) (.*)\*(\d+)$")


def sent_lines(data: bytes):
    """[(n, command)] of framed lines, checking every checksum on the way."""
    out = []
    for raw in data.split(b"\n"):
        if not raw:
            continue
        m = FRAME.match(raw)
        assert m, raw
        prefix = raw[: raw.rindex(b"*")]
        cs = 0
        for b in prefix:
            cs ^= b
        assert int(m.group(3)) == cs, raw
        out.append((int(m.group(1)), m.group(2).decode()))
    return out


def started(commands, **kw):
    p = Protocol(128, 8, **kw)
    p.begin(0.0)
    for i, c in enumerate(commands):
        p.queue(c, i)
    return p


def test_frame_checksum_is_xor_of_prefix():
    assert frame(1, "G28") == b"N1 G28*18\n"  # 'N'^'1'^' '^'G'^'2'^'8' = 18
    assert sent_lines(frame(-1, "M110 N-1")) == [(-1, "M110 N-1")]


def test_begin_renumbers_then_window_respects_rx_buffer_and_slots():
    p = started([f"G1 X{i}.123 Y{i}.456 E{i}.78901" for i in range(40)])
    data = p.data_to_send(0.0)
    lines = sent_lines(data)
    assert lines[0] == (0, "M110 N0")
    assert [n for n, _ in lines[1:]] == list(range(1, len(lines)))
    assert len(data) <= 127 and p.in_flight_bytes == len(data)
    assert p.data_to_send(0.0) == b""  # full: nothing more until an ok
    p.receive_data(b"ok\nok\n", 0.01)  # M110's and line 1's
    more = sent_lines(p.data_to_send(0.01))
    assert more and more[0][0] == lines[-1][0] + 1
    assert p.in_flight_bytes <= 127


def test_slots_limit_short_lines():
    p = started(["M400"] * 30, )
    lines = sent_lines(p.data_to_send(0.0))
    assert len(lines) == 8  # M110 + 7: never more lines in flight than command slots


def test_single_line_fallback_mode():
    p = started(["G1 X1", "G1 X2", "G1 X3"], max_in_flight=1)
    assert sent_lines(p.data_to_send(0.0)) == [(0, "M110 N0")]
    p.receive_data(b"ok\n", 0.0)
    assert sent_lines(p.data_to_send(0.0)) == [(1, "G1 X1")]


def _um2_resend_exchange(with_ok: bool):
    p = started([f"G1 X{i}" for i in range(1, 9)])
    first = sent_lines(p.data_to_send(0.0))
    assert [n for n, _ in first] == list(range(0, 8))  # M110 + 7 lines: 8 slots
    ok = b"ok\n" if with_ok else b""
    # line 3 corrupted: error + resend (+ ok); lines 4.. behind it repeat the request
    reply = b"ok\nok\nok\nError:checksum mismatch, Last Line: 2\nResend: 3\n" + ok
    reply += b"Error:Line Number is not Last Line Number+1, Last Line: 2\nResend: 3\n" + ok
    events = p.receive_data(reply, 0.001)
    resends = [e for e in events if isinstance(e, P.ResendRequested)]
    assert [(e.line_number, e.ignored) for e in resends] == [(3, False), (3, True)]
    return p, events


def test_resend_with_ok_resends_once_after_the_lines_behind_have_drained():
    p, _ = _um2_resend_exchange(with_ok=True)
    assert p.data_to_send(0.002) == b""  # hold: lines 5..8 may still be flushed or rejected
    for _ in range(3):  # lines 4..7 were behind line 3: one repeat came already, three more
        p.receive_data(b"Error:Line Number is not Last Line Number+1, Last Line: 2\nResend: 3\nok\n", 0.003)
    again = sent_lines(p.data_to_send(0.004))
    assert [n for n, _ in again] == [3, 4, 5, 6, 7, 8][: len(again)] and again[0] == (3, "G1 X3")
    assert p.stats.resends == 1 and p.stats.ignored_resends == 4


def test_resend_without_ok_marlin_20x():
    p, _ = _um2_resend_exchange(with_ok=False)
    again = sent_lines(p.data_to_send(1.0))  # after the hold
    assert again[0] == (3, "G1 X3")
    # the ok after Resend was not sent: the window must not think lines 1-2 are still in flight
    p.receive_data(b"ok\n" * len(again), 1.01)
    assert p.in_flight == 0 or p.in_flight_bytes <= 127


def test_ok_after_marlin2_ran_our_line_without_its_n_acknowledges_nothing():
    # Line 2 arrived as "L2 G1 X2*.." (its N corrupted): Marlin 2 runs it as an unknown unnumbered
    # command and says ok; line 3 is then rejected and the printer asks for line 2.
    p = started(["G1 X1", "G1 X2", "G1 X3"], resend_ok=True)
    assert [n for n, _ in sent_lines(p.data_to_send(0.0))] == [0, 1, 2, 3]
    reply = b'ok\nok\necho:Unknown command: "L2 G1 X2*81"\nok\n'
    reply += b"Error:Line Number is not Last Line Number+1, Last Line: 1\nResend: 2\nok\n"
    events = p.receive_data(reply, 0.001)
    assert [e.line_number for e in events if isinstance(e, P.Acked)] == [1]  # not line 2
    assert [n for n, _ in sent_lines(p.data_to_send(1.0))] == [2, 3]
    # an unknown command of the file itself (numbered, no N lost) is acknowledged as usual
    q = started(["M9999"], resend_ok=True)
    q.data_to_send(0.0)
    events = q.receive_data(b'ok\necho:Unknown command: "M9999"\nok\n', 0.001)
    assert [e.line_number for e in events if isinstance(e, P.Acked)] == [1]


def test_a_line_dropped_for_its_lost_n_is_probed_at_once():
    # UM2: line 2 lost its N and is dropped with neither Resend nor ok; Marlin 2: it ran as an
    # unknown command. Either way nothing more will come about it: probe now, not after timeout_s.
    for reply in (b"ok\nok\nError:No Line Number with checksum, Last Line: 1\n",
                  b'ok\nok\necho:Unknown command: "F2 G1 X2*81"\nok\n'):
        p = started(["G1 X1", "G1 X2"], max_in_flight=2, timeout_s=5.0, resend_ok=True)
        assert [n for n, _ in sent_lines(p.data_to_send(0.0))] == [0, 1]
        p.receive_data(b"ok\n", 0.001)
        assert [n for n, _ in sent_lines(p.data_to_send(0.001))] == [2]
        p.receive_data(reply[3:], 0.002)
        assert sent_lines(p.data_to_send(0.003)) == [(3, "M105")], reply


def test_an_error_about_a_line_already_sent_again_rewinds_again():
    # Line 2 is rejected with line 3 behind it; line 3 never arrives (no repeat), so the hold ends
    # by time. The retransmitted line 2 is corrupted too: that error must not pass for the repeat.
    p = started(["G1 X1", "G1 X2", "G1 X3"], resend_ok=True)
    p.data_to_send(0.0)
    p.receive_data(b"ok\nok\nError:checksum mismatch, Last Line: 1\nResend: 2\nok\n", 0.001)
    assert [n for n, _ in sent_lines(p.data_to_send(1.0))] == [2, 3]
    events = p.receive_data(b"Error:checksum mismatch, Last Line: 1\nResend: 2\nok\n", 1.001)
    assert [(e.line_number, e.ignored) for e in events if isinstance(e, P.ResendRequested)] == [(2, False)]
    assert [n for n, _ in sent_lines(p.data_to_send(2.0))] == [2, 3]


def test_spurious_resend_for_next_line_is_ignored():
    p = started(["G1 X1"])
    p.data_to_send(0.0)
    p.receive_data(b"ok\nok\n", 0.0)
    events = p.receive_data(b"Resend: 2\nok\n", 0.0)
    assert [e.ignored for e in events if isinstance(e, P.ResendRequested)] == [True]
    assert p.data_to_send(0.1) == b""


def test_resend_for_line_beyond_renumbers():
    p = started(["G1 X1"])
    p.data_to_send(0.0)
    p.receive_data(b"ok\nok\n", 0.0)
    p.receive_data(b"Resend: 50\n", 0.0)  # the printer missed our M110: it expects 50
    assert sent_lines(p.data_to_send(0.0)) == [(1, "M110 N1")]


def test_advanced_ok_frees_up_to_its_line():
    p = started([f"G1 X{i}" for i in range(1, 6)])
    p.data_to_send(0.0)
    events = p.receive_data(b"ok N3 P15 B3\n", 0.0)
    assert [e.line_number for e in events if isinstance(e, P.Acked)] == [1, 2, 3]


def test_temperatures_both_dialects_and_m109_lines():
    p = started([])
    parse = lambda b: [e for e in p.receive_data(b, 0.0) if isinstance(e, P.Temperatures)]
    assert parse(b"ok T:210.0 /210.0 B:60.0 /60.0 @:64 B@:127\n") == [P.Temperatures(210.0, 210.0, 60.0, 60.0)]
    assert parse(b" T:180.31 /210.00 B:60.02 /60.00 @:127 B@:30 W:?\n") == [P.Temperatures(180.31, 210.0, 60.02, 60.0)]
    assert parse(b"T:180.3 E:0 W:?\n") == [P.Temperatures(180.3, None, None, None)]
    assert parse(b"T:210.00 E:0 B:58.2\n") == [P.Temperatures(210.0, None, 58.2, None)]


def test_m114_both_dialects():
    p = started([])
    for line in (b"X:1.00Y:2.50Z:0.30E:4.00 Count X: 1.00Y:2.50Z:0.30\n", b"X:1.00 Y:2.50 Z:0.30 E:4.00 Count X:80 Y:200 Z:60\n"):
        assert [e for e in p.receive_data(line, 0.0) if isinstance(e, P.Position)] == [P.Position(1.0, 2.5, 0.3, 4.0)]


def test_start_means_reset_and_stops_sending():
    p = started(["G1 X1", "G1 X2"])
    p.data_to_send(0.0)
    events = p.receive_data(b"start\necho: External Reset\n", 0.0)
    assert any(isinstance(e, P.PrinterReset) for e in events)
    p.queue("G1 X3")
    assert p.data_to_send(0.0) == b""


def test_halted_and_um2_maxtemp_stop_the_job():
    p = started(["G1 X1"])
    events = p.receive_data(b"Error:Printer halted. kill() called!\n", 0.0)
    assert [e.text for e in events if isinstance(e, P.PrinterHalted)] == ["Error:Printer halted. kill() called!"]
    p = started(["G1 X1"])
    p.data_to_send(0.0)
    events = p.receive_data(b"Error:0\n: Extruder switched off. MAXTEMP triggered !\n", 0.0)
    assert [e.text for e in events if isinstance(e, P.PrinterHalted)] == ["Error:0: Extruder switched off. MAXTEMP triggered !"]
    assert p.data_to_send(0.0) == b""


def test_busy_and_wait_and_garbage_are_tolerated():
    p = started(["G1 X1"])
    p.data_to_send(0.0)
    events = p.receive_data(b"echo:busy: processing\n\xff\xfe\x80ok\nwait\n", 0.0)
    assert any(isinstance(e, P.Busy) for e in events)
    assert any(isinstance(e, P.Garbage) for e in events)
    # 'wait' while we think lines are pending: a probe M105 resynchronises
    assert [c for _, c in sent_lines(p.data_to_send(0.0))] == ["M105"]


def test_timeout_probes_then_gives_up():
    p = started(["G1 X1"], timeout_s=1.0, max_timeouts=3)
    p.data_to_send(0.0)
    kinds = []
    t = 0.0
    for _ in range(10):
        t += 1.01
        events = p.tick(t)
        kinds += [type(e).__name__ for e in events]
        data = p.data_to_send(t)
        if events and isinstance(events[0], P.Timeout):
            assert [c for _, c in sent_lines(data)] == ["M105"]
    assert kinds == ["Timeout", "Timeout", "Timeout", "LinkLost"]
    assert p.state == "lost"


def test_timeout_recovers_lost_ok():
    p = started(["G1 X1", "G1 X2"], timeout_s=0.5, max_in_flight=1)
    p.data_to_send(0.0)
    p.receive_data(b"ok\n", 0.0)
    assert sent_lines(p.data_to_send(0.0)) == [(1, "G1 X1")]
    # its ok is lost: the probe's reply resynchronises and the job goes on
    assert isinstance(p.tick(0.6)[0], P.Timeout)
    assert [c for _, c in sent_lines(p.data_to_send(0.6))] == ["M105"]
    p.receive_data(b"ok T:20.0 /0.0 B:20.0 /0.0 @:0 B@:0\n", 0.61)
    assert sent_lines(p.data_to_send(0.61)) == [(3, "G1 X2")]


REPLIES = st.sampled_from([
    b"ok\n", b"ok T:20.0 /0.0 B:20.0 /0.0 @:0 B@:0\n", b"ok N4 P15 B3\n", b"start\n", b"wait\n",
    b"Error:checksum mismatch, Last Line: 2\n", b"Error:Line Number is not Last Line Number+1, Last Line: 5\n",
    b"echo:busy: processing\n", b"\xff\xfe\n", b"T:180.3 E:0 W:?\n", b"//action:pause\n", b"Error:0\n",
])


@settings(max_examples=150, deadline=None)
@given(st.lists(st.one_of(REPLIES, st.binary(max_size=24), st.integers(-3, 40).map(lambda n: b"Resend: %d\n" % n),
                          st.floats(0, 3).map(lambda dt: dt)), max_size=60))
def test_arbitrary_bytes_never_raise_and_never_send_out_of_order(script):
    p = started([f"G1 X{i} Y{i * 2}" for i in range(40)], timeout_s=1.0)
    t = 0.0
    sent = {}  # n -> command
    highest = 0
    resend_allowed = set()  # line numbers a non-ignored resend request has opened
    for step in script:
        data = p.data_to_send(t)
        for n, command in sent_lines(data):
            assert p.in_flight_bytes <= 127 or p.in_flight == 1 or command.startswith(("M110", "M105"))
            if command.startswith("M110"):
                continue
            if n > highest:
                assert n == highest + 1, (n, highest)  # a new line is always the next number
                highest = n
                sent[n] = command
            else:
                assert sent[n] == command  # a retransmission is the same line
                assert any(k <= n for k in resend_allowed), (n, resend_allowed)
        if isinstance(step, float):
            t += step
            events = p.tick(t)
        else:
            events = p.receive_data(step, t)
        for e in events:
            if isinstance(e, P.ResendRequested) and not e.ignored:
                resend_allowed.add(e.line_number)
            if isinstance(e, P.PrinterReset):
                p.begin(t)
                highest = 0
                sent.clear()
                resend_allowed.clear()


# -- issue 19: progress is lines acknowledged; every retry has a bound ---------------------------------


def test_a_resend_for_a_line_never_sent_after_an_error_resends_the_rejected_line():
    """The issue's no-I/O sequence: the Error names line 0 as the last good one, the Resend's number
    (3) is garbled. The rejected line goes out again and only that retransmission's ok counts."""
    p = Protocol(128, 4, baud=250000, max_in_flight=1)
    p.begin(0.0)
    p.data_to_send(0.0)
    p.receive_data(b"ok\n", 0.0)
    p.queue("G1 X1", "job1")
    assert sent_lines(p.data_to_send(0.0)) == [(1, "G1 X1")]
    p.receive_data(b"Error:checksum mismatch, Last Line: 0\nResend: 3\nok\n", 0.01)
    assert sent_lines(p.data_to_send(0.01)) == [(1, "G1 X1")]  # sent again, not renumbered past it
    acked = [e for e in p.receive_data(b"ok\n", 0.02) if isinstance(e, P.Acked)]
    assert [(e.line_number, e.tag) for e in acked] == [(1, "job1")]
    assert p.in_flight == 0


def test_a_printer_that_talks_but_acknowledges_nothing_is_probed_then_given_up_on():
    """The rest of the issue's sequence: `wait` every second for 600 s, no ok. The reply timeout
    fires on the lines acknowledged, not on bytes received: probes, then LinkLost."""
    p = Protocol(128, 4, baud=250000, max_in_flight=1, timeout_s=5.0, max_timeouts=12)
    p.begin(0.0)
    p.data_to_send(0.0)
    p.receive_data(b"ok\n", 0.0)
    p.queue("G1 X2", "job2")
    p.data_to_send(0.0)
    events, sent, t = [], b"", 0.0
    while t < 600 and p.state == "ready":
        t += 1.0
        events += p.receive_data(b"wait\necho:busy: processing\n T:20.0 /0.0 B:20.0 /0.0 @:0 B@:0\n", t)
        events += p.tick(t)
        sent += p.data_to_send(t)
    lost = [e for e in events if isinstance(e, P.LinkLost)]
    assert p.state == "lost" and len(lost) == 1 and t <= 5.0 * 14 + 1
    probes = [c for _, c in sent_lines(sent)]
    assert probes and set(probes) == {"M105"} and len(probes) <= 13
    assert not any(isinstance(e, P.Acked) for e in events)


def test_a_heating_wait_that_reports_is_not_a_hang_within_its_limit():
    p = Protocol(128, 4, timeout_s=5.0, max_timeouts=3, wait_limit_s=300.0)
    p.begin(0.0)
    p.data_to_send(0.0)
    p.receive_data(b"ok\n", 0.0)
    p.queue("M109 S210", 1)
    p.data_to_send(0.0)
    events, t = [], 0.0
    while t < 200:
        t += 1.0
        events += p.receive_data(b"T:180.3 E:0 W:?\n", t) + p.tick(t)
    assert p.state == "ready" and not any(isinstance(e, P.Timeout) for e in events)
    assert [e.tag for e in p.receive_data(b"ok\n", 201.0) if isinstance(e, P.Acked)] == [1]
    # beyond the limit its talk no longer counts: a printer stuck in a wait is given up on
    p.queue("M190 S60", 2)
    p.data_to_send(201.0)
    events = []
    while t < 1000 and p.state == "ready":
        t += 1.0
        events += p.receive_data(b"T:20.00 E:0 B:20.0\n", t) + p.tick(t)
    assert p.state == "lost" and 201 + 300 < t < 201 + 300 + 5 * 5


def test_one_line_rejected_again_and_again_gives_up_naming_it():
    """Marlin cuts a line longer than its buffer: every try is a checksum error. Capped."""
    long_line = "M117 " + "0" * 115
    p = Protocol(128, 4, max_in_flight=1, max_resends_per_line=10)
    p.begin(0.0)
    p.data_to_send(0.0)
    p.receive_data(b"ok\n", 0.0)
    p.queue(long_line, 1)
    events, t, tries = [], 0.0, 0
    while p.state == "ready" and tries < 1000:
        t += 0.01
        tries += len(sent_lines(p.data_to_send(t)))
        events += p.receive_data(b"Error:checksum mismatch, Last Line: 0\nResend: 1\nok\n", t)
    lost = [e.text for e in events if isinstance(e, P.LinkLost)]
    assert p.state == "lost" and tries == 11, tries
    assert len(lost) == 1 and "line 1" in lost[0] and "11 times" in lost[0]
    assert p.data_to_send(t + 1) == b""
