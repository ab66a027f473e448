"""The host's G-code reading (``printer.gcode.MachineState``) and the simulated firmware's
(``printer.simulator.Planned``) are written apart; both are held here to values worked out by hand
from Marlin's rules (Marlin 1.0 as on the UM2, Marlin 2, Prusa-Firmware), so a wrong rule on either side fails."""

import pytest

from printer import gcode
from printer.simulator import Planned

# commands -> (x, y, z, e, absolute_xyz, absolute_e) for Marlin 1.0 (UM2), Marlin 2 and Prusa-Firmware
# (whose G90/G91 leave E's mode alone: E is relative after M83 only)
CASES = [
    (["G90", "G1 X10 Y5 Z0.2 E1 F1200"], (10, 5, 0.2, 1, True, True), (10, 5, 0.2, 1, True, True), (10, 5, 0.2, 1, True, True)),
    (["G1 X10 E2", "G91", "G1 X5 Y-1 E0.5", "G1 Z1"], (15, -1, 1, 2.5, False, False), (15, -1, 1, 2.5, False, False), (15, -1, 1, 0.5, False, True)),
    (["G1 E3", "M83", "G1 E1", "G1 E1", "G1 X4"], (4, 0, 0, 5, True, False), (4, 0, 0, 5, True, False), (4, 0, 0, 5, True, False)),
    # G90 after M83: Marlin 1.0 keeps E relative, Marlin 2's G90 makes it absolute again
    (["M83", "G90", "G1 E5", "G1 E5"], (0, 0, 0, 10, True, False), (0, 0, 0, 5, True, True), (0, 0, 0, 10, True, False)),
    # M82 after G91: Marlin 2 takes E absolute (the later wins), Marlin 1.0 still moves it relative
    (["G91", "M82", "G1 E2", "G1 E2 X1"], (1, 0, 0, 4, False, False), (1, 0, 0, 2, False, True), (1, 0, 0, 2, False, True)),
    (["G91", "G1 E-1", "G90", "G1 E2"], (0, 0, 0, 2, True, True), (0, 0, 0, 2, True, True), (0, 0, 0, 2, True, True)),
    # a bare G92 sets nothing; G92 sets exactly the axes it names
    (["G1 X10 Y20 Z3 E4", "G92"], (10, 20, 3, 4, True, True), (10, 20, 3, 4, True, True), (10, 20, 3, 4, True, True)),
    (["G1 X10 Y20 Z3 E4", "G92 E0", "G1 E0.5"], (10, 20, 3, 0.5, True, True), (10, 20, 3, 0.5, True, True), (10, 20, 3, 0.5, True, True)),
    (["G1 X10", "G92 X100", "G1 X105 Y1"], (105, 1, 0, 0, True, True), (105, 1, 0, 0, True, True), (105, 1, 0, 0, True, True)),
    (["G91", "G1 X10", "G92 X0", "G1 X2"], (2, 0, 0, 0, False, False), (2, 0, 0, 0, False, False), (2, 0, 0, 0, False, True)),
    # G28 homes the axes it names (all if none)
    (["G1 X10 Y20 Z3 E4", "G28 X0 Y0"], (0, 0, 3, 4, True, True), (0, 0, 3, 4, True, True), (0, 0, 3, 4, True, True)),
    (["G1 X10 Y20 Z3 E4", "G28"], (0, 0, 0, 4, True, True), (0, 0, 0, 4, True, True), (0, 0, 0, 4, True, True)),
    (["G0 X7", "G01 Y8", "G1 Z1 F0"], (7, 8, 1, 0, True, True), (7, 8, 1, 0, True, True), (7, 8, 1, 0, True, True)),
]


def host(commands, marlin1, prusa=False):
    st = gcode.state_after(commands, gcode.MachineState(marlin1=marlin1, e_apart=prusa))
    return (st.x, st.y, st.z, st.e, st.absolute_xyz, st.absolute_e)


def firmware(commands, marlin1, prusa=False):
    st = Planned(marlin1=marlin1, e_apart=prusa)
    for command in commands:
        st = st.after(command)
    return (st.x, st.y, st.z, st.e, st.absolute_xyz, st.absolute_e)


@pytest.mark.parametrize("reader", [host, firmware])
@pytest.mark.parametrize("commands, marlin1_wants, marlin2_wants, prusa_wants", CASES)
def test_machine_state_by_marlins_rules(reader, commands, marlin1_wants, marlin2_wants, prusa_wants):
    assert reader(commands, True) == pytest.approx(marlin1_wants)
    assert reader(commands, False) == pytest.approx(marlin2_wants)
    assert reader(commands, False, prusa=True) == pytest.approx(prusa_wants)


def test_feed_rate_and_restoring_the_e_mode():
    st = gcode.state_after(["G1 X1 F1200", "G1 X2 F0"])
    assert st.f == 1200  # F0 is ignored
    um2 = gcode.state_after(["M83", "G90"], gcode.MachineState(marlin1=True))
    assert um2.e_relative_mode  # restoring it takes an M83 after the G90
    um2_g91 = gcode.state_after(["G91"], gcode.MachineState(marlin1=True))
    assert not um2_g91.e_relative_mode  # G91 alone: an M82 keeps a later G90 absolute for E
    assert gcode.state_after(["G91"]).e_relative_mode
