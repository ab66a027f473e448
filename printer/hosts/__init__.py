"""Print hosts that own the printer's serial port: OctoPrint and Moonraker (Klipper), over HTTP.

    client = octoprint.OctoPrint("http://octopi.local", api_key="...")   # or moonraker.Moonraker(url)
    job = HostJob(client, "relief.gcode", data, on_event=print)
    job.start(); job.cancel(); job.wait(timeout_s)

``HostJob`` reports the same events as ``printer.stream.PrintJob`` (JobProgress, Temperatures,
StateChanged), so `fab print` and the TUI show one live line for either way of printing.
"""

HOSTS = ("octoprint", "moonraker")


def client_for(kind: str, url: str, api_key: str | None = None):
    """The client for a host of ``kind`` ("octoprint" or "moonraker") at ``url``; without a key,
    the one remembered for the URL (``printer.hosts.keys``)."""
    from printer.hosts import keys

    key = api_key or keys.load(url)
    if kind == "octoprint":
        from printer.hosts.octoprint import OctoPrint

        return OctoPrint(url, key)
    if kind == "moonraker":
        from printer.hosts.moonraker import Moonraker

        return Moonraker(url, key)
    raise ValueError(f"unknown print host {kind!r} (one of {', '.join(HOSTS)})")
