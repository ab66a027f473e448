"""One print job served over a Unix socket, so that the job outlives the program that shows it.

The job server owns the serial port and runs one ``printer.stream.PrintJob``. Clients (the TUI)
attach and detach as they like; the print goes on without any. Between them, newline-delimited
JSON, one object per line, ``{"kind": ..., fields}``; ``EVENTS`` and ``COMMANDS`` are the whole
wire format (``encode``/``decode`` check a line against them, without I/O):

- events out: ``hello`` (on attach: what the job is, where it stands, and a tail of the
  printer's replies), ``state``, ``progress`` (at most ``PROGRESS_HZ`` a second), ``temperatures``,
  ``message``, ``traffic`` (the printer's replies, batched; bare ``ok`` left out);
- commands in: ``pause``, ``resume``, ``cancel``, ``estop``, ``manual``, ``resume_from`` (after a
  reset or a pulled cable, as ``PrintJob.resume_from``), ``quit`` (an ended job's server exits).

    server = JobServer(print_job, "/run/user/1000/fab/print.sock", info={...})
    server.serve()                      # until the job has ended and no client is attached
    job = RemoteJob("/run/user/1000/fab/print.sock", on_event=print).connect()
    job.pause(); job.state; job.traffic; job.detach()

``RemoteJob`` has ``PrintJob``'s interface and gives ``on_event`` the same event classes, so the
UI shows an attached job as it showed one of its own.
"""

from __future__ import annotations

import json
import os
import selectors
import socket
import sys
import threading
import time
from collections import deque
from typing import Callable, Optional

from printer.job import TERMINAL, JobProgress, PrinterMessage, StateChanged
from printer.protocol import Temperatures

PROGRESS_HZ = 10.0
HELLO_TRAFFIC_LINES = 200  # replies a client gets on attach (the terminal's recent past)
LINGER_S = 2.0  # an ended job's server waits this long for a client before it exits
CONNECT_TIMEOUT_S = 10.0

# -- the wire ---------------------------------------------------------------------------------------

EVENTS = {
    "hello": ("file", "port", "profile", "pid", "state", "reason", "resume_line", "resume_layer", "acked_index",
              "total", "temperatures", "traffic", "info"),
    "state": ("state", "reason", "resume_line", "resume_layer"),
    "progress": ("line", "total", "layer", "layer_count", "percent", "eta_s"),
    "temperatures": ("hotend_c", "hotend_target_c", "bed_c", "bed_target_c"),
    "message": ("text",),
    "traffic": ("lines",),  # [[t_s, direction, text], ...]
}
COMMANDS = {
    "pause": ("park",),
    "resume": (),
    "cancel": (),
    "estop": (),
    "manual": ("line",),
    "resume_from": ("line", "layer", "port"),
    "quit": (),
}
# the job's events and their kinds (both ways)
EVENT_KINDS = {StateChanged: "state", JobProgress: "progress", Temperatures: "temperatures",
               PrinterMessage: "message"}
EVENT_CLASSES = {kind: cls for cls, kind in EVENT_KINDS.items()}


class WireError(ValueError):
    """A line that is not one of the table's kinds with its fields."""


def encode(kind: str, table: dict, **fields) -> bytes:
    names = table.get(kind)
    if names is None or set(fields) != set(names):
        raise WireError(f"{kind!r} with {sorted(fields)}: not in the wire table")
    return (json.dumps({"kind": kind, **fields}, separators=(",", ":")) + "\n").encode()


def decode(line: bytes, table: dict) -> tuple[str, dict]:
    try:
        data = json.loads(line)
        kind = data.pop("kind")
    except (ValueError, TypeError, KeyError, AttributeError) as err:
        raise WireError(f"not a wire line ({err}): {line[:80]!r}") from None
    names = table.get(kind)
    if names is None or set(data) != set(names):
        raise WireError(f"{kind!r} with {sorted(data)}: not in the wire table")
    return kind, data


def event_line(event) -> Optional[bytes]:
    """A job event as a wire line (None for what the wire does not carry)."""
    kind = EVENT_KINDS.get(type(event))
    if kind is None:
        return None
    return encode(kind, EVENTS, **{name: getattr(event, name) for name in EVENTS[kind]})


def line_event(kind: str, fields: dict):
    """The job event a wire line carries (None for hello and traffic)."""
    cls = EVENT_CLASSES.get(kind)
    return cls(**fields) if cls is not None else None


