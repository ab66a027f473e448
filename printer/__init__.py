"""The printer link: Marlin host protocol (sans-I/O), serial streaming and job control, pre-flight
checks, and a simulated Marlin printer on a real pseudo-terminal.

- ``printer.protocol``  — the host side of the Marlin serial protocol as a state machine, no I/O.
- ``printer.stream``    — pyserial transport plus a print job with start/pause/resume/cancel/stop.
- ``printer.preflight`` — refuse files the printer should not run (volume, temperatures, flavour).
- ``printer.simulator`` — a Marlin printer (UM2 or Marlin 2 dialect) behind a pty, with faults.
- ``printer.gcode``     — the little G-code reading all of the above needs.
"""
