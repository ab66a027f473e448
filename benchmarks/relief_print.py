"""`python -m benchmarks relief --print [--quick] [--relief TEXT] [--speed]`: does the relief print as it looks?

On the slicer benchmark's reliefs (the demo's D_final, the camera and the astronaut photos, 400 px
wide; 200 with --quick), printed as that benchmark prints them (100 mm wide, 3 mm relief on a 2 mm
base, 0.4 mm roads, 0.2 mm first layer then 0.1 mm, 2 walls, 20 % infill, 0.8 mm top/bottom), once
as the map is (--no-printer-aware) and once through the printer-aware step (fab.relief.printable):

- fab's own G-code (slice_solid + gcode.render, as `fab slice` makes it) judged by the slicer
  benchmark's judge against the solid it was made from: top-surface error / the layer floor and
  unfilled top skin (targets ≤ 1.10× and < 1 % with printer-aware maps), and next to it the
  benchmark's no-spill bound (what roads that never leave the cross-section can reach);
- the appearance kept: SSIM of the printable relief's shading against the original's, both lit as
  render.shaded lights D_final_shaded.png, at viewing scales of 0.25, 0.5 and 1 mm per pixel. The
  stated scale is 0.5 mm: a 100 mm print seen from 60 cm, where 0.5 mm is under 3 arcmin, about
  the finest shading a relief shows to the eye (1 arcmin is the acuity limit for black on white,
  shading differences need several). Aim ≥ 0.9;
- speed: the paper's maps at 512×384 (target ≤ 30 ms, as `python -m benchmarks relief`) and the
  printer-aware step on their D_final (target ≤ 30 ms), best of several runs.

Judging and bounds are benchmarks/slicer.py's functions (judge, judging_heights, road_bound,
reliefs): the same figures as `python -m benchmarks slicer`.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

VIEW_MM = (0.25, 0.5, 1.0)
STATED_VIEW_MM = 0.5
KINDS = ("sample", "camera", "astronaut")


def shading_ssim(original_top_mm: np.ndarray, printable_top_mm: np.ndarray, pitch_mm: float, view_mm: float,
                 base_mm: float) -> float:
    """SSIM of the two surfaces' shading (render.shaded's light) seen at ``view_mm`` per pixel."""
    from skimage.metrics import structural_similarity

    from fab.relief import render

    def view(top):
        rows, cols = top.shape
        scale = pitch_mm / view_mm
        size = (max(8, round(cols * scale)), max(8, round(rows * scale)))
        height = cv2.resize((top - base_mm).astype(np.float32), size, interpolation=cv2.INTER_AREA)
        return render.shaded(height, relief_height_px=1.0 / view_mm)  # heights in mm, 1 mm = 1/view px

    return float(structural_similarity(view(original_top_mm), view(printable_top_mm), data_range=255))


def sliced_and_judged(solid, printer, material) -> dict:
    """fab's G-code of ``solid`` judged against it, and the no-spill bound."""
    import slicer
    from benchmarks import slicer as bench
    from slicer import gcode

    settings = slicer.SliceSettings(layer_mm=bench.LAYER_MM, first_layer_mm=bench.FIRST_MM, walls=2,
                                    infill_percent=20.0, top_mm=0.8, bottom_mm=0.8)
    t0 = time.perf_counter()
    text, _ = gcode.render(slicer.slice_solid(solid, printer, material, settings), "usb")
    slice_s = time.perf_counter() - t0
    heights = bench.judging_heights(solid)
    with tempfile.TemporaryDirectory(prefix="fab-bench-relief-") as work:
        path = Path(work) / "relief.gcode"
        path.write_text(text)
        judged = bench.judge(path, solid, heights)
    bound = bench.road_bound(heights)
    return dict(judged, slice_s=slice_s, bound_ratio=bound["mae_mm"] / bound["floor_mm"], bound_unfilled=bound["unfilled"])


