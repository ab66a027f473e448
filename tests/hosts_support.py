"""The real print hosts for the tests: OctoPrint and Moonraker from PyPI, each in a venv of its own
(their pins would clash with fab's), started on loopback with temporary folders.

The venvs live in ``$FAB_HOSTS_CACHE`` (default ``~/.cache/fab/test-hosts``) and are made on first
use with pip. Where they cannot be made (no network) the tests skip, unless ``FAB_REQUIRE_HOSTS=1``
(CI), where that is a failure.
"""

from __future__ import annotations

import http.client
import json
import os
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

OCTOPRINT = "octoprint==1.11.8"
MOONRAKER = "moonraker==0.11.0"
API_KEY = "FABTEST0123456789ABCDEF0123456789"


def cache_dir() -> Path:
    return Path(os.environ.get("FAB_HOSTS_CACHE") or Path.home() / ".cache" / "fab" / "test-hosts")


def _give_up(why: str):
    if os.environ.get("FAB_REQUIRE_HOSTS") == "1":
        pytest.fail(why)
    pytest.skip(why)


def host_venv(requirement: str) -> Path:
    """The venv holding ``requirement`` (made with pip if missing); returns its bin folder."""
    name = requirement.replace("==", "-")
    venv = cache_dir() / name
    done = venv / ".installed"
    if not done.exists():
        venv.parent.mkdir(parents=True, exist_ok=True)
        log = venv.parent / f"{name}.install.log"
        with open(log, "w") as out:
            ok = subprocess.run([sys.executable, "-m", "venv", "--clear", str(venv)], stdout=out, stderr=out).returncode == 0
            ok = ok and subprocess.run([str(venv / "bin" / "python"), "-m", "pip", "install", "-q", requirement],
                                       stdout=out, stderr=out, timeout=900).returncode == 0
        if not ok:
            _give_up(f"could not install {requirement} into {venv} (see {log})")
        done.write_text(requirement + "\n")
    return venv / "bin"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(url: str, proc: subprocess.Popen, log: Path, timeout_s: float = 180.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            pytest.fail(f"the server exited ({proc.returncode}): {log.read_text()[-2000:]}")
        try:
            with urllib.request.urlopen(url, timeout=2):
                return
        except urllib.error.HTTPError:
            return  # it answers (401/403 are answers)
        except (OSError, http.client.HTTPException):  # not listening yet, or still starting up
            time.sleep(0.25)
    pytest.fail(f"the server did not answer {url} within {timeout_s:g} s: {log.read_text()[-2000:]}")


def call(url: str, method: str = "GET", body=None, key: str | None = API_KEY):
    req = urllib.request.Request(url, method=method, data=json.dumps(body).encode() if body is not None else None,
                                 headers={**({"X-Api-Key": key} if key else {}),
                                          **({"Content-Type": "application/json"} if body is not None else {})})
    with urllib.request.urlopen(req, timeout=30) as resp:
        raw = resp.read()
    return json.loads(raw) if raw else None


def stop(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


OCTOPRINT_CONFIG = """\
server:
  firstRun: false
  onlineCheck: {enabled: false}
  pluginBlacklist: {enabled: false}
plugins:
  _disabled: [softwareupdate, announcements, tracking, errortracking, pi_support, discovery, achievements,
              backup, firmware_check]
  virtual_printer:
    enabled: true
    throttle: 0
    # starts near printing temperature, so M109 waits a second rather than twenty
    ambientTemperature: 200
"""


def start_octoprint(base: Path):
    """OctoPrint with a user ``fab`` whose API key is ``API_KEY``, connected to its virtual printer.
    Returns (process, url)."""
    bin_dir = host_venv(OCTOPRINT)
    base.mkdir(parents=True, exist_ok=True)
    (base / "config.yaml").write_text(OCTOPRINT_CONFIG)
    octoprint = str(bin_dir / "octoprint")
    subprocess.run([octoprint, "--basedir", str(base), "user", "add", "fab", "--password", "not-a-secret-1",
                    "--admin"], check=True, capture_output=True, timeout=120)
    users = base / "users.yaml"
    users.write_text(users.read_text().replace("apikey: null", f"apikey: {API_KEY}"))
    port = free_port()
    log = base / "serve.log"
    proc = subprocess.Popen([octoprint, "serve", "--iknowwhatimdoing", "--basedir", str(base), "--host", "127.0.0.1",
                             "--port", str(port)], stdout=open(log, "w"), stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    try:
        wait_for(url + "/api/version", proc, log)
        call(url + "/api/connection", "POST", {"command": "connect", "port": "VIRTUAL"})
        deadline = time.monotonic() + 30
        while call(url + "/api/connection")["current"]["state"] != "Operational":
            if time.monotonic() > deadline:
                pytest.fail("OctoPrint's virtual printer did not become operational")
            time.sleep(0.2)
        # the virtual printer takes a tenth of each move's real time; 100x the feed rate besides
        call(url + "/api/printer/command", "POST", {"command": "M220 S10000"})
    except BaseException:
        stop(proc)
        raise
    return proc, url


MOONRAKER_CONFIG = """\
[server]
host: 127.0.0.1
port: {port}
klippy_uds_address: {data}/comms/klippy.sock

[machine]
provider: none
validate_service: False
validate_config: False

[file_manager]
enable_object_processing: False

[authorization]
trusted_clients:
    127.0.0.1
"""


def start_moonraker(data: Path):
    """Moonraker without Klipper (none is on PyPI); loopback is a trusted client. Returns (process, url)."""
    bin_dir = host_venv(MOONRAKER)
    (data / "config").mkdir(parents=True, exist_ok=True)
    (data / "comms").mkdir(exist_ok=True)
    port = free_port()
    conf = data / "config" / "moonraker.conf"
    conf.write_text(MOONRAKER_CONFIG.format(port=port, data=data))
    log = data / "serve.log"
    proc = subprocess.Popen([str(bin_dir / "moonraker"), "-d", str(data), "-c", str(conf), "-n"],
                            stdout=open(log, "w"), stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    try:
        wait_for(url + "/server/info", proc, log, timeout_s=120)
    except BaseException:
        stop(proc)
        raise
    return proc, url
