"""`fab print --octoprint/--moonraker` against the real servers, started here (see hosts_support).

OctoPrint prints through its bundled virtual printer, so a job runs end to end. Moonraker runs
without Klipper (Klipper is not on PyPI): the upload, the listing, the metadata and the thumbnail
are real; starting, following and cancelling a Klipper print are not tested here.
"""

from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest

from tests import hosts_support as H
from tests.conftest import REPO, assert_one_line_error, run_fab

pytestmark = pytest.mark.hosts


@pytest.fixture(scope="module")
def demo_gcode(tmp_path_factory):
    """The demo's print copy (its relief, 20 mm wide, as `fab demo` prints it), sliced for USB."""
    import profiles
    import slicer
    from fab.demo import relief_stage
    from fab.solid import make_solid
    from slicer import gcode

    folder = tmp_path_factory.mktemp("demo")
    maps, _ = relief_stage(folder)
    printer, material = profiles.load_printer("ultimaker2"), profiles.load_material("pla")
    solid = make_solid(maps.final, printer, width_mm=20.0, relief_mm=3.0, base_mm=2.0)
    text, _ = gcode.render(slicer.slice_solid(solid, printer, material, slicer.SliceSettings()), "usb")
    path = folder / "relief.gcode"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def octoprint(tmp_path_factory):
    proc, url = H.start_octoprint(tmp_path_factory.mktemp("octoprint"))
    yield url
    H.stop(proc)


@pytest.fixture(scope="module")
def moonraker(tmp_path_factory):
    proc, url = H.start_moonraker(tmp_path_factory.mktemp("moonraker"))
    yield url
    H.stop(proc)


def _png(data: bytes) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)


def test_octoprint_prints_the_demo_gcode_to_the_end(octoprint, demo_gcode, tmp_path):
    config = tmp_path / "config"
    log = tmp_path / "traffic.log"
    res = run_fab("print", demo_gcode, "--octoprint", octoprint, "--api-key", H.API_KEY, "--log", log,
                  env={"XDG_CONFIG_HOME": str(config)}, timeout=600)
    assert res.returncode == 0, res.stderr
    assert f"printed {demo_gcode.name} on OctoPrint" in res.stdout
    last = [line for line in res.stderr.splitlines() if "%" in line][-1]
    assert "100.0 %" in last and "layer" in last and "hot end" in last, last
    # OctoPrint itself says the job ran to its end and counts a successful print of the file
    job = H.call(octoprint + "/api/job")
    assert job["job"]["file"]["name"] == demo_gcode.name and job["progress"]["completion"] == pytest.approx(100)
    assert job["progress"]["filepos"] == demo_gcode.stat().st_size
    info = H.call(octoprint + f"/api/files/local/{demo_gcode.name}")
    assert info["prints"]["success"] >= 1
    # the key is remembered for the URL, readable by the user alone, and in no log
    keys = config / "fab" / "hosts.json"
    assert stat.S_IMODE(keys.stat().st_mode) == 0o600
    assert json.loads(keys.read_text())[octoprint]["api_key"] == H.API_KEY
    assert H.API_KEY not in log.read_text() and "POST /api/files/local" in log.read_text()
    # and used again without --api-key
    res = run_fab("print", demo_gcode, "--octoprint", octoprint, env={"XDG_CONFIG_HOME": str(config)}, timeout=600)
    assert res.returncode == 0, res.stderr


