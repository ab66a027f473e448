"""Prusa-Firmware's own replies, as its source writes them (Firmware/Marlin_main.cpp: wait_for_heater
prints ``T:%.1f E:%d W:%s`` every second, host_keepalive ``echo:busy: processing``, gcode_M105
``T:... /... B:... /... T0:... /... @:... B@:...`` before its ``ok``; FlushSerialRequestResend prints
``Resend: N`` and then ``ok``), fed to fab's host protocol: each is understood, none is an error."""

from __future__ import annotations

import re

import pytest

from printer import protocol as P


def _protocol():
    p = P.Protocol(128, 4, baud=115200, timeout_s=5, max_timeouts=3)
    p.receive_data(b"start\n", 0.0)
    p.begin(0.0)
    for command in ("M109 S210", "G1 X1", "G1 X2"):
        p.queue(command, command)
    p.data_to_send(0.0)
    return p


def test_heating_lines_are_temperatures_and_busy_is_busy():
    p = _protocol()
    (t,) = p.receive_data(b"T:150.2 E:0 W:?\n", 1.0)
    assert isinstance(t, P.Temperatures) and t.hotend_c == 150.2
    (t,) = p.receive_data(b"T:209.8 E:0 W:2\n", 2.0)
    assert t.hotend_c == 209.8
    (b,) = p.receive_data(b"echo:busy: processing\n", 3.0)
    assert isinstance(b, P.Busy)


def test_m105_reply_with_its_ok_gives_temperatures_and_an_ack():
    p = _protocol()
    p.receive_data(b"ok\n", 1.0)  # M110
    events = p.receive_data(b"ok T:210.0 /210.0 B:60.0 /60.0 T0:210.0 /210.0 @:64 B@:30 P:35.1 A:29.8\n", 2.0)
    temps = [e for e in events if isinstance(e, P.Temperatures)]
    assert temps and (temps[0].hotend_c, temps[0].hotend_target_c, temps[0].bed_c, temps[0].bed_target_c) == (210, 210, 60, 60)
    assert any(isinstance(e, P.Acked) and e.command == "M109 S210" for e in events)


def test_prusa_checksum_error_then_resend_is_a_resend_request():
    p = _protocol()
    p.receive_data(b"ok\n", 1.0)
    events = p.receive_data(b"Error:checksum mismatch, Last Line: 1\nResend: 2\nok\n", 2.0)
    resends = [e for e in events if isinstance(e, P.ResendRequested)]
    assert [r.line_number for r in resends] == [2]
    assert not any(isinstance(e, (P.PrinterHalted, P.LinkLost)) for e in events)


# -- the simulator's "prusa" dialect says what Prusa-Firmware's source says --------------------------

import profiles  # noqa: E402
from printer.protocol import frame  # noqa: E402
from printer.simulator import Faults, Firmware  # noqa: E402

MK3S = profiles.load_printer("prusa_i3_mk3s")


def prusa(**kw):
    fw = Firmware(MK3S, time_scale=100.0, **kw)
    fw.reset(0.0, boot_s=0.0)
    fw.step(0.0)
    banner = fw.take_output().decode().splitlines()
    assert banner[0] == "start" and banner[1].startswith("echo: 3.") and " External Reset" in banner
    return fw


def said(fw, data: bytes, until_s: float = 0.0, step_s: float = 0.005):
    fw.feed(data, 0.0)
    t, out = 0.0, []
    while True:
        fw.step(t)
        out += fw.take_output().decode().splitlines()
        if t >= until_s:
            return out
        t += step_s


def test_the_mk3s_profile_uses_the_prusa_dialect():
    assert MK3S.link.dialect == "prusa" and Firmware(MK3S).dialect == "prusa"


def test_m105_m114_m115_as_prusa_firmware_prints_them():
    out = said(prusa(), frame(1, "M105") + frame(2, "G92 X1 Y2 Z0.3 E4") + frame(3, "M114") + frame(4, "M115"))
    assert re.fullmatch(r"ok T:21\.0 /0\.0 B:21\.0 /0\.0 T0:21\.0 /0\.0 @:0 B@:0 P:\d+\.\d A:\d+\.\d", out[0]), out[0]
    assert out[1] == "ok"
    assert out[2] == "X:1.00 Y:2.00 Z:0.30 E:4.00 Count X: 1.00 Y:2.00 Z:0.30 E:4.00" and out[3] == "ok"
    assert out[4].startswith("FIRMWARE_NAME:Prusa-Firmware 3.") and "based on Marlin" in out[4]
    assert "MACHINE_TYPE:Prusa i3 MK3S" in out[4] and "Cap:AUTOREPORT_TEMP:1" in out and out[-1] == "ok"


