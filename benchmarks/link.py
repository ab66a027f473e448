"""`python -m benchmarks link`: how close the printer link comes to the serial line's capacity.

Streams a 20,000-line relief-like G-code (short raster moves, as the heightfield slicer makes) to
the simulated Ultimaker 2 (its own process, a real pty, 250000 baud emulated = 25,000 bytes/s,
moves time-scaled so the link, not the planner, is the limit) and reports lines/s against the
capacity 25,000 bytes/s ÷ the mean framed line length (``N<n> <command>*<cs>\\n``). Target: ≥ 95 %.
In the same run, one line in flight (what Printrun's printcore does) for comparison, and the
windowed stream again with the simulator as a thread of this process (no second process to
schedule: on a loaded machine it shows how much of the gap is scheduling latency, since three lines
of ~40 bytes in a 127-byte buffer leave the host about 3 ms to answer each ok).

The machine is shared: figures vary from run to run; the ratio within one run is what counts.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def relief_gcode(lines: int = 20_000) -> list:
    """Raster passes over a bumpy surface: 0.6 mm segments, E absolute, a layer every 500 lines."""
    # heated first: the simulated printer, as the real one, refuses to extrude cold
    out = [";FLAVOR:Marlin", "G21", "G90", "M82", "G28", "M109 S210", "G92 E0", "G1 F1800"]
    head = len(out)
    e = 0.0
    y = 20.0
    x = 20.0
    direction = 1
    layer = 0
    while len(out) < lines:
        if (len(out) - head) % 500 == 0:
            out.append(f";LAYER:{layer}")
            out.append(f"G1 Z{0.2 + 0.1 * layer:.2f} F600")
            layer += 1
        x += 0.6 * direction
        if not 20.0 <= x <= 200.0:
            direction = -direction
            y += 0.4
            x = min(max(x, 20.0), 200.0)
        e += 0.0213 * (1.0 + 0.3 * math.sin(x / 7.0) * math.cos(y / 5.0))
        out.append(f"G1 X{x:.3f} Y{y:.3f} E{e:.5f}")
    return out[:lines]


def _simulator_process(time_scale: float):
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.Popen(
        [sys.executable, "-m", "fab", "simulate", "--time-scale", str(time_scale)],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env, cwd=REPO,
    )
    path = proc.stdout.readline().strip()
    if not path:
        proc.kill()
        raise RuntimeError("the simulator did not start")
    return proc, path


def _stream(lines, profile, max_in_flight, in_process=False):
    from printer.simulator import Simulator
    from printer.stream import PrintJob

    if in_process:
        sim = Simulator(profile, time_scale=1e4)
        proc, path = None, sim.start()
    else:
        sim = None
        proc, path = _simulator_process(time_scale=1e4)
    try:
        job = PrintJob(path, profile, lines, max_in_flight=max_in_flight, timeout_s=2.0, poll_s=1e9)
        job.start()
        state = job.wait(600)
        if state != "done":
            raise RuntimeError(f"the print did not finish: {state}: {job.reason}")
        return job, job.finished_s - job.started_s
    finally:
        if proc is not None:
            proc.terminate()
            proc.wait(5)
        if sim is not None:
            sim.stop()


def main(argv) -> int:
    sys.path.insert(0, str(REPO))
    import profiles
    from printer import gcode
    from printer.protocol import frame

    count = int(argv[0]) if argv else 20_000
    profile = profiles.load_printer("ultimaker2")
    lines = relief_gcode(count)
    job = gcode.read_job(lines)
    framed = [len(frame(i + 1, jl.command)) for i, jl in enumerate(job.lines)]
    mean_len = sum(framed) / len(framed)
    bytes_per_s = profile.link.baud / 10
    capacity = bytes_per_s / mean_len
    print(f"link: {len(job.lines)} commands, mean framed line {mean_len:.1f} bytes, "
          f"{profile.link.baud} baud = {bytes_per_s:.0f} bytes/s -> capacity {capacity:.0f} lines/s")
    results = {}
    runs = (("windowed (fab)", None, False), ("one line in flight", 1, False), ("windowed, sim in-process", None, True))
    for name, max_in_flight, in_process in runs:
        t0 = time.perf_counter()
        pj, elapsed = _stream(lines, profile, max_in_flight, in_process)
        rate = len(job.lines) / elapsed
        results[name] = rate
        s = pj.protocol.stats
        print(f"link: {name:<25} {rate:7.0f} lines/s = {100 * rate / capacity:5.1f} % of capacity "
              f"({elapsed:.2f} s; resends {s.resends}, timeouts {s.timeouts}; wall {time.perf_counter() - t0:.1f} s)")
    ratio = results["windowed (fab)"] / results["one line in flight"]
    ok = results["windowed (fab)"] >= 0.95 * capacity
    print(f"link: windowed / one-in-flight = {ratio:.2f}x; target >= 95 % of capacity: {'met' if ok else 'NOT met'}")
    print("link: (shared 2-core machine: figures are noisy)")
    return 0
