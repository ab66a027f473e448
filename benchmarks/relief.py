"""`python -m benchmarks relief [--quick] [--command-memory] [--print]` (--print: benchmarks/relief_print.py): time of
each relief map and in total, peak memory, and
the speed-up over the literal reference, at 512×384 (the paper's Table 2 size), 676×556, 1024×768
and 4032×3024, on the Motorcycle sample resized to each size, default parameters.

Each size runs in its own process (so its peak memory is its own): one warm-up, then the best and
the median of several runs (wall clock; CPU time beside it, since the machine may be shared). The
maps are also timed one by one (the total adds scaling the depth, the blend and the final range). The
literal reference is timed on a random sample of pixels (its cost is per pixel) and scaled to the
whole image; it is an estimate and says so. Above 640 px wide the fast DOF puts its blurred layers
on a coarser grid and above σ = 1.2 px the selective Gaussian runs on a shrunk image, while the
reference stays literal at full resolution.

Then (always without --quick; with --quick only if --command-memory is given) the peak memory of the
whole `fab relief` command on files at 12 MP and 50 MP (``command_memory``).
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time

SIZES = [(512, 384), (676, 556), (1024, 768), (4032, 3024)]  # width × height
TARGETS_MS = {(512, 384): 30.0, (1024, 768): 150.0, (4032, 3024): 3000.0}
MEMORY_TARGET_MIB = {(4032, 3024): 2048.0}
PAPER_S = {(512, 384): 10.44, (676, 556): 18.20}  # Table 2: man1 384×512, building 676×556
STAGES = ("depth-weighted CLAHE", "detail map", "depth of field")


def main(argv) -> int:
    quick = "--quick" in argv
    if "--print" in argv:  # does the relief print as it looks (benchmarks/relief_print.py)
        from benchmarks import relief_print

        return relief_print.main(argv)
    if "--one" in argv:
        return _one(argv)
    print("fab relief maps: D_final = DOF(α·D_base + D_detail), default parameters, Motorcycle sample")
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} "
          "(shared: figures are noisy; CPU time is less so)")
    sizes = SIZES[:2] if quick else SIZES
    for width, height in sizes:
        cmd = [sys.executable, "-m", "benchmarks", "relief", "--one", f"{width}x{height}"] + (["--quick"] if quick else [])
        result = subprocess.run(cmd, capture_output=True, text=True)
        if result.returncode != 0:
            print(f"{width}×{height}: failed: {result.stderr.strip().splitlines()[-1:]}")
            return 1
        _report(json.loads(result.stdout.strip().splitlines()[-1]))
    if "--command-memory" in argv or not quick:
        return command_memory()
    return 0


COMMAND_SIZES = [(4000, 3000), (8660, 5773)]  # 12 MP (a phone photo) and 50 MP, width × height
COMMAND_MEMORY_MIB = 2048.0


def command_memory() -> int:
    """Peak memory of the whole `fab relief IMAGE --depth DEPTH` command (reading the files, the
    maps, writing them) on a JPEG photo and a 16-bit PNG depth map at 12 MP and 50 MP, each in its
    own process; above ``fab.commands.relief.MAX_PIXELS`` the relief is made at that size."""
    import resource
    import tempfile
    from pathlib import Path

    import cv2
    import numpy as np

    from fab.commands.relief import MAX_PIXELS
    from fab.depth.files import sample_depth

    print(f"\nthe fab relief command on files (peak memory target ≤ {COMMAND_MEMORY_MIB:.0f} MiB; "
          f"worked at most at {MAX_PIXELS / 1e6:.0f} MP)")
    sample = sample_depth()
    worst = 0.0
    with tempfile.TemporaryDirectory() as tmp:
        for width, height in COMMAND_SIZES:
            photo, depth = Path(tmp) / f"p{width}.jpg", Path(tmp) / f"d{width}.png"
            cv2.imwrite(str(photo), cv2.resize((sample.image_gray * 255).astype(np.uint8), (width, height)))
            d = cv2.resize(sample.depth, (width, height))
            cv2.imwrite(str(depth), (d / d.max() * 65535).astype(np.uint16))
            del d
            code = ("import resource, sys; from fab.cli import main; rc = main(sys.argv[1:]); "
                    "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0); raise SystemExit(rc)")
            t0 = time.perf_counter()
            result = subprocess.run([sys.executable, "-c", code, "relief", str(photo), "--depth", str(depth),
                                     "-o", str(Path(tmp) / f"out{width}")], capture_output=True, text=True)
            seconds = time.perf_counter() - t0
            if result.returncode != 0:
                print(f"  {width}×{height}: failed: {result.stderr.strip().splitlines()[-1:]}")
                return 1
            peak = float(result.stdout.strip().splitlines()[-1])
            worst = max(worst, peak)
            print(f"  {width}×{height} ({width * height / 1e6:.0f} MP): peak {peak:.0f} MiB, {seconds:.1f} s — "
                  f"{'meets' if peak <= COMMAND_MEMORY_MIB else 'MISSES'} ({peak / COMMAND_MEMORY_MIB:.2f} of the target)")
    return 0 if worst <= COMMAND_MEMORY_MIB else 1


def _report(r) -> None:
    size = (r["width"], r["height"])
    print(f"\n{r['width']}×{r['height']} ({r['runs']} runs)")
    for stage in STAGES:
        print(f"  {stage:<22} {r['stage_ms'][stage]:8.1f} ms   reference ~{r['reference_s'][stage]:10.1f} s "
              f"(speed-up ~{r['reference_s'][stage] * 1e3 / max(r['stage_ms'][stage], 1e-6):,.0f}×)")
    total_ref = sum(r["reference_s"].values())
    line = (f"  total                  {r['total_ms']:8.1f} ms (median {r['total_median_ms']:.1f} ms, CPU {r['total_cpu_ms']:.1f} ms)"
            f"   reference ~{total_ref:10.1f} s (speed-up ~{total_ref * 1e3 / r['total_ms']:,.0f}×)")
    print(line)
    if size in TARGETS_MS:
        verdict = "meets" if r["total_ms"] <= TARGETS_MS[size] else "MISSES"
        print(f"  target ≤ {TARGETS_MS[size]:.0f} ms: {verdict} ({r['total_ms'] / TARGETS_MS[size]:.2f} of it)")
    if size in PAPER_S:
        print(f"  paper's Table 2 at this size: {PAPER_S[size]:.2f} s -> {PAPER_S[size] * 1e3 / r['total_ms']:,.0f}× faster")
    mem = f"  peak memory {r['peak_mib']:.0f} MiB (process; {r['peak_mib'] - r['base_mib']:.0f} MiB above the loaded inputs)"
    if size in MEMORY_TARGET_MIB:
        mem += f", target ≤ {MEMORY_TARGET_MIB[size]:.0f} MiB: {'meets' if r['peak_mib'] <= MEMORY_TARGET_MIB[size] else 'MISSES'}"
    print(mem)
    print(f"  reference estimated from {r['sample_pixels']} sampled pixels per map, scaled to {r['width'] * r['height']:,} pixels")


def _one(argv) -> int:
    import resource

    import cv2
    import numpy as np

    from fab.depth.files import sample_depth
    from fab.relief import detail, reference
    from fab.relief.params import ReliefParams
    from fab.relief.base import depth_weighted_clahe
    from fab.relief.dof import dof
    from fab.relief.pipeline import auto_focal_depth, compute_relief, detail_inputs, normalize_depth, smooth

    width, height = map(int, argv[argv.index("--one") + 1].split("x"))
    quick = "--quick" in argv
    sample = sample_depth()
    image = cv2.resize(sample.image_gray, (width, height), interpolation=cv2.INTER_LINEAR)
    depth = cv2.resize(sample.depth, (width, height), interpolation=cv2.INTER_LINEAR)
    params = ReliefParams()
    base_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0

    runs = 2 if width * height > 4e6 else (3 if quick else 7)
    px = lambda name: params.px(name, width)  # noqa: E731
    d01 = normalize_depth(depth)
    focal = auto_focal_depth(d01)
    maps = compute_relief(image, depth, params)  # warms up, and gives the DOF its input
    blended = np.float32(params.alpha) * maps.base + maps.detail
    stages = {  # each map alone
        "depth-weighted CLAHE": lambda: smooth(depth_weighted_clahe(d01, px("window_px"), params.bins, params.clip, params.spread_k, focal, params.d_max), px("smooth_sigma_px")),
        "detail map": lambda: detail_inputs(image, params, width),
        "depth of field": lambda: dof(blended, d01, px("dof_mu_px"), focal, px("coc_max_px")),
    }
    stage_ms = {s: [] for s in STAGES}
    totals, cpus = [], []
    for _ in range(runs):
        t0, c0 = time.perf_counter(), time.process_time()
        compute_relief(image, depth, params)
        totals.append((time.perf_counter() - t0) * 1e3)
        cpus.append((time.process_time() - c0) * 1e3)
        for name, fn in stages.items():
            t0 = time.perf_counter()
            fn()
            stage_ms[name].append((time.perf_counter() - t0) * 1e3)
    peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0

    # the literal reference, per pixel, on a sample of pixels
    rng = np.random.default_rng(0)
    count = 40 if quick else 120
    pixels = list(zip(rng.integers(0, height, count).tolist(), rng.integers(0, width, count).tolist()))
    scale = width * height / count

    def timed(fn):
        t = time.perf_counter()
        fn()
        return (time.perf_counter() - t) * scale

    reference_s = {
        "depth-weighted CLAHE": timed(lambda: reference.rank_ratio_literal(d01, px("window_px"), focal, pixels))
        + timed(lambda: reference.clahe_literal(d01, px("window_px"), params.bins, params.clip, pixels=pixels)),
        "detail map": timed(lambda: reference.clahe_literal(image, px("photo_window_px"), params.bins, params.photo_clip, pixels=pixels))
        + timed(lambda: reference.selective_gaussian_literal(detail.gradient_magnitude(image), px("edge_sigma_px"), params.edge_tau, pixels)),
        "depth of field": timed(lambda: reference.dof_literal(image, d01, px("dof_mu_px"), focal, px("coc_max_px"), pixels)),
    }
    print(json.dumps({
        "width": width, "height": height, "runs": runs,
        "stage_ms": {s: min(v) for s, v in stage_ms.items()},
        "total_ms": min(totals), "total_median_ms": statistics.median(totals), "total_cpu_ms": min(cpus),
        "peak_mib": peak_mib, "base_mib": base_mib, "reference_s": reference_s, "sample_pixels": count,
    }))
    return 0
