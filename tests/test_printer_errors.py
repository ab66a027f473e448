"""How the host takes a printer's ``Error:`` lines, over the wordings of Marlin 1.0 (the UM2's
Ultimaker2Marlin), Marlin 2, Prusa-Firmware and OctoPrint's virtual printer: an error followed at
once by a ``Resend:`` is about a line, whatever its words; only errors that halt the firmware stop
the job; any other is shown and the print goes on."""

import pytest

from printer import protocol as proto
from printer.protocol import Protocol, frame

LINE_ERRORS = [  # (firmware, error line, resend line)
    ("Marlin 1.0", "Error:checksum mismatch, Last Line: 1", "Resend: 2"),
    ("Marlin 1.0", "Error:Line Number is not Last Line Number+1, Last Line: 1", "Resend: 2"),
    ("Marlin 1.0", "Error:No Checksum with line number, Last Line: 1", "Resend: 2"),
    ("Marlin 2", "Error:checksum mismatch, Last Line: 1", "Resend: 2"),
    ("Marlin 2", "Error:Line Number is not Last Line Number+1, Last Line: 1", "Resend: 2"),
    ("Prusa-Firmware", "Error:No Checksum with line number, Last Line: 1", "Resend: 2"),
    ("virtual printer", "Error: Checksum mismatch", "Resend:2"),
    ("virtual printer", "Error: Missing checksum", "Resend:2"),
    ("virtual printer", "Error: expected line 2 got 3", "Resend:2"),
    ("any firmware", "Error:the line was not to my liking", "rs 2"),
]

HALTING = [  # (firmware, what it says)
    ("Marlin 1.0", "Error:Printer halted. kill() called!"),
    ("Marlin 1.0", "Error:Printer stopped due to errors. Fix the error and use M999 to restart. "
                   "(Temperature is reset. Set it after restarting)"),
    ("Marlin 1.0", "Error:0\n: Extruder switched off. MINTEMP triggered !"),
    ("Marlin 1.0", "Error:0\n: Extruder switched off. MAXTEMP triggered !"),
    ("Marlin 2", "Error:Thermal Runaway, system stopped! Heater_ID: 0"),
    ("Marlin 2", "Error:MAXTEMP triggered, system stopped! Heater_ID: 0"),
    ("Marlin 2", "Error:MINTEMP triggered, system stopped! Heater_ID: bed"),
    ("Marlin 2", "Error:Heating failed, system stopped! Heater_ID: 0"),
    ("Marlin 2", "Error:Printer halted. kill() called!"),
    ("Prusa-Firmware", "Error: HOTEND THERMAL RUNAWAY"),
    ("Prusa-Firmware", "Error: THERMAL RUNAWAY (PREHEAT HEATBED)"),
    ("Prusa-Firmware", "Error:0: Heaters switched off. MAXTEMP triggered!"),
    ("Prusa-Firmware", "Error:Heaters switched off. MINTEMP BED triggered!"),
    ("Prusa-Firmware", "Error:Printer stopped due to errors. Supervision required."),
]

SHOWN = [  # errors that neither halt the firmware nor ask for a line: shown, the print goes on
    ("Marlin 1.0", "Error:Endstop not pressed after homing down. Endstop broken?"),
    ("Marlin 2", "Error:Probing Failed"),
    ("virtual printer", "Error: something odd"),
]


def started():
    p = Protocol(128, 8)
    p.begin(0.0)
    for i in range(1, 6):
        p.queue(f"G1 X{i}", i)
    p.data_to_send(0.0)  # M110 and lines 1-5 in flight
    p.receive_data(b"ok\nok\n", 0.001)  # M110's and line 1's
    return p


@pytest.mark.parametrize("firmware, error, resend", LINE_ERRORS, ids=[f"{f}: {e}" for f, e, _ in LINE_ERRORS])
def test_an_error_followed_by_a_resend_is_a_line_error(firmware, error, resend):
    p = started()
    events = p.receive_data(f"{error}\n{resend}\nok\n".encode(), 0.002)
    assert not any(isinstance(e, proto.PrinterHalted) for e in events)
    assert [(e.line_number, e.ignored) for e in events if isinstance(e, proto.ResendRequested)] == [(2, False)]
    assert proto.Message(error) in events  # shown as the printer said it
    assert p.data_to_send(1.0).startswith(frame(2, "G1 X2"))  # once the lines behind have drained


@pytest.mark.parametrize("firmware, text", HALTING, ids=[f"{f}: {t}" for f, t in HALTING])
def test_errors_that_halt_the_firmware_stop_the_job(firmware, text):
    p = started()
    events = p.receive_data(f"{text}\n".encode(), 0.002)
    halted = [e.text for e in events if isinstance(e, proto.PrinterHalted)]
    assert halted == [text.replace("\n", "")]
    p.queue("G1 X9")
    assert p.data_to_send(1.0) == b""  # nothing more goes out


@pytest.mark.parametrize("firmware, text", SHOWN, ids=[f"{f}: {t}" for f, t in SHOWN])
def test_other_errors_are_shown_and_printing_goes_on(firmware, text):
    p = started()
    events = p.receive_data(f"{text}\nok\n".encode(), 0.002)  # line 2's ok
    assert proto.Message(text) in events and not any(isinstance(e, proto.PrinterHalted) for e in events)
    assert [e.line_number for e in events if isinstance(e, proto.Acked)] == [2]
    p.queue("G1 X9", 9)
    assert frame(6, "G1 X9") in p.data_to_send(0.003)


def test_a_resend_not_right_after_the_error_is_not_obeyed():
    p = started()
    events = p.receive_data(b"Error:Endstop not pressed after homing down. Endstop broken?\nok\nResend: 2\n", 0.002)
    assert [(e.line_number, e.ignored) for e in events if isinstance(e, proto.ResendRequested)] == [(2, True)]


def test_begin_and_a_reset_forget_every_recovery_in_progress():
    """One way back to a quiet link: a Protocol used again after begin() is as good as a new one."""
    p = started()
    p.receive_data(b"Error:checksum mismatch, Last Line: 1\nResend: 2\n", 0.002)  # a rewind with lines behind
    p.receive_data(b"Resend: 1000\n", 0.003)  # a request beyond the lines sent, kept in mind
    p.receive_data(b"Error:Line Number is not Last Line Number+1, Last Line: 1\n", 0.004)  # an error just seen
    p.begin(0.01)
    p.queue("G1 X1", 1)
    p.data_to_send(0.01)
    events = p.receive_data(b"Resend: 1\n", 0.02)  # no error right before it, in this session: a duplicate
    assert [(e.line_number, e.ignored) for e in events if isinstance(e, proto.ResendRequested)] == [(1, True)]
    assert p.data_to_send(0.02) == b""  # no hold, no rewind, no probe left over
    p.receive_data(b"start\n", 0.03)
    p.begin(0.04)
    assert p._recovery == type(p._recovery)()