def speed(runs: int = 7) -> dict:
    """Best-of-``runs`` ms of the paper's maps at 512×384 and of the printer-aware step on them."""
    import profiles
    from fab.depth.files import sample_depth
    from fab.relief.params import ReliefParams
    from fab.relief.pipeline import compute_relief
    from fab.relief.printable import geometry_for, printable_relief

    sample = sample_depth()
    image = cv2.resize(sample.image_gray, (512, 384), interpolation=cv2.INTER_LINEAR)
    depth = cv2.resize(sample.depth, (512, 384), interpolation=cv2.INTER_LINEAR)
    geometry = geometry_for(profiles.load_printer("ultimaker2"), 512, 100.0, 3.0, 2.0)
    maps_ms, step_ms, maps_cpu, step_cpu = [], [], [], []
    final = compute_relief(image, depth, ReliefParams()).final  # warm-up
    printable_relief(final, geometry)
    for _ in range(runs):
        t0, c0 = time.perf_counter(), time.process_time()
        final = compute_relief(image, depth, ReliefParams()).final
        t1, c1 = time.perf_counter(), time.process_time()
        printable_relief(final, geometry)
        t2, c2 = time.perf_counter(), time.process_time()
        maps_ms.append((t1 - t0) * 1e3)
        step_ms.append((t2 - t1) * 1e3)
        maps_cpu.append((c1 - c0) * 1e3)
        step_cpu.append((c2 - c1) * 1e3)
    return dict(maps_ms=min(maps_ms), step_ms=min(step_ms), maps_cpu_ms=min(maps_cpu), step_cpu_ms=min(step_cpu))


def main(argv) -> int:
    import os

    import profiles
    from benchmarks import slicer as bench
    from fab.solid import make_solid

    quick = "--quick" in argv
    if "--speed" in argv:  # the speed figures alone
        argv = [a for a in argv if a != "--speed"]
        only = ["-"]
    else:
        only = None
    only = only or [argv[i + 1] for i, a in enumerate(argv) if a == "--relief" and i + 1 < len(argv)]
    printer = profiles.load_printer("ultimaker2")
    material = profiles.load_material("pla")
    print(f"printed reliefs: {bench.WIDTH_MM:g} mm wide, {bench.RELIEF_MM:g} mm relief, {bench.LINE_MM:g} mm roads, "
          f"{bench.LAYER_MM:g} mm layers; machine load {os.getloadavg()[0]:.1f} (timings noisy)")
    for name, relief in bench.reliefs(quick).items():
        if not any(kind in name for kind in KINDS) or (only and not any(s in name for s in only)):
            continue
        back = np.rint(np.clip(relief, 0, 1) * 65535).astype(np.uint16).astype(np.float32) / 65535.0  # as a PNG
        solids = {aware: make_solid(back, printer, width_mm=bench.WIDTH_MM, relief_mm=bench.RELIEF_MM,
                                    base_mm=bench.BASE_MM, layer_mm=bench.LAYER_MM, printer_aware=aware,
                                    first_layer_mm=bench.FIRST_MM)
                  for aware in (False, True)}
        for aware, solid in solids.items():
            r = sliced_and_judged(solid, printer, material)
            label = "printer-aware" if aware else "map as it is"
            verdict = ""
            if aware:
                ok = r["mae_mm"] / r["floor_mm"] <= 1.10 and r["unfilled"] < 0.01
                verdict = f"  target ≤ 1.10× and < 1 %: {'meets' if ok else 'MISSES'}"
            print(f"{name:38} {label:14} top MAE {r['mae_mm'] / r['floor_mm']:.3f}× floor ({r['mae_mm'] * 1000:.1f} µm), "
                  f"unfilled {100 * r['unfilled']:.2f} %; no-spill bound {r['bound_ratio']:.3f}×, "
                  f"{100 * r['bound_unfilled']:.2f} %{verdict}", flush=True)
        printable = solids[True].printable
        ssim = {v: shading_ssim(solids[False].top_mm, solids[True].top_mm, solids[True].pitch_mm, v, bench.BASE_MM)
                for v in VIEW_MM}
        print(f"{'':38} appearance: SSIM of the shading " + ", ".join(
            f"{ssim[v]:.3f} at {v:g} mm/px" + (" (stated scale, aim ≥ 0.9)" if v == STATED_VIEW_MM else "") for v in VIEW_MM))
        print(f"{'':38} {printable.report()}", flush=True)
    s = speed(3 if quick else 7)
    print(f"speed at 512×384 (best wall; CPU beside it, less hit by a shared machine): maps {s['maps_ms']:.1f} ms "
          f"(CPU {s['maps_cpu_ms']:.1f}; target ≤ 30: {'meets' if s['maps_ms'] <= 30 else 'MISSES'}), printer-aware step "
          f"{s['step_ms']:.1f} ms (CPU {s['step_cpu_ms']:.1f}; target ≤ 30: {'meets' if s['step_ms'] <= 30 else 'MISSES'})")
    return 0
