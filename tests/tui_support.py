"""Shared by the tests/test_tui_*.py modules: an isolated config/log, and the screen as text."""

from __future__ import annotations

import pytest


@pytest.fixture
def isolated(tmp_path, monkeypatch):
    """Config and log under tmp_path; outputs and the file tree in their own folders there."""
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path / "run"))  # the job server's socket
    (tmp_path / "run").mkdir()
    (tmp_path / "photos").mkdir()
    return tmp_path


def screen_text(app) -> str:
    """What the terminal shows, as plain text lines."""
    return "\n".join("".join(seg.text for seg in strip) for strip in app.screen._compositor.render_strips())


async def wait_for(pilot, condition, timeout_s: float = 30.0, step_s: float = 0.05):
    """Let the app run until ``condition()`` holds; fail with the screen if it never does."""
    import time

    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        await pilot.pause(step_s)
        if condition():
            return
    raise AssertionError("timed out; the screen shows:\n" + screen_text(pilot.app))


def async_test(fn):
    """Run an ``async def`` test with asyncio (no async plugin needed); fixtures pass through."""
    import asyncio
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        return asyncio.run(fn(*args, **kwargs))

    return wrapper
