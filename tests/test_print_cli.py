"""`fab print` and `fab simulate` end to end, as separate processes on a real pty: every fault of the
simulated printer from the shell, the executed log, exit statuses, resume from a layer or from the
print kept on disk."""

import dataclasses
import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fab.commands.simulate import FAULT_FLAGS, FLAG, RATE
from fab.errors import EXIT_CANCELLED, EXIT_PRINTER_FAULT
from printer import gcode
from printer.simulator import Faults
from tests.conftest import REPO, assert_one_line_error, run_fab
from tests.test_printer_stream import relief_job

FAST = ["--time-scale", "500"]


@pytest.fixture
def state_env(tmp_path):
    return {"XDG_STATE_HOME": str(tmp_path / "state")}


@pytest.fixture
def job_file(tmp_path):
    f = tmp_path / "job.gcode"
    f.write_text("\n".join(relief_job(moves=400, per_layer=40)) + "\n")
    return f


def commands_of(path):
    return [jl.command for jl in gcode.read_job(path.read_text().splitlines()).lines]


def fab_env(extra):
    import os

    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env.pop("FAB_DEBUG", None)
    env.update(extra)
    return env


class SimulateProcess:
    """`fab simulate ...` in its own process; ``paths`` are the pty paths it printed, in order."""

    def __init__(self, *args, env=None):
        self.proc = subprocess.Popen([sys.executable, "-m", "fab", "simulate", *map(str, args)], cwd=REPO,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=fab_env(env or {}))
        self.paths = [self.proc.stdout.readline().strip()]
        assert self.paths[0].startswith("/dev/"), (self.paths, self.proc.stderr.read())

    def next_path(self, timeout_s=20):
        line = self.proc.stdout.readline().strip()  # the simulator prints a new path after a disconnect
        self.paths.append(line)
        return line

    def stop(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        out, err = self.proc.communicate(timeout=30)
        return self.proc.returncode, err


def executed_log(path):
    """(N or None, command) of each line of a --executed-log file."""
    out = []
    for line in path.read_text().splitlines():
        t, number, command = line.split(" ", 2)
        float(t)
        out.append((int(number[1:]) if number != "-" else None, command))
    return out


def job_commands_run(log):
    """The job's own commands in a simulator's executed log (not the host's M110/M105, not the final M400)."""
    run = [c for n, c in log if not c.startswith(("M110", "M105"))]
    return run[:-1] if run and run[-1] == "M400" else run


# -- fab simulate: every fault a flag ---------------------------------------------------------------


def test_every_simulator_fault_is_a_fab_simulate_flag():
    fields = {f.name for f in dataclasses.fields(Faults)}
    assert {field for _, field, _, _ in FAULT_FLAGS} == fields
    result = run_fab("simulate", "--help")
    assert result.returncode == 0
    for flag, _, _, _ in FAULT_FLAGS + [("--executed-log", None, None, None), ("--no-resend-ok", None, None, None)]:
        assert flag in result.stdout, flag


def test_fab_simulate_refuses_a_rate_outside_0_to_1():
    assert_one_line_error(run_fab("simulate", "--drop-ok-rate", "1.5", "--duration", "0.1"), "--drop-ok-rate", "0 to 1")
    assert_one_line_error(run_fab("simulate", "--kill-after", "0", "--duration", "0.1"), "--kill-after")


def test_each_fault_flag_sets_its_fault():
    from fab.cli import build_parser
    from fab.commands.simulate import faults_from

    parser = build_parser()
    assert faults_from(parser.parse_args(["simulate"])) == Faults()
    for i, (flag, field, kind, _) in enumerate(FAULT_FLAGS):
        value = True if kind == FLAG else 0.25 if kind is RATE else 7 + i
        given = [flag] if kind == FLAG else [flag, str(value)]
        args = parser.parse_args(["simulate", *given])
        assert faults_from(args) == Faults(**{field: value}), flag
        args = parser.parse_args(["print", "job.gcode", "--simulate", *given])
        assert faults_from(args) == Faults(**{field: value}), flag


def test_fab_simulate_faults_reach_the_printer_and_the_executed_log_is_exact(tmp_path, state_env):
    """Corrupted bytes from the shell (the fault quickest to recover from): the print ends done,
    and the executed log holds every job line once, in order, numbered."""
    job_file = tmp_path / "short.gcode"
    job_file.write_text("\n".join(relief_job(moves=200, per_layer=40)) + "\n")
    log = tmp_path / "executed.log"
    sim = SimulateProcess("--profile", "ultimaker2", *FAST, "--executed-log", log, "--seed", "5",
                          "--corrupt-rate", "0.003")
    try:
        result = run_fab("print", job_file, "--port", sim.paths[0], "--log", tmp_path / "traffic.log",
                         timeout=120, env=state_env)
        assert result.returncode == 0, result.stderr
    finally:
        rc, err = sim.stop()
    assert rc == 0, err
    entries = executed_log(log)
    executed = int(re.search(r"executed (\d+) commands", err).group(1))
    assert len(entries) == executed
    numbered = [(n, c) for n, c in entries if n is not None]
    assert job_commands_run(numbered) == commands_of(job_file)
    traffic = (tmp_path / "traffic.log").read_text()
    assert "Resend" in traffic  # the faults did happen


# A killed Marlin answers nothing: the job waits out its secure wait (15 s) for the safe sequence.
# The UM2 still answers after a thermal runaway ("stopped"), so that run ends at once; it ignores the
# job's moves still in its slots, hence the looser check of what ran.
@pytest.mark.parametrize("profile, flag, words", [
    ("marlin_i3", "--kill-after", "halted"),
    ("ultimaker2", "--thermal-runaway-after", "halted"),
])
def test_printer_faults_from_fab_simulate_exit_with_the_printer_fault_status(tmp_path, job_file, state_env, profile,
                                                                             flag, words):
    log = tmp_path / "executed.log"
    sim = SimulateProcess("--profile", profile, *FAST, flag, "60", "--executed-log", log)
    try:
        result = run_fab("print", job_file, "--profile", profile, "--port", sim.paths[0], timeout=120, env=state_env)
    finally:
        sim.stop()
    assert result.returncode == EXIT_PRINTER_FAULT, (result.returncode, result.stderr)
    assert words in result.stderr.splitlines()[-1] and "Traceback" not in result.stderr
    ran = job_commands_run(executed_log(log))
    want = commands_of(job_file)
    if profile == "ultimaker2":
        ran = ran[: ran.index("M104 S0", 55)]  # then the safe sequence
        left = iter(want)
        assert all(any(c == f for f in left) for c in ran)  # in order, some moves skipped
        ran = ran[:55]
    assert 55 <= len(ran) < len(want)
    assert ran == want[: len(ran)]


def test_a_cold_extrusion_stops_fab_print_with_the_firmwares_words_and_the_resume(tmp_path, state_env):
    """A file that lets the hot end cool mid-print: the printer refuses to extrude, and `fab print` says
    so, how many lines ran and from where to resume."""
    from tests.test_printer_um2_replies import layered

    f = tmp_path / "cools.gcode"
    f.write_text("\n".join(layered(layers=3, per_layer=20, cool_at=1)) + "\n")
    result = run_fab("print", f, "--simulate", *FAST, timeout=120, env=state_env)
    assert result.returncode == EXIT_PRINTER_FAULT, (result.returncode, result.stderr)
    last = result.stderr.splitlines()[-1]
    assert "refused to extrude (echo: cold extrusion prevented)" in last and "laid no plastic" in last, last
    assert "lines acknowledged" in last and "fab print" in last and "--resume" in last, last
    assert "halting: the printer refused to extrude" in result.stderr  # said as it happened, too


def test_fab_print_to_fab_simulate_of_the_mk3s_streams_in_prusa_firmwares_dialect(tmp_path, state_env):
    job_file = tmp_path / "mk3s.gcode"
    job_file.write_text("\n".join(relief_job(moves=80, per_layer=40)) + "\n")
    log = tmp_path / "executed.log"
    sim = SimulateProcess("--profile", "prusa_i3_mk3s", *FAST, "--executed-log", log)
    try:
        result = run_fab("print", job_file, "--profile", "prusa_i3_mk3s", "--port", sim.paths[0],
                         "--log", tmp_path / "traffic.log", timeout=120, env=state_env)
        assert result.returncode == 0, result.stderr
    finally:
        rc, err = sim.stop()
    assert "(prusa firmware, 115200 baud)" in err
    received = [line.split(" ", 2)[2] for line in (tmp_path / "traffic.log").read_text().splitlines()
                if line.split(" ", 2)[1] == "<-"]
    # Prusa-Firmware's own words: its M105 reply, M109's reports, its busy line
    assert any(re.fullmatch(r"ok T:[\d.]+ /[\d.]+ B:[\d.]+ /[\d.]+ T0:[\d.]+ /[\d.]+ @:\d+ B@:\d+ P:[\d.]+ A:[\d.]+", x)
               for x in received), received[:20]
    assert any(re.fullmatch(r"T:[\d.]+ E:0 W:(\?|\d+)", x) for x in received)
    assert "echo:busy: processing" in received
    assert job_commands_run(executed_log(log)) == commands_of(job_file)


def test_disconnect_then_resume_from_the_kept_print_on_the_new_port(tmp_path, job_file, state_env):
    """The cable is pulled mid-print: exit 4, the message says how to go on (1-based layer); the
    simulator prints its new port; `--resume` there re-homes, heats and finishes the job, and the
    printer runs each line from the resume point once, in order, after the resume sequence."""
    log = tmp_path / "executed.log"
    sim = SimulateProcess("--profile", "ultimaker2", *FAST, "--disconnect-after", "250", "--executed-log", log)
    try:
        first = run_fab("print", job_file, "--port", sim.paths[0], timeout=120, env=state_env)
        assert first.returncode == EXIT_PRINTER_FAULT, first.stderr
        message = first.stderr.strip().splitlines()[-1]
        assert "disconnected" in message and "--resume" in message, message
        kept = json.loads((tmp_path / "state" / "fab" / "print-job.json").read_text())
        assert kept["file"] == str(job_file.resolve()) and kept["state"] == "disconnected"
        # 1-based, as the bar counts; the line the printer may not have run, within its layer
        assert f"from line {kept['resume_line'] + 1} (layer {kept['resume_layer'] + 1}):" in message, message
        before = len(executed_log(log))
        new_port = sim.next_path()
        assert new_port.startswith("/dev/") and new_port != sim.paths[0]
        second = run_fab("print", job_file, "--port", new_port, "--resume", timeout=120, env=state_env)
        assert second.returncode == 0, second.stderr
    finally:
        sim.stop()
    commands = commands_of(job_file)
    line = kept["resume_line"]
    assert gcode.read_job(job_file.read_text().splitlines()).lines[line].layer == kept["resume_layer"]
    assert f"printed job.gcode: {len(commands) - line} lines" in second.stdout  # the lines sent, not the file's
    assert f"layer {kept['resume_layer'] + 1}/10" in second.stderr
    after = executed_log(log)[before:]
    resumed = job_commands_run(after)
    start = resumed.index("G28 X0 Y0")  # the resume sequence re-homes XY only, then heats and goes back
    assert any(c.startswith("M109 S210") for c in resumed[start:])
    tail = resumed[len(resumed) - (len(commands) - line):]
    assert tail == commands[line:]
    assert not (tmp_path / "state" / "fab" / "print-job.json").exists()  # printed to the end: forgotten


# -- fab print --simulate: faults, resume, exit statuses -----------------------------------------------


def test_reset_then_resume_in_one_line_each(job_file, state_env):
    first = run_fab("print", job_file, "--simulate", *FAST, "--reset-after", "250", timeout=120, env=state_env)
    assert first.returncode == EXIT_PRINTER_FAULT, first.stderr
    message = first.stderr.strip().splitlines()[-1]
    assert message.startswith("fab: error: simulated printer: the printer reset"), message
    assert "offer resume from layer" not in message  # the stream's 0-based count does not reach the user
    line, layer = map(int, re.search(r"go on from line (\d+) \(layer (\d+)\)", message).groups())
    second = run_fab("print", job_file, "--simulate", *FAST, "--resume", timeout=120, env=state_env)
    assert second.returncode == 0, second.stderr
    start = line - 1
    assert gcode.read_job(job_file.read_text().splitlines()).lines[start].layer == layer - 1
    assert f"resuming at line {start + 1} of 420 (layer {layer}/10)" in second.stderr
    assert f"printed job.gcode: {420 - start} lines" in second.stdout


def test_resume_layer_is_one_based_and_sends_the_resume_sequence(tmp_path, job_file, state_env):
    traffic = tmp_path / "traffic.log"
    result = run_fab("print", job_file, "--simulate", *FAST, "--resume-layer", "3", "--log", traffic,
                     timeout=120, env=state_env)
    assert result.returncode == 0, result.stderr
    job = gcode.read_job(job_file.read_text().splitlines())
    start = job.layer_start(2)  # people's layer 3 is the file's ;LAYER:2
    assert job.lines[start].layer == 2 and job.lines[start - 1].layer == 1
    assert f"printed job.gcode: {len(job.lines) - start} lines" in result.stdout
    sent = [re.sub(r"^N-?\d+ (.*)\*\d+$", r"\1", line.split(" ", 2)[2])
            for line in traffic.read_text().splitlines() if line.split(" ", 2)[1] == "->"]
    sent = [c for c in sent if not c.startswith(("M110", "M105"))]
    homing = sent.index("G28 X0 Y0")
    first_job_line = sent.index(job.lines[start].command, homing)
    assert "M109 S210" in sent[homing:first_job_line]
    assert job.lines[start - 1].command not in sent[homing:]


@pytest.mark.parametrize("args, words", [
    (["--resume-layer", "0"], ["--resume-layer", "layers 1 to 10, not 0"]),
    (["--resume-layer", "11"], ["--resume-layer", "layers 1 to 10, not 11"]),
    (["--resume"], ["job.gcode", "no interrupted print is kept"]),
])
def test_resume_refuses_what_it_cannot_resume(job_file, state_env, args, words):
    assert_one_line_error(run_fab("print", job_file, "--simulate", *FAST, *args, timeout=60, env=state_env), *words)


def test_resume_refuses_a_file_changed_since_the_interruption(job_file, state_env):
    first = run_fab("print", job_file, "--simulate", *FAST, "--reset-after", "200", timeout=120, env=state_env)
    assert first.returncode == EXIT_PRINTER_FAULT, first.stderr
    job_file.write_text(job_file.read_text().replace("G1 Z0.40", "G1 Z0.45"))
    assert_one_line_error(run_fab("print", job_file, "--simulate", *FAST, "--resume", timeout=60, env=state_env),
                          "job.gcode", "has changed since its print was interrupted")


def test_no_layers_no_resume_layer(tmp_path, state_env):
    f = tmp_path / "flat.gcode"
    f.write_text("G28\nG1 X10 Y10\n")
    assert_one_line_error(run_fab("print", f, "--simulate", "--resume-layer", "1", timeout=60, env=state_env),
                          "flat.gcode", "no ;LAYER: comments")


@pytest.mark.parametrize("presses, words", [(1, ["print cancelled", "heaters off"]), (2, ["print stopped", "emergency stop"])])
def test_ctrl_c_cancels_with_its_own_exit_status(tmp_path, state_env, presses, words):
    f = tmp_path / "long.gcode"
    f.write_text("\n".join(relief_job(moves=4000, per_layer=400)) + "\n")
    proc = subprocess.Popen([sys.executable, "-m", "fab", "print", str(f), "--simulate", "--time-scale", "20"],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=fab_env(state_env))
    try:
        seen = ""
        deadline = time.monotonic() + 60
        while "printing" not in seen and time.monotonic() < deadline:
            seen += proc.stderr.readline()
        time.sleep(0.5)
        for _ in range(presses):
            proc.send_signal(signal.SIGINT)
            time.sleep(0.05)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == EXIT_CANCELLED, (proc.returncode, err)
    last = err.strip().splitlines()[-1]
    assert all(w in last for w in words) and "Traceback" not in err, err
    assert not (tmp_path / "state" / "fab" / "print-job.json").exists()  # nothing to resume: the user stopped it


def test_exit_statuses_are_documented_in_the_readme():
    text = (REPO / "README.md").read_text()
    printing = text.split("## Printing", 1)[1].split("\n## ", 1)[0]
    rows = dict(re.findall(r"^\| (\d+) \| (.*) \|$", printing, re.M))
    for status, words in ((0, "done"), (2, "bad input"), (EXIT_CANCELLED, "cancelled"), (EXIT_PRINTER_FAULT, "printer fault")):
        assert words in rows.get(str(status), ""), (status, words, rows)
    for flag in ("--resume-layer", "--resume", "--executed-log"):
        assert flag in printing, flag


def test_done_after_resume_from_counts_the_lines_sent():
    """PrintJob itself (what the TUI shows): "done" after a resume counts the lines it sent."""
    import profiles
    from printer.simulator import Simulator
    from printer.stream import PrintJob

    profile = profiles.load_printer("ultimaker2")
    lines = relief_job(moves=160, per_layer=40)
    with Simulator(profile, time_scale=500) as sim:
        job = PrintJob(sim.path, profile, lines, timeout_s=0.5)
        start = job.job.layer_start(2)
        job.resume_from(line=start)
        assert job.wait(60) == "done", job.reason
    assert job.reason.startswith(f"{job.total - start} lines in "), job.reason


def test_a_resume_that_cannot_reach_the_printer_keeps_the_kept_print(job_file, state_env):
    first = run_fab("print", job_file, "--simulate", *FAST, "--reset-after", "250", timeout=120, env=state_env)
    assert first.returncode == EXIT_PRINTER_FAULT, first.stderr
    kept_path = Path(state_env["XDG_STATE_HOME"]) / "fab" / "print-job.json"
    kept = kept_path.read_text()
    again = run_fab("print", job_file, "--port", "/dev/fab-no-such-port", "--resume", timeout=60, env=state_env)
    assert again.returncode == EXIT_PRINTER_FAULT, again.stderr
    last = again.stderr.strip().splitlines()[-1]
    assert "cannot open the port" in last and "to try again: fab print" in last and "--resume" in last, last
    assert kept_path.read_text() == kept
