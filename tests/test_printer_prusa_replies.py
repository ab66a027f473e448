"""Prusa-Firmware's own replies, as its source writes them (Firmware/Marlin_main.cpp: wait_for_heater
prints ``T:%.1f E:%d W:%s`` every second, host_keepalive ``echo:busy: processing``, gcode_M105
``T:... /... B:... /... T0:... /... @:... B@:...`` before its ``ok``; FlushSerialRequestResend prints
``Resend: N`` and then ``ok``), fed to fab's host protocol: each is understood, none is an error."""

from __future__ import annotations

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