class LineReader:
    """Bytes in, whole lines out (a socket's stream cut at newlines)."""

    def __init__(self):
        self._partial = b""

    def feed(self, data: bytes) -> list[bytes]:
        *lines, self._partial = (self._partial + data).split(b"\n")
        return [line for line in lines if line.strip()]


def socket_path() -> str:
    """$XDG_RUNTIME_DIR/fab/print.sock (private to the user, gone at logout), else the state dir."""
    base = os.environ.get("XDG_RUNTIME_DIR")
    if not base or not os.path.isdir(base):
        base = os.environ.get("XDG_STATE_HOME") or os.path.join(os.path.expanduser("~"), ".local", "state")
    return os.path.join(base, "fab", "print.sock")


# -- the server -------------------------------------------------------------------------------------

class JobServer:
    """Serves ``job`` (a PrintJob, started or not; or a ``printer.hosts.job.HostJob``, which has no
    pause, manual lines or resume: those are refused with a message) on ``path``; ``on_state(job)``
    after every state change and at most every ``keep_s`` while it prints (the job kept on disk)."""

    def __init__(self, job, path: str, *, info: Optional[dict] = None, on_state: Optional[Callable] = None,
                 keep_s: float = 2.0):
        self.job = job
        self.path = path
        self.info = info or {}
        self.on_state = on_state or (lambda job: None)
        self.keep_s = keep_s
        self._events: deque = deque()
        self._clients: dict = {}  # socket -> LineReader
        self._sel = selectors.DefaultSelector()
        self._quit = False
        self._progress = None
        job.on_event = self._events.append  # deque.append is safe from the job's thread
        os.makedirs(os.path.dirname(path), mode=0o700, exist_ok=True)
        if os.path.exists(path):
            os.unlink(path)  # a dead server's (a live one would have answered the client first)
        self._listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._listener.bind(path)
        os.chmod(path, 0o600)
        self._listener.listen(4)
        self._listener.setblocking(False)
        self._sel.register(self._listener, selectors.EVENT_READ)

    def serve(self) -> None:
        last_keep = last_progress = 0.0
        idle_since: Optional[float] = None
        seen_traffic = None
        try:
            while True:
                for key, _ in self._sel.select(timeout=0.05):
                    if key.fileobj is self._listener:
                        self._accept()
                    else:
                        self._read(key.fileobj)
                now = time.monotonic()
                changed = self._pump()
                if self._progress is not None and now - last_progress >= 1 / PROGRESS_HZ:
                    self._broadcast(event_line(self._progress))
                    self._progress, last_progress = None, now
                seen_traffic = self._send_traffic(seen_traffic)
                if changed or (self.job.state not in TERMINAL and now - last_keep >= self.keep_s):
                    last_keep = now
                    self._keep()
                ended = self.job.state in TERMINAL and self.job.finished
                if self._quit or (ended and not self._clients):
                    idle_since = idle_since if idle_since is not None else now
                    if self._quit or now - idle_since >= LINGER_S:
                        return
                else:
                    idle_since = None
        finally:
            self._pump()
            self._keep()
            self.close()

    def close(self) -> None:
        for client in list(self._clients):
            self._drop(client)
        try:
            self._sel.unregister(self._listener)
        except (KeyError, ValueError):
            pass
        self._listener.close()
        try:
            os.unlink(self.path)
        except FileNotFoundError:
            pass

    def _keep(self) -> None:
        try:
            self.on_state(self.job)
        except Exception as err:  # the disk is full, say: the print goes on
            self._note(f"keeping the job's state failed: {type(err).__name__}: {err}")

    def _note(self, text: str) -> None:
        """Into the session's log (a PrintJob's), else onto stderr (the server's own log)."""
        log = getattr(self.job, "_log", None)
        if log is not None:
            log("!!", text)
        else:
            print(text, file=sys.stderr, flush=True)

    def _pump(self) -> bool:
        """The job's events to the clients; True if its state changed."""
        changed = False
        while self._events:
            event = self._events.popleft()
            if isinstance(event, JobProgress):
                self._progress = event  # only the newest goes out, PROGRESS_HZ a second
                continue
            if isinstance(event, StateChanged):
                changed = True
                if event.state in TERMINAL and getattr(self.job, "log_file", None) is not None:
                    self.job.log_file.flush()  # a client that reads the log once told sees it whole
                if self._progress is not None:  # the progress up to the change goes first
                    self._broadcast(event_line(self._progress))
                    self._progress = None
            line = event_line(event)
            if line is not None:
                self._broadcast(line)
        return changed

    def _replies(self, after=None) -> list:
        """The printer's replies in the job's traffic after the entry ``after`` (all if None)."""
        items = list(self.job.traffic)
        start = 0
        if after is not None:
            for i in range(len(items) - 1, -1, -1):
                if items[i] is after:
                    start = i + 1
                    break
        return items[start:]

    def _send_traffic(self, seen):
        if not hasattr(self.job, "send_manual"):
            return seen  # a host's HTTP replies (its status, twice a second) are no printer's words
        new = self._replies(seen)
        if not new:
            return seen
        lines = [list(entry) for entry in new if entry[1] == "<-" and entry[2].strip() != "ok"]
        if lines and self._clients:
            self._broadcast(encode("traffic", EVENTS, lines=lines))
        return new[-1]

    def _hello(self) -> bytes:
        job = self.job
        tail = [list(e) for e in self._replies() if e[1] == "<-" and e[2].strip() != "ok"][-HELLO_TRAFFIC_LINES:]
        return encode("hello", EVENTS, file=self.info.get("file"), port=getattr(job, "port", self.info.get("url")),
                      profile=self.info.get("profile"), pid=os.getpid(), state=job.state, reason=job.reason,
                      resume_line=getattr(job, "resume_line", None), resume_layer=job.resume_layer,
                      acked_index=job.acked_index, total=job.total,
                      temperatures=[getattr(job.temperatures, name) for name in EVENTS["temperatures"]], traffic=tail, info=self.info)

    def _accept(self) -> None:
        try:
            client, _ = self._listener.accept()
        except OSError:
            return
        client.settimeout(2.0)
        self._clients[client] = LineReader()
        self._sel.register(client, selectors.EVENT_READ)
        self._send(client, self._hello())

    def _read(self, client) -> None:
        try:
            data = client.recv(65536)
        except OSError:
            data = b""
        if not data:
            self._drop(client)
            return
        for line in self._clients[client].feed(data):
            try:
                kind, fields = decode(line, COMMANDS)
            except WireError as err:
                self._note(f"a client's line ignored: {err}")
                continue
            self._command(kind, fields)

    def _command(self, kind: str, fields: dict) -> None:
        job = self.job
        if kind in ("pause", "resume", "manual", "resume_from") and not hasattr(job, "send_manual"):
            self._broadcast(event_line(PrinterMessage(f"a print host does its own {kind.replace('_', ' ')}: "
                                                      "use its own page for that")))
            return
        if kind == "pause":
            job.pause(park=bool(fields["park"]))
        elif kind == "resume":
            job.resume()
        elif kind == "cancel":
            job.cancel()
        elif kind == "estop":
            job.emergency_stop()
        elif kind == "manual":
            job.send_manual(str(fields["line"]))
        elif kind == "resume_from":
            if job.state in TERMINAL:
                job.resume_from(line=fields["line"], layer=fields["layer"], port=fields["port"])
        elif kind == "quit":
            self._quit = job.state in TERMINAL  # a running print is never ended by a client leaving

    def _broadcast(self, line: Optional[bytes]) -> None:
        if line is not None:
            for client in list(self._clients):
                self._send(client, line)

    def _send(self, client, line: bytes) -> None:
        try:
            client.sendall(line)
        except OSError:  # gone, or too slow to read for 2 s: it can attach again
            self._drop(client)

    def _drop(self, client) -> None:
        self._clients.pop(client, None)
        try:
            self._sel.unregister(client)
        except (KeyError, ValueError):
            pass
        client.close()


