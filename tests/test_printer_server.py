"""The job server's wire format on its own (sans-I/O), then one served job: a real PrintJob against
the simulated printer on a pty, clients attaching late and leaving while it prints."""

from __future__ import annotations

import json
import threading
import time

import pytest

from printer import server
from printer.job import JobProgress, PrinterMessage, StateChanged, TrafficLine
from printer.protocol import Temperatures


def sample(names):
    return {name: [i, "x"] if name in ("traffic", "lines") else i for i, name in enumerate(names)}


@pytest.mark.parametrize("table", [server.EVENTS, server.COMMANDS])
def test_every_kind_goes_through_the_wire_and_back(table):
    for kind, names in table.items():
        fields = sample(names)
        line = server.encode(kind, table, **fields)
        assert line.endswith(b"\n") and line.count(b"\n") == 1
        assert server.decode(line, table) == (kind, fields)


def test_what_is_not_in_the_table_is_refused_both_ways():
    with pytest.raises(server.WireError):
        server.encode("pause", server.COMMANDS)  # its field missing
    with pytest.raises(server.WireError):
        server.encode("format_disk", server.COMMANDS)
    for bad in (b"not json", b"[1, 2]", b'{"no": "kind"}', b'{"kind": "resume", "extra": 1}',
                b'{"kind": "state", "state": "done"}'):
        with pytest.raises(server.WireError):
            server.decode(bad, server.EVENTS if b"state" in bad else server.COMMANDS)
    # a command is not an event: the tables are apart
    with pytest.raises(server.WireError):
        server.decode(server.encode("cancel", server.COMMANDS), server.EVENTS)


def test_the_jobs_events_come_back_as_the_same_events():
    events = [StateChanged("reset", "printer reset — offer resume at line 9, layer 2", 8, 1),
              JobProgress(10, 600, 1, 4, 1.5, 61.0), JobProgress(1, 2, -1, 0, 0.0, None),
              Temperatures(210.5, 210.0, None, 60.0), PrinterMessage("echo:busy: processing")]
    for event in events:
        kind, fields = server.decode(server.event_line(event), server.EVENTS)
        assert server.line_event(kind, fields) == event
    assert server.event_line(TrafficLine("<-", "ok")) is None  # the log's, not the wire's


def test_lines_are_whole_however_the_stream_is_cut():
    text = b"".join(server.encode("message", server.EVENTS, text=f"line {i}") for i in range(50))
    reader = server.LineReader()
    got = []
    for i in range(0, len(text), 7):
        got += reader.feed(text[i:i + 7])
    assert [json.loads(line)["text"] for line in got] == [f"line {i}" for i in range(50)]


def test_a_served_job_goes_on_while_clients_come_and_go(tmp_path):
    import profiles
    from printer.simulator import Simulator
    from printer.stream import PrintJob
    from tests.test_printer_stream import relief_job

    profile = profiles.load_printer("ultimaker2")
    sim = Simulator(profile, time_scale=500.0, baud=19200)
    port = sim.start()
    lines = relief_job(moves=800, heat=False)
    job = PrintJob(port, profile, lines)
    kept = []
    path = str(tmp_path / "fab" / "print.sock")
    srv = server.JobServer(job, path, info={"file": "relief.gcode"}, on_state=lambda j: kept.append(j.state),
                           keep_s=0.2)
    thread = threading.Thread(target=srv.serve, daemon=True)
    job.start()
    thread.start()
    try:
        first = server.RemoteJob(path).connect()
        assert first.hello["info"] == {"file": "relief.gcode"}
        end = time.monotonic() + 20
        while first.acked_index < 20 and time.monotonic() < end:
            time.sleep(0.02)
        first.send_manual("M114")
        end = time.monotonic() + 10
        while not any("X:" in text for _, _, text in first.traffic) and time.monotonic() < end:
            time.sleep(0.02)
        assert any("X:" in text for _, _, text in first.traffic)  # the reply to a line by hand
        first.detach()  # the client goes; the job does not
        time.sleep(0.3)
        assert job.state == "printing"
        events = []
        second = server.RemoteJob(path, on_event=events.append).connect()
        assert second.state == "printing" and second.acked_index >= 20
        assert any("X:" in text for _, _, text in second.traffic)  # the tail comes with the hello
        second.pause(park=False)
        end = time.monotonic() + 10
        while second.state != "paused" and time.monotonic() < end:
            time.sleep(0.02)
        assert second.state == "paused" and job.state == "paused" and not second.finished  # not an end
        second.cancel()
        assert second.wait(20) == "cancelled"
        assert [e.state for e in events if isinstance(e, StateChanged)][-1] == "cancelled"
        assert "printing" in kept and kept[-1] == "cancelled"
        second.quit()
        thread.join(5)
        assert not thread.is_alive()  # an ended job's server exits when told
        assert server.RemoteJob.attach(path) is None
    finally:
        srv._quit = True
        thread.join(5)
        sim.stop()
