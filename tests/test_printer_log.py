"""The session log is written as the print goes: a print killed midway still leaves it, and the
job keeps only a bounded tail in memory."""

import os
import signal
import subprocess
import sys
import threading
import time

import profiles
from printer.job import JobProgress
from printer.simulator import Simulator
from printer.stream import TAIL_LINES, PrintJob
from tests.conftest import REPO

UM2 = profiles.load_printer("ultimaker2")


def moves(n):
    """Travel moves: they need no heating (the printer refuses to extrude cold), and a log is a log."""
    return ["G28", "G92 E0"] + [f"G1 X{10 + i % 150} Y{10 + (i * 7) % 150} F3000" for i in range(n)]


def test_the_log_is_on_disk_while_the_print_runs(tmp_path):
    path = tmp_path / "session.log"
    reached = threading.Event()
    with Simulator(UM2, time_scale=20.0) as sim, open(path, "w", encoding="utf-8") as log:  # block-buffered
        job = PrintJob(sim.path, UM2, moves(400), log_file=log, timeout_s=1.0,
                       on_event=lambda e: isinstance(e, JobProgress) and e.line >= 20 and reached.set())
        job.start()
        try:
            assert reached.wait(30)
            time.sleep(1.2)  # flushed at least once a second, whatever the file's buffering
            text = path.read_text()
            assert job.state == "printing"
            assert "-> N1 G28*" in text and "<- start" in text and "<- ok" in text
        finally:
            job.cancel()
            job.wait(10)


def test_a_killed_print_leaves_its_log(tmp_path):
    gcode_file = tmp_path / "long.gcode"
    gcode_file.write_text("\n".join(moves(3000)) + "\n")
    log = tmp_path / "session.log"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen([sys.executable, "-m", "fab", "print", str(gcode_file), "--simulate", "--time-scale", "5",
                             "--log", str(log)], cwd=REPO, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and (not log.exists() or log.read_text().count(" -> ") < 100):
            time.sleep(0.1)
        proc.send_signal(signal.SIGTERM)
        proc.wait(10)
    finally:
        proc.kill()
    lines = log.read_text().splitlines()
    assert sum(" -> N" in line for line in lines) >= 100
    assert all(len(line.split(" ", 2)) == 3 for line in lines)  # whole lines: time, direction, text


def test_the_tail_in_memory_is_bounded():
    job = PrintJob("unused", UM2, moves(10))
    for i in range(TAIL_LINES + 500):
        job._log("->", f"N{i} M105*0")
    assert len(job.traffic) == TAIL_LINES and job.traffic[-1][2] == f"N{TAIL_LINES + 499} M105*0"
