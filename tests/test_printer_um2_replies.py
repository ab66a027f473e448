"""Replies where the simulated UM2 follows the real firmware (Ultimaker2Marlin run in an AVR
simulator, shared/reference/um2-firmware-replies.md), and what the host makes of them."""

import threading

import pytest

import profiles
from printer import protocol as proto
from printer.job import JobProgress, Manual, PrinterMessage
from printer.protocol import Protocol, frame
from printer.simulator import Firmware, Simulator
from printer.stream import PrintJob

UM2 = profiles.load_printer("ultimaker2")
# the real firmware, byte for byte but the line ends: its endstop states have no newline, the ok is glued on
M119_REPLY = ["Reporting endstop status", "x_min: openy_max: openz_max: openok"]


def booted(dialect):
    fw = Firmware(UM2, dialect=dialect, sd_card=True)
    fw.reset(0.0, boot_s=0.0)
    fw.step(0.0)
    fw.take_output()
    return fw


def test_um2_m119_is_answered_as_the_real_firmware_does():
    fw = booted("um2")
    fw.feed(frame(1, "M119"), 0.0)
    fw.step(0.0)
    assert fw.take_output().decode().splitlines() == M119_REPLY
    m2 = booted("marlin2")
    m2.feed(frame(1, "M119"), 0.0)
    m2.step(0.0)
    assert m2.take_output().decode().splitlines() == ["Reporting endstop status", "x_min: open", "y_min: open",
                                                      "z_min: open", "ok"]


def test_an_ok_glued_to_a_reply_is_an_ok():
    p = Protocol(128, 8)
    p.begin(0.0)
    p.queue("M119", "m119")
    p.queue("G1 X1", "move")
    p.data_to_send(0.0)
    events = p.receive_data(b"ok\n" + "\n".join(M119_REPLY).encode() + b"\nok\n", 0.01)
    assert [e.tag for e in events if isinstance(e, proto.Acked)] == ["m119", "move"]
    assert [e.text for e in events if isinstance(e, proto.Message)] == [
        "Reporting endstop status", "x_min: openy_max: openz_max: open"]
    assert p.idle
    # an ordinary message that merely ends in "ok" is not taken for one
    assert not any(isinstance(e, proto.Acked) for e in p.receive_data(b"echo:all is ok\n", 0.02))


def test_m119_from_the_terminal_during_a_print_on_the_simulated_um2():
    lines = ["G28", "G92 E0"] + [f"G1 X{10 + i} Y{20 + i} F6000" for i in range(120)]
    messages, reached = [], threading.Event()

    def on_event(e):
        if isinstance(e, PrinterMessage):
            messages.append(e.text)
        if isinstance(e, JobProgress) and e.line >= 20:
            reached.set()

    with Simulator(UM2, time_scale=50.0) as sim:
        job = PrintJob(sim.path, UM2, lines, on_event=on_event, timeout_s=1.0)
        job.start()
        assert reached.wait(30)
        job.send_manual("M119")
        assert job.wait(30) == "done", job.reason
    assert "x_min: openy_max: openz_max: open" in messages
    assert job.protocol.stats.timeouts == 0  # the glued ok was counted: nothing waited for it


def test_a_halt_says_the_firmwares_words_and_what_to_do():
    from printer import gcode
    from printer.job import JobControl

    for said, words in ((b"Error:0\n: Extruder switched off. MINTEMP triggered !\n", "check the temperature sensor"),
                        (b"Error:Endstop not pressed after homing down. Endstop broken?\n"
                         b"Error:Printer stopped due to errors. Fix the error and use M999 to restart. "
                         b"(Temperature is reset. Set it after restarting)\n", "check the endstop")):
        control = JobControl(gcode.read_job(["G28", "G1 X10"]), UM2)
        control.open("port", 0.0)
        control.receive_data(b"start\n", 0.1)
        control.data_to_send(0.1)
        control.receive_data(said, 0.2)
        assert control.state == "halting"  # the safe stop (heaters off, head up) follows: tests/test_printer_job.py
        assert control.reason.startswith("the printer stopped itself: Error:"), control.reason
        assert words in control.reason, control.reason


# -- issue 18: what the host does with the real firmware's other replies ------------------------------

from printer import gcode  # noqa: E402
from printer.job import JobControl, StateChanged  # noqa: E402
from printer.simulator import Faults  # noqa: E402
from tests.link_pair import LinkPair  # noqa: E402

HEATED = ["M104 S210", "G28", "M109 S210", "G92 E0", "G90", "M82"]


