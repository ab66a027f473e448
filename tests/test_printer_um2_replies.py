"""Replies where the simulated UM2 follows the real firmware (Ultimaker2Marlin run in an AVR
simulator, shared/reference/um2-firmware-replies.md), and what the host makes of them."""

import threading

import profiles
from printer import protocol as proto
from printer.job import JobProgress, PrinterMessage
from printer.protocol import Protocol, frame
from printer.simulator import Firmware, Simulator
from printer.stream import PrintJob

UM2 = profiles.load_printer("ultimaker2")
# the real firmware, byte for byte but the line ends: its endstop states have no newline, the ok is glued on
M119_REPLY = ["Reporting endstop status", "x_min: openy_max: openz_max: openok"]


def booted(dialect):
    fw = Firmware(UM2, dialect=dialect)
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
