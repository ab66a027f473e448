"""`python -m benchmarks tui`: how long the relief previews take to follow a parameter change in the
terminal UI (target: within 200 ms), at 80×24 and at 200×60, and how long the full-resolution maps
take when the person moves on.

The app runs headless under Textual's pilot on the embedded sample; each change is typed into the α
field, committed with Enter, and timed from the change to the new previews on screen (the figure the relief step shows).
Config and log go to a temporary folder. The machine may be shared: the figures are wall clock and
noisy; the median says more than the maximum.
"""

from __future__ import annotations

import asyncio
import os
import statistics
import tempfile
import time

CHANGES = ["1.5", "0.5", "2", "1.25", "0.75", "3", "1", "2.5"]
TARGET_MS = 200.0


async def _measure(size) -> dict:
    from fab.tui.app import FabApp

    with tempfile.TemporaryDirectory() as tmp:
        os.environ["XDG_CONFIG_HOME"] = os.path.join(tmp, "config")
        os.environ["XDG_STATE_HOME"] = os.path.join(tmp, "state")
        app = FabApp(start_dir=tmp, out_dir=os.path.join(tmp, "out"))
        async with app.run_test(size=size) as pilot:
            async def until(condition, timeout_s=60.0):
                end = time.monotonic() + timeout_s
                while not condition():
                    if time.monotonic() > end:
                        raise RuntimeError("the app did not get there")
                    await pilot.pause(0.02)

            await pilot.press("s")
            await until(lambda: app.depth is not None)
            await pilot.press("ctrl+n")
            await until(lambda: app.preview_depth is app.depth)
            relief = app.step("relief")
            for value in CHANGES:
                count = len(relief.latencies_s)
                await pilot.click("#p-alpha")
                await pilot.press("end", "ctrl+u", *value, "enter")  # a value counts once committed
                await until(lambda: len(relief.latencies_s) > count and not relief.busy())
            rows, cols = app.depth.depth.shape
            await pilot.press("escape")
            t0 = time.perf_counter()
            await pilot.press("ctrl+n")
            await until(lambda: app.current == "mesh")
            full_s = time.perf_counter() - t0
            # one latency a change: from Enter to the new previews on screen
            return {"latencies_ms": [1000 * s for s in relief.latencies_s], "full_s": full_s, "size_px": (cols, rows)}


def main(argv) -> int:
    print("tui: relief previews after a parameter change, and the full maps on moving on")
    print(f"load average now: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    worst = 0.0
    for size in [(80, 24), (200, 60)]:
        result = asyncio.run(_measure(size))
        lat = result["latencies_ms"]
        median, top = statistics.median(lat), max(lat)
        worst = max(worst, median)
        cols, rows = result["size_px"]
        print(f"terminal {size[0]}×{size[1]}: preview after a change: median {median:.0f} ms, max {top:.0f} ms "
              f"over {len(lat)} previews (target {TARGET_MS:.0f} ms: median/target = {median / TARGET_MS:.2f}); "
              f"full resolution {cols}×{rows} px on moving on (incl. writing the maps): {result['full_s']:.2f} s")
    return 0
