"""The TUI's prints run here, in a process of their own, so that they outlive the TUI.

``start(...)`` launches ``python -m fab.tui.background`` in a new session (a closed terminal's
SIGHUP does not reach it). That process owns the port, streams the file with a ``PrintJob`` and
serves it on a Unix socket (``printer.server``); the TUI attaches with ``printer.server.RemoteJob``,
and any later TUI does the same. While it prints it keeps the job's state on disk (the
``fab.print_state`` file ``fab print --resume`` reads), every ``KEEP_S`` and at every change; so if
this process dies, the next TUI offers resume-from-layer from there. It exits once the job has
ended and no TUI is attached. Its own errors go to ``print-server.log`` beside the traffic log.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Optional

KEEP_S = 2.0
ENDED_CLEAR = ("done", "cancelled", "stopped")  # nothing to resume: the kept state goes


def start(file: Path, profile: str, port: str, out_dir: Path, *, socket: str,
          from_line: Optional[int] = None, host: Optional[str] = None) -> subprocess.Popen:
    """Launch the job server for ``file`` on ``port`` (with ``host``, "octoprint" or "moonraker":
    ``port`` is the host's URL, whose API key the server reads from ``printer.hosts.keys``, never
    from its command line, which any user can list); attach to ``socket`` next."""
    import fab

    out_dir.mkdir(parents=True, exist_ok=True)
    command = [sys.executable, "-m", "fab.tui.background", str(Path(file).resolve()), "--profile", profile,
               "--port", port, "--socket", socket, "--traffic-log", str(out_dir / "print-traffic.log")]
    if from_line is not None:
        command += ["--from-line", str(from_line)]
    if host is not None:
        command += ["--host", host]
    env = dict(os.environ)
    root = str(Path(fab.__file__).resolve().parent.parent)  # fab importable as the TUI imported it
    env["PYTHONPATH"] = os.pathsep.join(filter(None, (root, env.get("PYTHONPATH"))))
    with open(out_dir / "print-server.log", "ab") as errors:
        return subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=errors,
                                env=env, start_new_session=True, close_fds=True)


def keeper(file: Path, profile: str, socket: str, from_line: int = 0):
    """The ``on_state`` of the server: the job's state into the ``fab.print_state`` file."""
    from fab import print_state

    sha256 = print_state.file_sha256(file)

    def keep(job) -> None:
        state = job.state
        if state in ENDED_CLEAR or (state in ("reset", "disconnected", "halted", "failed") and job.resume_line is None):
            print_state.clear(file)
            return
        if job.acked_index < from_line:
            return  # nothing printed in this session yet: the kept state (the one resumed) stays as it is
        if job.resume_line is not None:
            line, layer = job.resume_line, job.resume_layer
        else:  # still printing: where a resume would go on if this process died now
            line, layer = job.control.resume_point()
        print_state.save(print_state.of_job(job, file, profile, sha256=sha256, line=line, layer=layer,
                                            port=job.port, socket=socket, pid=os.getpid()))

    return keep


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fab.tui.background", description=__doc__.splitlines()[0])
    ap.add_argument("file", type=Path)
    ap.add_argument("--profile", required=True)
    ap.add_argument("--port", required=True)
    ap.add_argument("--socket", required=True)
    ap.add_argument("--traffic-log", type=Path, required=True)
    ap.add_argument("--from-line", type=int, default=None)
    ap.add_argument("--host", choices=("octoprint", "moonraker"), default=None,
                    help="--port is this print host's URL: the host streams the file")
    args = ap.parse_args(argv)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)  # the terminal that started the TUI may close
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C in it is the TUI's

    import profiles
    from printer import gcode
    from printer.server import JobServer
    from printer.stream import PrintJob

    if args.host is not None:
        return _serve_host(args)
    profile = profiles.load_printer(args.profile)
    with open(args.file, encoding="utf-8", errors="replace") as f:
        job = gcode.read_job(f)
    with open(args.traffic_log, "w", buffering=1) as log_file:
        pj = PrintJob(args.port, profile, job, log_file=log_file)
        server = JobServer(pj, args.socket, info={"file": str(args.file), "profile": args.profile,
                                                  "from_line": args.from_line},
                           on_state=keeper(args.file, args.profile, args.socket, args.from_line or 0), keep_s=KEEP_S)
        if args.from_line is None:
            pj.start()
        else:
            pj.resume_from(line=args.from_line)
        server.serve()
    return 0


def _serve_host(args) -> int:
    """A print host streams the file: the server follows its job (HostJob) instead. Nothing is kept
    on disk for a resume: the host keeps its own job, and fab's resume is for its serial prints."""
    from printer.hosts import client_for
    from printer.hosts.job import HostJob
    from printer.server import JobServer

    hj = HostJob(client_for(args.host, args.port), args.file.name, args.file.read_bytes())
    server = JobServer(hj, args.socket, info={"file": str(args.file), "profile": args.profile, "url": args.port,
                                              "host": args.host, "from_line": None})
    hj.start()
    try:
        server.serve()
    finally:
        with open(args.traffic_log, "w") as log_file:  # requests and replies, never the key (no headers)
            log_file.writelines(f"{t_s:.4f} {direction} {text}\n" for t_s, direction, text in list(hj.traffic))
    return 0


if __name__ == "__main__":
    sys.exit(main())
