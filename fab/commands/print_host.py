"""`fab print FILE --octoprint URL --api-key KEY` / `--moonraker URL`: the job goes to a print host.

The host owns the printer's port and streams the file itself; fab uploads it, starts it and follows
it with the same live line as a serial print. Ctrl-C cancels the job through the host.
"""

from __future__ import annotations

from pathlib import Path

from fab.errors import FabError


def run_on_host(args, path: Path, bar) -> int:
    from printer.hosts import keys
    from printer.hosts.job import HostJob
    from printer.stream import Progress, StateChanged, TemperatureUpdate

    url = args.octoprint or args.moonraker
    key = args.api_key or keys.load(url)
    if args.octoprint:
        from printer.hosts.octoprint import OctoPrint

        client, host = OctoPrint(url, key), "OctoPrint"
    else:
        from printer.hosts.moonraker import Moonraker

        client, host = Moonraker(url, key), "Moonraker"
    data = path.read_bytes()

    def on_event(event):
        if isinstance(event, Progress):
            bar.progress = event
            bar.draw()
        elif isinstance(event, TemperatureUpdate):
            bar.temps = event
            bar.draw()
        elif isinstance(event, StateChanged) and event.state in ("printing", "paused", "cancelling"):
            bar.message(f"{host}: {event.state}{': ' + event.reason if event.reason else ''}")

    hj = HostJob(client, path.name, data, on_event=on_event)
    hj.start()
    while True:
        try:
            state = hj.wait(0.2)
            if hj._finished.is_set():
                break
        except KeyboardInterrupt:
            bar.message(f"cancelling through {host}")
            hj.cancel()
    bar.close()
    if args.log:
        with open(args.log, "w", encoding="utf-8") as f:
            for t_s, direction, text in hj.traffic:
                f.write(f"{t_s:.4f} {direction} {text}\n")
    if state == "done":
        if args.api_key:
            keys.save(url, args.api_key)
        print(f"printed {path.name} on {host}: {hj.reason}")
        return 0
    if args.api_key and hj.started_s is not None:  # the key worked: the host took the job
        keys.save(url, args.api_key)
    raise FabError(url, f"print {state}: {hj.reason}" if state != "failed" else hj.reason)
