"""The G-code of job control: park (pause), unpark (resume), cancel, and the way back after a reset.

Each takes the machine state the file had reached (``printer.gcode.MachineState``) and the printer
profile, and returns the commands, stripped, in order.
"""

from __future__ import annotations

from printer import gcode


def _f(value: float) -> str:
    return f"{value:.3f}".rstrip("0").rstrip(".")


def park(st: gcode.MachineState, profile, lift_mm: float) -> list:
    """Retract, lift, move clear to the back-left corner."""
    r = profile.retraction
    lift = max(min(lift_mm, profile.machine.height_mm - st.z), 0.0)
    out = ["G91"]
    if r.length_mm > 0:  # M83: G91 alone leaves E absolute on Prusa-Firmware (unpark restores E's mode)
        out += ["M83", f"G1 E-{_f(r.length_mm)} F{_f(r.speed_mm_s * 60)}"]
    if lift > 0:
        out.append(f"G1 Z{_f(lift)} F{_f(profile.speeds.z_mm_s * 60)}")
    x0, y1 = _park_xy(profile)
    out += ["G90", f"G1 X{_f(x0)} Y{_f(y1)} F{_f(profile.speeds.travel_mm_s * 60)}"]
    return out


def _park_xy(profile):
    m = profile.machine
    if m.origin_at_center:
        return -m.width_mm / 2 + 1, m.depth_mm / 2 - 1
    return 1.0, m.depth_mm - 1.0


def _restore_modes(st: gcode.MachineState) -> list:
    return ["G90" if st.absolute_xyz else "G91", "M83" if st.e_relative_mode else "M82", f"G1 F{_f(st.f)}"]


def unpark(st: gcode.MachineState, profile) -> list:
    """Back over the part, down to its Z, un-retract, the file's modes and feed rate again."""
    r = profile.retraction
    out = ["G90", f"G1 X{_f(st.x)} Y{_f(st.y)} F{_f(profile.speeds.travel_mm_s * 60)}",
           f"G1 Z{_f(st.z)} F{_f(profile.speeds.z_mm_s * 60)}"]
    if r.length_mm > 0:
        out += ["G91", "M83", f"G1 E{_f(r.length_mm)} F{_f(r.speed_mm_s * 60)}"]
    out += ["G90", f"G92 E{_f(st.e)}"]
    return out + _restore_modes(st)


def cancel(st: gcode.MachineState, profile, lift_mm: float) -> list:
    lift = max(min(lift_mm, profile.machine.height_mm - st.z), 0.0)
    out = ["M104 S0", "M140 S0", "M107", "G91"]
    if lift > 0:
        out.append(f"G1 Z{_f(lift)} F{_f(profile.speeds.z_mm_s * 60)}")
    return out + ["G90", "M84"]


def make_safe(st: gcode.MachineState, profile, lift_mm: float) -> list:
    """After a stop the printer survived: heaters off first (what matters most), then lift."""
    lift = max(min(lift_mm, profile.machine.height_mm - st.z), 0.0)
    out = ["M104 S0", "M140 S0"]
    if lift > 0:
        out += ["G91", f"G1 Z{_f(lift)} F{_f(profile.speeds.z_mm_s * 60)}", "G90"]
    return out


def resume_after_reset(st: gcode.MachineState, profile, lift_mm: float) -> list:
    """After a reset: the printer's position is lost but Z has not moved. Heat, take Z as it was,
    lift clear, home XY only (homing Z could drive into the part), wait for heat, go back."""
    out = []
    if st.bed_c > 0:
        out.append(f"M140 S{_f(st.bed_c)}")
    if st.hotend_c > 0:
        out.append(f"M104 S{_f(st.hotend_c)}")
    lift = max(min(lift_mm, profile.machine.height_mm - st.z), 0.0)
    out += [f"G92 Z{_f(st.z)}", "G91", f"G1 Z{_f(lift)} F{_f(profile.speeds.z_mm_s * 60)}", "G90", "G28 X0 Y0"]
    if st.bed_c > 0:
        out.append(f"M190 S{_f(st.bed_c)}")
    if st.hotend_c > 0:
        out.append(f"M109 S{_f(st.hotend_c)}")
    out += [f"G1 X{_f(st.x)} Y{_f(st.y)} F{_f(profile.speeds.travel_mm_s * 60)}",
            f"G1 Z{_f(st.z)} F{_f(profile.speeds.z_mm_s * 60)}", f"G92 E{_f(st.e)}"]
    if st.fan > 0:
        out.append(f"M106 S{_f(st.fan)}")
    return out + _restore_modes(st)
