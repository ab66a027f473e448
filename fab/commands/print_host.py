"""`fab print FILE --octoprint URL --api-key KEY` / `--moonraker URL`: the job goes to a print host.

The host owns the printer's port and streams the file itself; fab uploads it, starts it and follows
it with the same live line as a serial print. Ctrl-C cancels the job through the host.
"""

from __future__ import annotations

from pathlib import Path

from fab.errors import FabError


def run_on_host(args, path: Path) -> int:
    import sys

    from fab.commands.print import _Bar, wait_for, write_log
    from printer.hosts import client_for, keys
    from printer.hosts.job import HostJob

    url = args.octoprint or args.moonraker
    kind, host = ("octoprint", "OctoPrint") if args.octoprint else ("moonraker", "Moonraker")
    client = client_for(kind, url, args.api_key)
    bar = _Bar(sys.stderr, label=f"{host}: ")
    hj = HostJob(client, path.name, path.read_bytes(), on_event=bar.on_event)
    hj.start()

    def interrupted(times):
        bar.message(f"cancelling through {host}")
        hj.cancel()

    state = wait_for(hj, interrupted)
    bar.close()
    if args.log:
        write_log(args.log, hj.traffic)
    if args.api_key and hj.started_s is not None:  # the key worked: the host took the job
        keys.save(url, args.api_key)
    if state == "done":
        print(f"printed {path.name} on {host}: {hj.reason}")
        return 0
    raise FabError(url, f"print {state}: {hj.reason}" if state != "failed" else hj.reason)
