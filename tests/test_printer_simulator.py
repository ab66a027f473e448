"""The simulated printer: exact dialect behaviour, on its sans-I/O core and over a real pty."""

import time

import pytest
import serial

import profiles
from printer.protocol import frame
from printer.simulator import Faults, Firmware, Simulator

UM2 = profiles.load_printer("ultimaker2")


def fw_lines(fw):
    return fw.take_output().decode().splitlines()


def booted(dialect, **kw):
    fw = Firmware(UM2, dialect=dialect, sd_card=True, **kw)  # a card in the slot: no "SD init fail"
    fw.reset(0.0, boot_s=0.0)
    fw.step(0.0)
    lines = fw_lines(fw)
    assert lines[0] == "start"
    return fw


@pytest.mark.parametrize("dialect", ["um2", "marlin2"])
def test_line_errors_exact_strings(dialect):
    fw = booted(dialect)
    fw.feed(frame(1, "G92 X0"), 0.0)
    fw.step(0.0)
    bad = bytearray(frame(2, "M117 hi"))
    bad[5] ^= 0x01  # one flipped bit: the checksum no longer matches
    for line in (bytes(bad), frame(4, "M117 hi"), b"N2 M117 hi\n"):  # each flushes the buffer
        fw.feed(line, 0.0)
        fw.step(0.0)
    out = fw_lines(fw)
    assert out == [
        "ok",
        "Error:checksum mismatch, Last Line: 1", "Resend: 2", "ok",
        "Error:Line Number is not Last Line Number+1, Last Line: 1", "Resend: 2", "ok",
        "Error:No Checksum with line number, Last Line: 1", "Resend: 2", "ok",
    ]


def test_marlin_20x_sends_no_ok_after_resend():
    fw = booted("marlin2", marlin_resend_ok=False)
    fw.feed(frame(5, "G1 X1"), 0.0)
    fw.step(0.0)
    assert fw_lines(fw) == ["Error:Line Number is not Last Line Number+1, Last Line: 0", "Resend: 1"]


def test_um2_star_without_n_is_an_error_without_resend_or_ok():
    fw = booted("um2")
    fw.feed(b"G1 X10*33\n", 0.0)
    fw.step(0.0)
    assert fw_lines(fw) == ["Error:No Line Number with checksum, Last Line: 0"]
    assert fw.executed == []


@pytest.mark.parametrize("dialect, first_ok_at_once", [("um2", True), ("marlin2", False)])
def test_ok_timing_um2_acknowledges_moves_on_receipt(dialect, first_ok_at_once):
    fw = booted(dialect)
    fw.feed(frame(1, "G4 P1000") + frame(2, "G1 X10 F6000"), 0.0)
    fw.step(0.0)
    assert fw_lines(fw) == (["ok"] if first_ok_at_once else [])
    fw.step(0.5)
    assert fw_lines(fw) == []
    fw.step(1.01)
    fw.step(1.02)
    assert fw_lines(fw) == (["ok"] if first_ok_at_once else ["ok", "ok"])
    assert [e.command for e in fw.executed] == ["G4 P1000", "G1 X10 F6000"]


def test_reports_both_dialects():
    um2, m2 = booted("um2"), booted("marlin2")
    for fw in (um2, m2):
        fw.feed(frame(1, "G92 X1 Y2.5 Z0.3 E4") + frame(2, "M105") + frame(3, "M114") + frame(4, "M115"), 0.0)
        fw.step(0.0)
    u, m = fw_lines(um2), fw_lines(m2)
    assert u[1] == "ok T:21.0 /0.0 B:21.0 /0.0 @:0 B@:0"
    assert m[1] == "ok T:21.00 /0.00 B:21.00 /0.00 @:0 B@:0"
    assert u[2] == "X:1.00Y:2.50Z:0.30E:4.00 Count X: 1.00Y:2.50Z:0.30"
    assert m[2].startswith("X:1.00 Y:2.50 Z:0.30 E:4.00 Count X:")
    assert u[4].startswith("FIRMWARE_NAME:Marlin Ultimaker2;") and not any(x.startswith("Cap:") for x in u)
    assert any(x.startswith("Cap:AUTOREPORT_TEMP") for x in m)


@pytest.mark.parametrize("dialect", ["um2", "marlin2"])
def test_m109_heats_reports_and_waits(dialect):
    fw = booted(dialect, time_scale=100.0)
    fw.feed(frame(1, "M109 S200"), 0.0)
    t, ok_at, reports = 0.0, None, []
    while t < 2.0 and ok_at is None:
        t += 0.005
        fw.step(t)
        for line in fw_lines(fw):
            if line == "ok" and ok_at is None:
                ok_at = t
            elif "T:" in line:
                reports.append(line)
    # 21 -> 200 °C at 4 °C/s is ~45 s, then residency (3 s UM2, 10 s Marlin 2); /100
    assert ok_at is not None and 0.44 < ok_at < 0.62, ok_at
    assert fw.hotend_c == pytest.approx(200.0)
    assert len(reports) >= 30
    assert reports[0].startswith("T:") and "W:?" in reports[0] if dialect == "um2" else reports[0].startswith(" T:")
    busy = [line for line in fw.log if line[2].startswith("echo:busy")]
    assert bool(busy) == (dialect == "marlin2")


def test_receive_buffer_drops_overflow_like_the_avr():
    fw = booted("um2", time_scale=1.0)
    fw.feed(frame(1, "G4 S10"), 0.0)  # the main loop is stuck in the dwell: nobody reads serial
    fw.step(0.0)
    burst = b"".join(frame(n, "G1 X1 Y1") for n in range(2, 20))
    fw.feed(burst, 0.1)
    assert len(fw.rx) == 127 and fw.dropped_bytes == len(burst) - 127


def test_over_a_real_pty_with_pyserial_and_reset_on_open():
    with Simulator(UM2, time_scale=50.0) as sim:
        with serial.Serial(sim.path, 250000, timeout=2) as ser:
            assert ser.readline() == b"start\n"
            deadline = time.monotonic() + 2
            # the banner and the settings dump, until a quiet moment (then nothing more comes)
            ser.timeout = 0.2
            while ser.readline() and time.monotonic() < deadline:
                pass
            ser.timeout = 2
            t0 = time.monotonic()
            ser.write(b"".join(frame(n, "M105") for n in range(1, 9)))  # 104 bytes: fits the buffer
            assert ser.readline() == b"echo:SD init fail\n"  # no card in the slot: said on the first command
            for _ in range(8):
                assert ser.readline() == b"ok T:21.0 /0.0 B:21.0 /0.0 @:0 B@:0\n"
            # 8 replies of 36 bytes at 25,000 bytes/s take >= 10 ms after the first: the baud rate is emulated
            assert time.monotonic() - t0 > 7 * 36 / 25000
        assert [e.command for e in sim.executed] == ["M105"] * 8


def test_faults_corrupt_at_most_one_byte_per_line_and_never_framing():
    from random import Random

    from printer.simulator import _corrupt

    data = b"".join(frame(n, "G1 X10.5 Y3") for n in range(1, 400))
    out, _ = _corrupt(data, 0.05, Random(1), False)
    assert out.count(b"\n") == data.count(b"\n") and out.count(b"*") == data.count(b"*")
    changed = [a != b for a, b in zip(out.split(b"\n"), data.split(b"\n"))]
    assert 100 < sum(changed) < 399
    for a, b in zip(out.split(b"\n"), data.split(b"\n")):
        assert sum(x != y for x, y in zip(a, b)) <= 1
