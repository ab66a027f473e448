"""Serial ports the printer may be on, as pyserial lists them, plus the simulated printer; and the print hosts."""

from __future__ import annotations

SIMULATED = "simulated"
# print hosts that own the printer and stream the file themselves (printer.hosts): the URL below the list
HOSTS = {"octoprint": "OctoPrint (URL and API key below)", "moonraker": "Moonraker (URL below)"}


def list_ports() -> list[tuple[str, str]]:
    """(label, device) pairs, USB ports first; the simulated printer always last."""
    from serial.tools import list_ports as lp

    ports = sorted(lp.comports(), key=lambda p: (p.vid is None, p.device))
    found = [(f"{p.device}  {p.description}" if p.description and p.description != "n/a" else p.device, p.device) for p in ports]
    return found + [("simulated printer", SIMULATED)]