# -- the client -------------------------------------------------------------------------------------

class RemoteJob:
    """A served job as if it were a ``PrintJob`` of one's own: the same commands, the same events
    to ``on_event`` (from the reader thread), ``state``/``traffic``/``resume_layer`` kept current.
    ``job`` is the G-code (``gcode.Job``) if the caller has read it."""

    def __init__(self, path: str, on_event: Optional[Callable] = None, job=None):
        self.path = path
        self.on_event = on_event or (lambda event: None)
        self.job = job
        self.hello: dict = {}
        self.state = "new"
        self.reason = ""
        self.resume_line: Optional[int] = None
        self.resume_layer: Optional[int] = None
        self.acked_index = -1
        self.port: Optional[str] = None
        self.temperatures = Temperatures(None, None, None, None)
        self.traffic: deque = deque(maxlen=20_000)
        self.connected = False
        self._sock: Optional[socket.socket] = None
        self._ended = threading.Event()
        self._lock = threading.Lock()

    def connect(self, timeout_s: float = CONNECT_TIMEOUT_S, alive: Callable[[], bool] = lambda: True) -> "RemoteJob":
        """Attach (retrying while the server starts, as long as ``alive()``); OSError if it cannot."""
        deadline = time.monotonic() + timeout_s
        while True:
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            try:
                sock.connect(self.path)
                break
            except OSError:
                sock.close()
                if time.monotonic() >= deadline or not alive():
                    raise
                time.sleep(0.05)
        reader = LineReader()
        sock.settimeout(timeout_s)
        while not self.hello:  # the hello first, so that the state is known once connected
            data = sock.recv(65536)
            if not data:
                sock.close()
                raise ConnectionError("the job server closed the connection")
            lines = reader.feed(data)
            for i, line in enumerate(lines):
                self._on_line(line)
                if self.hello:
                    rest = lines[i + 1:]
                    break
        sock.settimeout(None)
        self._sock, self.connected = sock, True
        threading.Thread(target=self._reader, args=(sock, reader, rest), name="job-client", daemon=True).start()
        return self

    @classmethod
    def attach(cls, path: str, on_event=None, job=None) -> Optional["RemoteJob"]:
        """The job served at ``path``, or None if no server answers there."""
        try:
            return cls(path, on_event, job).connect(timeout_s=1.0, alive=lambda: False)
        except (OSError, ConnectionError, WireError):
            return None

    # -- PrintJob's commands --------------------------------------------------------------------
    def pause(self, park: bool = True) -> None:
        self._command("pause", park=park)

    def resume(self) -> None:
        self._command("resume")

    def cancel(self) -> None:
        self._command("cancel")

    def emergency_stop(self) -> None:
        self._command("estop")

    def send_manual(self, line: str) -> None:
        self._command("manual", line=line)

    def resume_from(self, line: Optional[int] = None, layer: Optional[int] = None, port: Optional[str] = None) -> None:
        self._ended.clear()
        self._command("resume_from", line=line, layer=layer, port=port)

    def quit(self) -> None:
        """An ended job's server exits (a running one ignores this)."""
        self._command("quit")

    def detach(self) -> None:
        """Let go; the job goes on."""
        sock, self._sock = self._sock, None
        self.connected = False
        if sock is not None:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            sock.close()

    def wait(self, timeout_s: Optional[float] = None) -> str:
        self._ended.wait(timeout_s)
        return self.state

    @property
    def finished(self) -> bool:
        return self._ended.is_set()

    # -- the reader -----------------------------------------------------------------------------
    def _command(self, kind: str, **fields) -> None:
        line = encode(kind, COMMANDS, **fields)
        with self._lock:
            if self._sock is None:
                raise ConnectionError("not attached to the job server")
            self._sock.sendall(line)

    def _reader(self, sock, reader: LineReader, lines: list) -> None:
        try:
            for line in lines:
                self._on_line(line)
            while True:
                data = sock.recv(65536)
                if not data:
                    break
                for line in reader.feed(data):
                    self._on_line(line)
        except OSError:
            pass
        finally:
            if self._sock is sock:  # the server went away (not a detach)
                self._sock, self.connected = None, False
                if self.state in TERMINAL:
                    self._emit(PrinterMessage("the job server has ended"))
                else:  # it died: where the job stood is kept on disk (see fab.tui.background)
                    self.state, self.reason = "disconnected", "the job server ended during the print"
                    self._ended.set()
                    self._emit(StateChanged(self.state, self.reason, self.resume_line, self.resume_layer))

    def _on_line(self, line: bytes) -> None:
        kind, fields = decode(line, EVENTS)
        if kind == "hello":
            self.hello = fields
            self.port = fields["port"]
            self.state, self.reason = fields["state"], fields["reason"]
            self.resume_line, self.resume_layer = fields["resume_line"], fields["resume_layer"]
            self.acked_index = fields["acked_index"]
            self.temperatures = Temperatures(*fields["temperatures"])
            self.traffic.extend(tuple(entry) for entry in fields["traffic"])
            if self.state in TERMINAL:
                self._ended.set()
            return
        if kind == "traffic":
            self.traffic.extend(tuple(entry) for entry in fields["lines"])
            return
        event = line_event(kind, fields)
        if isinstance(event, StateChanged):
            self.state, self.reason = event.state, event.reason
            self.resume_line, self.resume_layer = event.resume_line, event.resume_layer
            if event.state in TERMINAL:
                self._ended.set()
        elif isinstance(event, JobProgress):
            self.acked_index = event.line - 1
        elif isinstance(event, Temperatures):
            self.temperatures = event
        self._emit(event)

    def _emit(self, event) -> None:
        try:
            self.on_event(event)
        except Exception:  # the UI's trouble must not stop the reader
            pass