def test_m109_reports_each_second_says_busy_every_two_and_its_ok_comes_last():
    out = said(prusa(), frame(1, "M109 S60"), until_s=0.3)
    reports = [x for x in out if x.startswith("T:")]
    assert reports and all(re.fullmatch(r"T:\d+\.\d E:0 W:(\?|\d)", x) for x in reports), reports
    assert reports[0].endswith("W:?") and reports[-1].endswith(("W:0", "W:1", "W:2"))
    assert "echo:busy: processing" in out
    assert out[-1] == "ok" and out.count("ok") == 1  # one ok, after the wait


def test_line_errors_resend_with_an_ok_and_a_star_without_n_is_rejected_too():
    fw = prusa()
    bad = bytearray(frame(1, "G92 X0"))
    bad[4] ^= 0x01
    out = said(fw, bytes(bad) + b"G92 X0*12\n")
    assert out == ["Error:checksum mismatch, Last Line: 0", "Resend: 1", "ok",
                   "Error:No Line Number with checksum, Last Line: 0", "Resend: 1", "ok"]
    assert said(fw, b"hello\n") == ['echo:Unknown command: "hello"(2)', "ok"]
    assert said(fw, b"M999\n") == ["Unknown M code: M999", "ok"]  # Prusa-Firmware has no M999


def test_stopped_by_a_heater_fault_it_drops_lines_without_an_ok():
    fw = Firmware(MK3S, faults=Faults(open_sensor=True))
    fw.reset(0.0, boot_s=0.0)
    fw.step(0.0)
    assert fw.take_output().decode().splitlines()[-2:] == [
        "Error:0: Heaters switched off. MINTEMP triggered!", "Error:Printer stopped due to errors. Supervision required."]
    assert said(fw, frame(1, "M105")) == []


def test_the_host_takes_the_prusa_dialect_end_to_end_on_the_virtual_clock():
    from tests.link_pair import LinkPair
    from tests.test_printer_job import file_commands, known_job

    lines, _ = known_job(moves=60)
    pair = LinkPair(MK3S, lines, Faults(seed=2, corrupt_byte_rate=0.003), time_scale=50.0)
    pair.open()
    assert pair.run() == "done", pair.control.reason
    log = [e.command for e in pair.executed if e.line_number is not None and not e.command.startswith(("M110", "M105"))]
    assert log[:-1] == file_commands(lines)  # each line once, in order, through its resends
    assert pair.control.protocol.stats.resends > 0


def test_a_pause_on_prusa_retracts_only_what_it_means_to():
    """Prusa-Firmware's G91 leaves E absolute: the park says M83 before its retraction, so no move
    pulls more than the retraction (without it, "G1 E-0.8" would run the filament back to E=-0.8)."""
    from printer import gcode
    from printer.job import Pause, Resume
    from tests.link_pair import LinkPair
    from tests.test_printer_job import file_commands
    from tests.test_printer_stream import relief_job

    lines = relief_job(moves=60, heat=False)  # absolute E, no G91 of its own
    pair = LinkPair(MK3S, lines, time_scale=200.0)
    pair.open()
    pair.run(until=lambda p: p.control.acked_index >= 40)
    pair.command(Pause(park=True))
    assert pair.run(until=lambda p: p.control.state == "paused") == "paused"
    pair.command(Resume())
    assert pair.run() == "done", pair.control.reason
    moves = [(e.command, e.state.e) for e in pair.executed]
    pulls = [b - a for (_, a), (c, b) in zip(moves, moves[1:]) if gcode.code(c) in ("G0", "G1")]
    assert min(pulls) == pytest.approx(-MK3S.retraction.length_mm)  # the park's, and nothing more
    assert pair.firmware.state.e == pytest.approx(gcode.state_after(file_commands(lines)).e)
