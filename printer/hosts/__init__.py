"""Print hosts that own the printer's serial port: OctoPrint and Moonraker (Klipper), over HTTP.

    client = octoprint.OctoPrint("http://octopi.local", api_key="...")   # or moonraker.Moonraker(url)
    job = HostJob(client, "relief.gcode", data, on_event=print)
    job.start(); job.cancel(); job.wait(timeout_s)

``HostJob`` reports the same events as ``printer.stream.PrintJob`` (Progress, TemperatureUpdate,
StateChanged), so `fab print` and the TUI show one live line for either way of printing.
"""