def test_ctrl_c_cancels_the_job_through_octoprint(octoprint, demo_gcode, tmp_path):
    H.call(octoprint + "/api/printer/command", "POST", {"command": "M220 S100"})  # a slow job, to interrupt
    try:
        env = dict(os.environ, PYTHONPATH=str(REPO), XDG_CONFIG_HOME=str(tmp_path))
        proc = subprocess.Popen([sys.executable, "-m", "fab", "print", str(demo_gcode), "--octoprint", octoprint,
                                 "--api-key", H.API_KEY], cwd=REPO, env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 120
        while H.call(octoprint + "/api/job")["state"] != "Printing":
            assert time.monotonic() < deadline and proc.poll() is None, "the job did not start"
            time.sleep(0.2)
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
        assert proc.returncode == 2, err
        assert "cancelling through OctoPrint" in err and "cancelled" in err.splitlines()[-1], err
        state = H.call(octoprint + "/api/job")
        assert state["state"] == "Operational" and (state["progress"]["completion"] or 0) < 100
        assert H.call(octoprint + f"/api/files/local/{demo_gcode.name}")["prints"]["failure"] >= 1
    finally:
        H.call(octoprint + "/api/printer/command", "POST", {"command": "M220 S10000"})


def test_octoprint_errors_are_one_line_each(octoprint, demo_gcode, tmp_path):
    env = {"XDG_CONFIG_HOME": str(tmp_path)}
    assert_one_line_error(run_fab("print", demo_gcode, "--octoprint", octoprint, "--api-key", "wrong", env=env),
                          octoprint, "API key")
    assert_one_line_error(run_fab("print", demo_gcode, "--octoprint", octoprint, env=env), "needs an API key")
    text_file = tmp_path / "relief.txt"
    text_file.write_bytes(demo_gcode.read_bytes())
    assert_one_line_error(run_fab("print", text_file, "--octoprint", octoprint, "--api-key", H.API_KEY, env=env),
                          "415", ".gcode")
    closed = f"http://127.0.0.1:{H.free_port()}"
    assert_one_line_error(run_fab("print", demo_gcode, "--octoprint", closed, "--api-key", H.API_KEY, env=env),
                          closed, "cannot reach OctoPrint")
    H.call(octoprint + "/api/connection", "POST", {"command": "disconnect"})
    try:
        assert_one_line_error(run_fab("print", demo_gcode, "--octoprint", octoprint, "--api-key", H.API_KEY, env=env),
                              "409", "not operational")
    finally:
        H.call(octoprint + "/api/connection", "POST", {"command": "connect", "port": "VIRTUAL"})
        deadline = time.monotonic() + 30
        while H.call(octoprint + "/api/connection")["current"]["state"] != "Operational" and time.monotonic() < deadline:
            time.sleep(0.2)
        H.call(octoprint + "/api/printer/command", "POST", {"command": "M220 S10000"})
    assert not (tmp_path / "fab" / "hosts.json").exists()  # a refused key is not remembered


def test_moonraker_lists_the_upload_with_its_metadata_and_thumbnail(moonraker, demo_gcode, tmp_path):
    from printer.hosts.moonraker import Moonraker
    from slicer.thumbnail import read_gcode_thumbnails

    res = run_fab("print", demo_gcode, "--moonraker", moonraker, env={"XDG_CONFIG_HOME": str(tmp_path)})
    # no Klipper behind this Moonraker: the file is stored, and fab says the print did not start
    assert_one_line_error(res, moonraker, "Klipper did not start it")
    client = Moonraker(moonraker)
    listed = {f["path"]: f for f in client.files()}
    assert listed[demo_gcode.name]["size"] == demo_gcode.stat().st_size
    meta = client.metadata(demo_gcode.name)
    assert meta["size"] == demo_gcode.stat().st_size
    assert meta["first_layer_extr_temp"] == 210 and meta["first_layer_bed_temp"] == 60
    thumbs = {(t["width"], t["height"]): t for t in meta["thumbnails"]}
    assert set(thumbs) == {(300, 300), (32, 32)}
    ours = read_gcode_thumbnails(demo_gcode.read_text())
    for size, t in thumbs.items():
        served = _png(client.thumbnail(t["relative_path"]))
        assert served.shape[:2] == size[::-1]
        assert np.array_equal(served, _png(ours[size]))  # what Mainsail shows is fab's own picture
    # the job's state needs Klipper: one line saying so
    from fab.errors import FabError

    with pytest.raises(FabError, match="no Klipper connected"):
        client.status(demo_gcode.name)


def test_moonraker_refuses_a_wrong_key_in_one_line(moonraker, demo_gcode, tmp_path):
    res = run_fab("print", demo_gcode, "--moonraker", moonraker, "--api-key", "wrong",
                  env={"XDG_CONFIG_HOME": str(tmp_path)})
    assert_one_line_error(res, moonraker, "refused the API key")