def printing(lines, boot=b"start\n"):
    """A job past its `start`, its first lines sent (scripted: no firmware)."""
    control = JobControl(gcode.read_job(lines), UM2)
    control.open("port", 0.0)
    control.receive_data(boot, 0.1)
    control.data_to_send(0.1)
    return control


def layered(layers=3, per_layer=20, cool_at=None):
    """Heat, then layers of extruding moves; ``cool_at``: that layer turns the hot end off and waits
    for it to cool below the firmware's minimum (a file that goes cold in the middle)."""
    out, e = list(HEATED), 0.0
    for layer in range(layers):
        out += [f";LAYER:{layer}", f"G1 Z{0.2 + 0.2 * layer:.1f} F600"]
        if layer == cool_at:
            out += ["M104 S0", "M109 R150"]
        for i in range(per_layer):
            e += 0.05
            out.append(f"G1 X{20 + i * 3 + layer} Y{20 + (i % 5) * 7} E{e:.3f} F3000")
    return out + ["M104 S0"]


def test_boot_dump_stored_settings_and_sd_init_fail_are_messages():
    said = (b"start\necho: External Reset\necho:Stored settings retrieved\necho:Steps per unit:\n"
            b"echo:  M92 X80.00 Y80.00 Z200.00 E282.00\necho:Hardcoded Default Settings Loaded\n")
    control = printing(["G28", "G1 X10"], boot=said)
    events = control.receive_data(b"echo:SD init fail\nok\nok\nok\n", 0.2)  # M110's, G28's, the move's
    texts = [e.text for e in events if isinstance(e, PrinterMessage)]
    assert texts == ["echo:SD init fail"]
    assert control.state == "printing" and control.acked_index == 1


def test_cold_extrusion_stops_the_job_as_a_halt_with_resume_offered():
    control = printing(layered(layers=3))
    control.receive_data(b"ok\n" * 4 + b"ok T:60.0 /210.0 B:21.0 /0.0 @:127 B@:0\n", 0.2)
    events = control.receive_data(b"echo: cold extrusion prevented\n", 0.3)
    assert PrinterMessage("echo: cold extrusion prevented") in events
    assert control.state == "halting"
    reason = control.reason
    assert "refused to extrude (echo: cold extrusion prevented)" in reason, reason
    assert "60 °C" in reason and "170 °C" in reason and "laid no plastic" in reason and "resume from layer" in reason
    # the printer still answers: heaters off, head lifted, then "halted" with the resume still offered
    control.data_to_send(0.4)
    control.receive_data(b"ok\n" * 12, 0.5)
    assert control.state == "halted" and control.resume_layer is not None, control.reason  # resume offered


def test_the_first_extrusion_waits_for_a_report_that_the_hot_end_is_hot():
    lines = ["M104 S210", "G28", "G92 E0", "G1 X10 Y10 F3000", "G1 X20 E1 F1200", "G1 X30 E2"]
    cold = printing(lines)
    out = cold.data_to_send(0.2)
    for t in (0.3, 0.4):
        cold.receive_data(b"ok\n", t)
        out += cold.data_to_send(t)
    assert b"E1" not in out  # held at the first extrusion
    cold.receive_data(b"ok\nok\nok\nok T:80.0 /210.0 B:21.0 /0.0 @:127 B@:0\n", 0.5)
    for t in (0.6, 0.7):  # asked again (one report may be garbled); the third cold one stops it
        assert cold.state == "printing" and b"M105" in cold.data_to_send(t)
        cold.receive_data(b"ok T:80.0 /210.0 B:21.0 /0.0 @:127 B@:0\n", t)
    assert cold.state == "failing", cold.reason
    assert cold.reason.startswith("not extruding: line 5 is the file's first extrusion and the hot end is at 80 °C")
    assert "nothing before it waits for the heat: add M109 S210" in cold.reason and cold.resume_line is None

    hot = printing(["M109 S210"] + lines[1:])
    hot.receive_data(b"ok\nok\nok\nok\nok\n", 0.3)  # M110's, M109's (when it had heated), the rest
    assert b"M105" in hot.data_to_send(0.4) and b"E1" not in hot.data_to_send(0.4)
    hot.receive_data(b"ok T:209.0 /210.0 B:21.0 /0.0 @:0 B@:0\n", 0.5)
    assert hot.state == "printing" and b"E1" in hot.data_to_send(0.6)


