"""The simulated UM2 sent the lines the real firmware was probed with (Ultimaker2Marlin 8698fb6a in
an AVR simulator: shared/reference/um2-firmware-replies.md) answers with the same lines, in the same
order. Temperatures, positions counted while moving, dates, free memory and how many reports a wait
prints are compared in form, not in value; everything else (line numbers, errors, resends, oks,
the settings dump) byte for byte."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time

import serial

import profiles
from printer.simulator import Faults, Firmware
from tests.conftest import REPO

UM2 = profiles.load_printer("ultimaker2")

# The reference's transcripts: ">>> " what was sent, "<<< " what came back (AVR simulator: no card,
# no endstops, a blank EEPROM).
BOOT = """
<<< start
<<< echo:PowerUp
<<< Marlin 1.0.0
<<< echo: Last Updated: Dec 16 2026 16:35:59 | Author: Version DEV
<<< Compiled: Dec 16 2026
<<< echo: Free Memory: 2257  PlannerBufferBytes: 1232
<<< echo:Hardcoded Default Settings Loaded
<<< echo:Steps per unit:
<<< echo:  M92 X80.00 Y80.00 Z200.00 E282.00
<<< echo:Maximum feedrates (mm/s):
<<< echo:  M203 X300.00 Y300.00 Z40.00 E45.00
<<< echo:Maximum Acceleration (mm/s2):
<<< echo:  M201 X9000 Y9000 Z100 E10000
<<< echo:Acceleration: S=acceleration, T=retract acceleration
<<< echo:  M204 S3000.00 T3000.00
<<< echo:Advanced variables: S=Min feedrate (mm/s), T=Min travel feedrate (mm/s), B=minimum segment time (ms), X=maximum XY jerk (mm/s),  Z=maximum Z jerk (mm/s),  E=maximum E jerk (mm/s)
<<< echo:  M205 S0.00 T0.00 B20000 X20.00 Z0.40 E5.00
<<< echo:Home offset (mm):
<<< echo:  M206 X0.00 Y0.00 Z0.00
<<< echo:PID settings:
<<< echo:   M301 P10.00 I2.50 D100.00
<<< echo:Invalid material settings found, resetting to defaults
"""

PROBE_1 = BOOT + """
>>> M105
<<< echo:SD init fail
<<< ok T:24.7 /0.0 B:24.7 /0.0 @:0 B@:0
>>> M115
<<< FIRMWARE_NAME:Marlin Ultimaker2; Sprinter/grbl mashup for gen6 FIRMWARE_URL:http://github.com/Ultimaker PROTOCOL_VERSION:1.0 MACHINE_TYPE:Ultimaker EXTRUDER_COUNT:1
<<< ok
>>> M110 N0
<<< Error:No Checksum with line number, Last Line: 0
<<< Resend: 1
<<< ok
>>> N1 M105*38
<<< ok T:24.7 /0.0 B:24.7 /0.0 @:0 B@:0
>>> N2 M105*37
<<< ok T:24.7 /0.0 B:24.7 /0.0 @:0 B@:0
>>> N3 M105*99
<<< Error:checksum mismatch, Last Line: 2
<<< Resend: 3
<<< ok
>>> N3 M105*36
<<< ok T:24.7 /0.0 B:24.7 /0.0 @:0 B@:0
>>> N5 M105*34
<<< Error:Line Number is not Last Line Number+1, Last Line: 3
<<< Resend: 4
<<< ok
>>> N4 M105
<<< Error:No Checksum with line number, Last Line: 3
<<< Resend: 4
<<< ok
>>> M999
<<< Resend: 1
<<< ok
<<< ok
>>> M4242
<<< ok
>>> G4 P1000
<<< ok
>>> G4 P5000
<<< ok
>>> M104 S200
<<< ok
>>> M105
<<< ok T:24.7 /200.0 B:24.7 /0.0 @:127 B@:0
>>> M105
<<< ok T:45.9 /200.0 B:24.7 /0.0 @:127 B@:0
>>> G1 X10 Y10 F3000
<<< ok
>>> M114
<<< X:10.00Y:10.00Z:0.00E:0.00 Count X: 4.03Y:4.04Z:0.00
<<< ok
>>> M400
<<< ok
>>> G28
<<< Error:Endstop not pressed after homing down. Endstop broken?
<<< Error:Printer stopped due to errors. Fix the error and use M999 to restart. (Temperature is reset. Set it after restarting)
>>> M114
<<< Error:Endstop not pressed after homing down. Endstop broken?
"""

PROBE_2 = """
>>> M105
<<< echo:SD init fail
<<< ok T:24.7 /0.0 B:24.7 /0.0 @:0 B@:0
>>> G92 E0
<<< ok
>>> G1 E5 F300
<<< ok
>>> M114
<<< echo: cold extrusion prevented
<<< X:0.00Y:0.00Z:0.00E:5.00 Count X: 0.00Y:0.00Z:0.00
<<< ok
>>> M109 S32
<<< T:27.1 E:0 W:?
<<< T:27.1 E:0 W:?
<<< T:28.2 E:0 W:?
<<< T:28.2 E:0 W:?
<<< T:29.4 E:0 W:?
<<< T:30.6 E:0 W:2
<<< T:30.6 E:0 W:1
<<< T:31.8 E:0 W:0
<<< ok
>>> G1 E1 F300
<<< ok
>>> M114
<<< echo: cold extrusion prevented
<<< X:0.00Y:0.00Z:0.00E:1.00 Count X: 0.00Y:0.00Z:0.00
<<< ok
>>> G91
<<< ok
>>> G1 X1 Y1 F3000
<<< ok
>>> G90
<<< ok
>>> M114
<<< X:1.00Y:1.00Z:0.00E:1.00 Count X: 0.04Y:0.04Z:0.00
<<< ok
>>> M117 hello
<<< ok
>>> M119
<<< Reporting endstop status
<<< x_min: openy_max: openz_max: openok
>>> M106 S255
<<< ok
>>> M107
<<< ok
>>> M84
<<< ok
>>> M400
<<< ok
"""

OPEN_SENSOR = """
<<< Error:0
<<< : Extruder switched off. MINTEMP triggered !
<<< Error:Printer stopped due to errors. Fix the error and use M999 to restart. (Temperature is reset. Set it after restarting)
"""

NO_ENDSTOP = """
>>> G28
<<< Error:Endstop not pressed after homing down. Endstop broken?
<<< Error:Printer stopped due to errors. Fix the error and use M999 to restart. (Temperature is reset. Set it after restarting)
"""


def parse(transcript: str) -> list:
    """[(">>>" | "<<<", text), ...]"""
    return [(line[:3], line[4:]) for line in transcript.strip().splitlines()]


_NUMBER = re.compile(r"\d+(?:\.\d+)?")
_WAIT_REPORT = re.compile(r"^T:\S+ E:\d+ W:")


def form(line: str) -> str:
    """A reply with what depends on the moment (temperatures, heater power, the count of a move under
    way, the build's date and memory) reduced to its form: 24.7 -> 9.9, 127 -> 9."""
    def digits(text):
        return _NUMBER.sub(lambda m: re.sub(r"\d+", "9", m.group()), text)

    if "T:" in line and ("B:" in line or "E:" in line):
        return digits(line)
    if " Count " in line:
        head, count = line.split(" Count ", 1)
        return f"{head} Count {digits(count)}"
    line = re.sub(r"Last Updated: .* \| Author:", "Last Updated: <date> | Author:", line)
    line = re.sub(r"^Compiled: .*", "Compiled: <date>", line)
    return re.sub(r"Free Memory: \d+", "Free Memory: 9", line)


def in_form(replies: list) -> list:
    """Each line in form; a heating wait's reports (one a second, as many as the wait is long) as one."""
    out = []
    for line in map(form, replies):
        if out and _WAIT_REPORT.match(line) and out[-1] == line:
            continue
        out.append(line)
    return out


def _has_ok(line: str) -> bool:
    return line == "ok" or line.startswith("ok ") or line.endswith("openok")


def replay(sent: list, fw: Firmware, wait_s: float = 12.0, dt_s: float = 0.01) -> list:
    """Send each line once the one before has its ok (or after ``wait_s`` without one), on a virtual
    clock; every line the firmware says, in order."""
    got, t = [], 0.0
    fw.reset(0.0, boot_s=0.0, power_up=True)
    for _ in range(50):  # the boot
        t += dt_s
        fw.step(t)
    got += fw.take_output().decode().splitlines()
    for line in sent:
        fw.feed(line.encode() + b"\n", t)
        deadline = t + wait_s
        while t < deadline:
            t += dt_s
            fw.step(t)
            new = fw.take_output().decode().splitlines()
            got += new
            if any(_has_ok(x) for x in new):
                break
    return got


def assert_same_replies(reference: list, got: list, cut: bool = False) -> None:
    """Line for line, in form; ``cut``: the probe ended before the firmware had said all it would."""
    want = in_form([text for d, text in reference if d == "<<<"])
    have = in_form(got)
    if cut:
        have = have[: len(want)]
    assert have == want


def sent(transcript: str) -> list:
    return [text for d, text in parse(transcript) if d == ">>>"]


def test_probe_1_boot_line_numbers_checksums_m999_and_a_homing_failure():
    # the AVR simulator had a blank EEPROM, no card and no endstops
    fw = Firmware(UM2, time_scale=1.0, stored_settings=False, faults=Faults(broken_endstop=True))
    assert_same_replies(parse(PROBE_1), replay(sent(PROBE_1), fw), cut=True)
    # G28 goes on homing the other axes, each failing, and acknowledges at the end; stopped, it moves no more
    assert fw.stopped and fw.hotend_target_c == 0


def test_probe_2_cold_extrusion_m109_relative_moves_and_m119():
    fw = Firmware(UM2, time_scale=1.0)
    got = replay(sent(PROBE_2), fw)
    boot_end = got.index("echo:   M301 P10.00 I2.50 D100.00") + 1
    assert_same_replies(parse(PROBE_2), got[boot_end:])
    assert fw.cold_extrusions == 2


def test_an_open_sensor_at_boot_and_a_homing_failure():
    fw = Firmware(UM2, faults=Faults(open_sensor=True))
    got = replay([], fw)
    assert got[-3:] == [text for _, text in parse(OPEN_SENSOR)]
    assert "T:0.0 " in replay(["M105"], Firmware(UM2, faults=Faults(open_sensor=True)))[-1]  # it reads 0
    fw = Firmware(UM2, faults=Faults(broken_endstop=True), sd_card=True)
    got = replay(sent(NO_ENDSTOP), fw)
    boot_end = got.index("echo:   M301 P10.00 I2.50 D100.00") + 1
    assert_same_replies(parse(NO_ENDSTOP), got[boot_end:], cut=True)


def test_the_stored_settings_boot_prints_the_same_dump():
    got = replay([], Firmware(UM2))
    ref = [text for _, text in parse(BOOT)]
    i = got.index("echo:Stored settings retrieved")
    assert got[i + 1:] == ref[ref.index("echo:Steps per unit:"): -1]  # the dump, and no material reset


def test_fab_simulate_on_a_pty_answers_probe_2_as_the_real_firmware():
    """The same lines to `fab simulate` over a real pty with pyserial, as any host would send them."""
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-m", "fab", "simulate", "--profile", "ultimaker2", "--time-scale", "20",
                             "--duration", "60"], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            cwd=REPO, env=env)
    try:
        path = proc.stdout.readline().strip()
        with serial.Serial(path, 250000, timeout=0.3) as ser:
            while ser.readline():  # the banner and the dump, until a quiet moment
                pass
            ser.timeout = 5
            got = []
            for line in sent(PROBE_2):
                ser.write(line.encode() + b"\n")
                while True:
                    reply = ser.readline().decode().rstrip("\r\n")
                    assert reply, f"no ok for {line!r} after {got}"
                    got.append(reply)
                    if _has_ok(reply):
                        break
        assert_same_replies(parse(PROBE_2), got)
    finally:
        proc.terminate()
        proc.wait(10)


def test_m999_after_a_stop_numbers_on_from_the_last_line_before_it():
    """Ultimaker2Marlin's Stop() keeps the last line number (Stopped_gcode_LastN) and M999 asks for
    the line after it: 1 only when it never stopped, as in the probe."""
    from printer.protocol import frame

    fw = Firmware(UM2, faults=Faults(broken_endstop=True), sd_card=True)
    lines = [frame(1, "M105"), frame(2, "G28"), frame(3, "M105"), frame(4, "M105"), frame(5, "M999")]
    got = replay([line.decode().strip() for line in lines], fw, wait_s=30.0)
    assert got[-3:] == ["Resend: 3", "ok", "ok"]  # stopped while line 2 (G28) was its last
    assert fw.last_n == 2 and not fw.stopped
