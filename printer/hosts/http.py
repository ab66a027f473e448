"""The little HTTP a print host needs, on the standard library's urllib: JSON in and out, one
multipart upload, and errors as one line naming the server.

urllib does all of this (no dependency needed): the hosts speak plain HTTP/1.1 on a LAN, one
request at a time, with no sessions or streaming.
"""

from __future__ import annotations

import json
import time
import urllib.error
import urllib.parse
import urllib.request
import uuid
from collections import deque
from dataclasses import dataclass

from fab.errors import FabError


class HostError(FabError):
    """The host refused or failed a request; ``path`` is the host's URL."""


@dataclass(frozen=True)
class Reply:
    status: int
    data: object  # parsed JSON, or the text where the body is not JSON

    def error_text(self) -> str:
        d = self.data
        if isinstance(d, dict):
            err = d.get("error")
            if isinstance(err, dict):  # Moonraker: {"error": {"code", "message"}}
                err = err.get("message")
            if err:
                return str(err)
        return str(d).strip()[:200] if d else ""


class Http:
    """Requests to one server (``base_url``) with fixed headers; ``traffic`` logs each request and
    reply without headers, so a key never reaches a log."""

    def __init__(self, base_url: str, headers: dict | None = None, timeout_s: float = 30.0, what: str = "the host"):
        parts = urllib.parse.urlsplit(base_url)
        if parts.scheme not in ("http", "https") or not parts.netloc:
            raise FabError(base_url, "not an http:// or https:// URL")
        self.base_url = base_url.rstrip("/")
        self.headers = dict(headers or {})
        self.timeout_s = timeout_s
        self.what = what
        self.traffic: deque = deque(maxlen=10_000)

    def request(self, method: str, path: str, *, query: dict | None = None, json_body=None,
                body: bytes | None = None, content_type: str | None = None) -> Reply:
        url = self.base_url + path + ("?" + urllib.parse.urlencode(query) if query else "")
        headers = dict(self.headers)
        if json_body is not None:
            body = json.dumps(json_body).encode()
            content_type = "application/json"
        if content_type:
            headers["Content-Type"] = content_type
        shown = path + ("?" + urllib.parse.urlencode(query) if query else "")
        self.traffic.append((time.monotonic(), "->", f"{method} {shown}" + (f" ({len(body)} bytes)" if body else "")))
        req = urllib.request.Request(url, data=body, method=method, headers=headers)
        try:
            with urllib.request.urlopen(req, timeout=self.timeout_s) as resp:
                status, raw = resp.status, resp.read()
        except urllib.error.HTTPError as err:
            status, raw = err.code, err.read()
        except (urllib.error.URLError, OSError) as err:
            reason = getattr(err, "reason", err)
            self.traffic.append((time.monotonic(), "··", f"no reply: {reason}"))
            raise HostError(self.base_url, f"cannot reach {self.what} ({reason}): is it running, and is the URL right?") from None
        try:
            data = json.loads(raw) if raw else None
        except ValueError:
            data = raw.decode("utf-8", "replace")
        self.traffic.append((time.monotonic(), "<-", f"{status} {_short(data)}"))
        return Reply(status, data)


def _short(data) -> str:
    text = json.dumps(data) if not isinstance(data, str) else data
    return text if len(text) <= 300 else text[:300] + "…"


def multipart(fields: dict, file_field: str, filename: str, data: bytes,
              file_type: str = "application/octet-stream") -> tuple[bytes, str]:
    """(body, content type) of a multipart/form-data upload of one file and some text fields."""
    boundary = "fab-" + uuid.uuid4().hex
    out = []
    for name, value in fields.items():
        out.append(f'--{boundary}\r\nContent-Disposition: form-data; name="{name}"\r\n\r\n{value}\r\n'.encode())
    quoted = filename.replace('"', "%22")
    out.append(f'--{boundary}\r\nContent-Disposition: form-data; name="{file_field}"; filename="{quoted}"\r\n'
               f"Content-Type: {file_type}\r\n\r\n".encode())
    out.append(data)
    out.append(f"\r\n--{boundary}--\r\n".encode())
    return b"".join(out), f"multipart/form-data; boundary={boundary}"
