"""Moonraker's HTTP API (Klipper's API server): upload and start, follow, cancel; list files.

Endpoints (Moonraker's documented API): ``POST /server/files/upload`` (multipart, ``root=gcodes``,
``print=true``), ``GET /printer/objects/query?print_stats&virtual_sdcard&extruder&heater_bed``,
``POST /printer/print/cancel``, ``GET /server/files/list``, ``GET /server/files/metadata``.
A key, where Moonraker asks for one, goes in the ``X-Api-Key`` header.
"""

from __future__ import annotations

from printer.hosts.http import HostError, Http, multipart
from printer.hosts.job import HostStatus

ERRORS = {
    401: "Moonraker wants an API key (401): give --api-key KEY (Mainsail/Fluidd: Settings > API key), "
         "or add this machine to [authorization] trusted_clients",
    403: "Moonraker refused the API key (403): check --api-key, or [authorization] trusted_clients",
    503: "Moonraker says Klipper is not ready (503): check Klipper's state in Mainsail or Fluidd (FIRMWARE_RESTART)",
}
# print_stats.state -> fab's host states
STATES = {"standby": "idle", "printing": "printing", "paused": "paused", "complete": "done",
          "cancelled": "cancelled", "error": "failed"}


class Moonraker:
    def __init__(self, url: str, api_key: str | None = None, timeout_s: float = 60.0):
        self.url = url
        self.http = Http(url, {"X-Api-Key": api_key} if api_key else {}, timeout_s=timeout_s, what="Moonraker")

    def _check(self, reply, doing: str):
        if 200 <= reply.status < 300:
            data = reply.data
            return data.get("result") if isinstance(data, dict) and "result" in data else data
        said = reply.error_text()
        known = ERRORS.get(reply.status)
        if reply.status == 401 and "X-Api-Key" in self.http.headers:
            known = ERRORS[403].replace("403", "401")
        if known:
            raise HostError(self.url, known + (f" — it said: {said}" if said and reply.status == 503 else ""))
        raise HostError(self.url, f"Moonraker could not {doing} ({reply.status}{': ' + said if said else ''})")

    def upload(self, name: str, data: bytes, start: bool = False) -> dict:
        body, kind = multipart({"root": "gcodes", "print": "true" if start else "false"}, "file", name, data)
        result = self._check(self.http.request("POST", "/server/files/upload", body=body, content_type=kind),
                             f"take {name}")
        return result or {}

    def submit(self, name: str, data: bytes) -> None:
        """Upload and start in one request (``print=true``), as slicers send a job to Moonraker."""
        result = self.upload(name, data, start=True)
        if not result.get("print_started"):
            queued = " (Moonraker queued it: start the queue in Mainsail or Fluidd)" if result.get("print_queued") else ""
            raise HostError(self.url, f"Moonraker stored {name} but Klipper did not start it{queued}: "
                                      "is Klipper running, ready and idle?")

    def cancel(self) -> None:
        self._check(self.http.request("POST", "/printer/print/cancel"), "cancel the job")

    def status(self, name: str) -> HostStatus:
        query = {"print_stats": "", "virtual_sdcard": "", "extruder": "", "heater_bed": ""}
        reply = self.http.request("GET", "/printer/objects/query", query=query)
        if reply.status == 404:  # Moonraker adds the printer's endpoints once Klipper has connected
            raise HostError(self.url, "Moonraker has no Klipper connected (404): start Klipper, and check "
                                      "klippy_uds_address in moonraker.conf")
        result = self._check(reply, "report the job") or {}
        s = result.get("status") or {}
        stats, sd = s.get("print_stats") or {}, s.get("virtual_sdcard") or {}
        ext, bed = s.get("extruder") or {}, s.get("heater_bed") or {}
        this_file = stats.get("filename") == name
        return HostStatus(
            STATES.get(stats.get("state"), "idle") if this_file else "idle",
            file_name=stats.get("filename"),
            file_position_bytes=sd.get("file_position") if this_file else None,
            print_time_s=stats.get("print_duration"),
            hotend_c=ext.get("temperature"), hotend_target_c=ext.get("target"),
            bed_c=bed.get("temperature"), bed_target_c=bed.get("target"),
            message=stats.get("message") or "")

    def files(self) -> list:
        return self._check(self.http.request("GET", "/server/files/list", query={"root": "gcodes"}), "list the files") or []

    def metadata(self, name: str) -> dict:
        return self._check(self.http.request("GET", "/server/files/metadata", query={"filename": name}),
                           f"read {name}'s metadata") or {}

    def thumbnail(self, relative_path: str) -> bytes:
        """A thumbnail's PNG, by the ``relative_path`` its metadata gives (beside the file)."""
        import urllib.parse
        import urllib.request

        url = f"{self.http.base_url}/server/files/gcodes/{urllib.parse.quote(relative_path)}"
        req = urllib.request.Request(url, headers=self.http.headers)
        try:
            with urllib.request.urlopen(req, timeout=self.http.timeout_s) as resp:
                return resp.read()
        except OSError as err:
            raise HostError(self.url, f"Moonraker could not send the thumbnail {relative_path} ({err})") from None
