"""The printer link: Marlin host protocol and job control (both sans-I/O), serial streaming,
pre-flight checks, and a simulated Marlin printer on a real pseudo-terminal.

- ``printer.protocol``  — the host side of the Marlin serial protocol as a state machine, no I/O.
- ``printer.job``       — the print job (pause, resume, cancel, e-stop, resume from a layer) as a
  state machine with one transition table, no I/O; it drives the protocol.
- ``printer.sequences`` — the G-code of job control: park, unpark, cancel, resume after a reset.
- ``printer.stream``    — pyserial transport: the thin loop that runs a job on a port.
- ``printer.preflight`` — refuse files the printer should not run (volume, temperatures, flavour).
- ``printer.simulator`` — a Marlin printer (UM2, Marlin 2 or Prusa dialect) behind a pty, with faults.
- ``printer.gcode``     — the little G-code reading all of the above needs.
"""
