"""OctoPrint's REST API: upload a file, select and start it, follow the job, cancel it.

Endpoints (OctoPrint's documented API): ``POST /api/files/local`` (multipart upload),
``POST /api/files/local/NAME`` (``select`` with ``print``), ``GET /api/job``, ``GET /api/printer``,
``POST /api/job`` (``cancel``). The key goes in the ``X-Api-Key`` header.
"""

from __future__ import annotations

import urllib.parse

from printer.hosts.http import HostError, Http, multipart
from printer.hosts.job import HostStatus

# What OctoPrint's status codes mean for the operator, by request.
ERRORS = {
    401: "OctoPrint refused the API key (401): copy it from OctoPrint's Settings > API or your user's Application Keys",
    403: "OctoPrint refused the API key (403): copy it from OctoPrint's Settings > API or your user's Application Keys",
    409: "OctoPrint says the printer is not operational (409): connect it in OctoPrint, and wait for any print to end",
    415: "OctoPrint refused the file type (415): the file must end in .gcode",
}


class OctoPrint:
    def __init__(self, url: str, api_key: str, timeout_s: float = 60.0):
        if not api_key:
            raise HostError(url, "OctoPrint needs an API key (--api-key KEY, from OctoPrint's Settings > API)")
        self.url = url
        self.http = Http(url, {"X-Api-Key": api_key}, timeout_s=timeout_s, what="OctoPrint")

    def _check(self, reply, doing: str):
        if 200 <= reply.status < 300:
            return reply.data
        said = reply.error_text()
        known = ERRORS.get(reply.status)
        if known:
            raise HostError(self.url, known + (f" — it said: {said}" if said and reply.status in (409,) else ""))
        raise HostError(self.url, f"OctoPrint could not {doing} ({reply.status}{': ' + said if said else ''})")

    def upload(self, name: str, data: bytes) -> None:
        # The printer must be there before a file is worth sending: 409 now rather than after it.
        self._check(self.http.request("GET", "/api/printer"), "report the printer's state")
        body, kind = multipart({"select": "false", "print": "false"}, "file", name, data)
        self._check(self.http.request("POST", "/api/files/local", body=body, content_type=kind), f"take {name}")

    def submit(self, name: str, data: bytes) -> None:
        self.upload(name, data)
        self.start(name)

    def start(self, name: str) -> None:
        path = "/api/files/local/" + urllib.parse.quote(name)
        self._check(self.http.request("POST", path, json_body={"command": "select", "print": True}),
                    f"start {name}")

    def cancel(self) -> None:
        reply = self.http.request("POST", "/api/job", json_body={"command": "cancel"})
        if reply.status != 409:  # 409: nothing is printing any more, which is what was wanted
            self._check(reply, "cancel the job")

    def status(self, name: str) -> HostStatus:
        job = self._check(self.http.request("GET", "/api/job"), "report the job") or {}
        reply = self.http.request("GET", "/api/printer", query={"exclude": "sd"})
        printer = self._check(reply, "report the printer") if reply.status != 409 else {}
        flags = (printer.get("state") or {}).get("flags") or {}
        text = (printer.get("state") or {}).get("text") or job.get("state") or ""
        progress = job.get("progress") or {}
        this_file = ((job.get("job") or {}).get("file") or {}).get("name") == name
        if reply.status == 409 or flags.get("error") or flags.get("closedOrError"):
            state = "failed"
            text = (printer.get("state") or {}).get("error") or text or "the printer is not operational any more"
        elif flags.get("paused") or flags.get("pausing"):
            state = "paused"
        elif flags.get("printing") or flags.get("cancelling") or flags.get("finishing"):
            state = "printing"
        elif this_file and (progress.get("completion") or 0) >= 100:
            state = "done"
        else:
            state = "idle"
        temps = printer.get("temperature") or {}
        tool, bed = temps.get("tool0") or {}, temps.get("bed") or {}
        return HostStatus(
            state, file_name=name if this_file else None,
            file_position_bytes=progress.get("filepos") if this_file else None,
            print_time_s=progress.get("printTime"), time_left_s=progress.get("printTimeLeft"),
            hotend_c=tool.get("actual"), hotend_target_c=tool.get("target"),
            bed_c=bed.get("actual"), bed_target_c=bed.get("target"), message=text)