def test_m999_renumbers_from_the_line_its_resend_asks_for():
    p = Protocol(128, 8)
    p.begin(0.0)
    for i in range(1, 4):
        p.queue(f"G1 X{i}", i)
    p.queue("M999", "m999")
    p.queue("G1 X9", 9)
    assert p.data_to_send(0.0).count(b"\n") == 4  # M110 and lines 1-3: M999 waits for them
    p.receive_data(b"ok\nok\nok\nok\n", 0.01)
    assert p.data_to_send(0.02) == frame(4, "M999")  # alone: nothing goes behind it
    events = p.receive_data(b"Resend: 1\nok\nok\n", 0.03)  # the UM2's answer (it had not stopped)
    assert [e.tag for e in events if isinstance(e, proto.Acked)] == ["m999"]
    assert not any(isinstance(e, proto.ResendRequested) and not e.ignored for e in events)
    assert p.data_to_send(0.04) == frame(1, "G1 X9")  # numbered from 1 again


def run_until(pair, state):
    pair.run(until=lambda pr: pr.control.state == state)


def test_a_cold_extrusion_mid_print_on_the_simulated_um2():
    pair = LinkPair(UM2, layered(layers=3, cool_at=1))
    pair.open()
    assert pair.run() == "halted"
    reason = pair.control.reason
    layer = pair.control.resume_layer  # where the moves it may have held begin: the cooling layer or the one before
    assert layer in (0, 1) and f"resume from layer {layer + 1}" in reason, reason
    assert "cold extrusion prevented" in reason and "the printer answered: heaters off, head lifted" in reason, reason
    assert pair.firmware.cold_extrusions >= 1


def test_a_file_that_extrudes_cold_is_stopped_before_any_extrusion_on_the_simulated_um2():
    lines = [c for c in layered(layers=2) if c != "M109 S210"]
    pair = LinkPair(UM2, lines)
    pair.open()
    assert pair.run() == "failed"
    assert "not extruding: line" in pair.control.reason and "add M109 S210" in pair.control.reason
    assert pair.firmware.cold_extrusions == 0
    assert not any(e.command.startswith("G1 X") and "E" in e.command for e in pair.executed)


def test_m999_from_the_terminal_mid_print_on_the_simulated_um2():
    lines = layered(layers=2)
    pair = LinkPair(UM2, lines)
    pair.open()
    pair.run(until=lambda pr: pr.control.acked_index >= 20)
    pair.command(Manual("M999"))
    assert pair.run() == "done", pair.control.reason
    numbered = [e for e in pair.executed if e.line_number is not None]
    i = next(k for k, e in enumerate(numbered) if e.command == "M999")
    assert numbered[i + 1].line_number == 1  # the firmware numbered from 1 again, and so did the host
    job = [e.command for e in numbered if not e.command.startswith(("M110", "M105", "M999", "M400"))]
    assert job == [jl.command for jl in gcode.read_job(lines).lines]  # each line once, in order


def test_boot_messages_on_the_simulated_um2_are_not_errors():
    pair = LinkPair(UM2, layered(layers=1))
    pair.firmware.stored_settings = False  # a blank EEPROM: the defaults, the material reset
    pair.open()
    assert pair.run() == "done", pair.control.reason
    said = [e.text for e in pair.events if isinstance(e, PrinterMessage)]
    for text in ("echo:Hardcoded Default Settings Loaded", "echo:  M92 X80.00 Y80.00 Z200.00 E282.00",
                 "echo:Invalid material settings found, resetting to defaults", "echo:SD init fail"):
        assert text in said  # shown, and the print went on


@pytest.mark.parametrize("fault, words", [
    (Faults(open_sensor=True), ("MINTEMP triggered", "check the temperature sensor and its cable",
                                "send M999", "no resume is offered")),
    (Faults(broken_endstop=True), ("Endstop broken?", "Printer stopped due to errors", "check the endstop")),
    (Faults(thermal_runaway_after=30), ("MAXTEMP triggered", "check the temperature sensor", "no resume")),
])
def test_the_firmwares_own_stops_on_the_simulated_um2(fault, words):
    pair = LinkPair(UM2, layered(layers=2), fault)
    pair.open()
    assert pair.run() == "halted"
    for w in words:
        assert w in pair.control.reason, (w, pair.control.reason)


def test_a_cold_retraction_in_the_end_code_is_shown_and_the_print_goes_on():
    """The file has turned the hot end off and pushes no more filament: the firmware refusing its
    last retraction (the nozzle has cooled meanwhile) spoils nothing."""
    lines = layered(layers=1) + ["G4 S30", "G91", "G1 E-1 F300", "G90"]  # M104 S0, a wait, then retract
    pair = LinkPair(UM2, lines)
    pair.open()
    assert pair.run() == "done", pair.control.reason
    assert pair.firmware.cold_extrusions == 1
    assert "echo: cold extrusion prevented" in [e.text for e in pair.events if isinstance(e, PrinterMessage)]
