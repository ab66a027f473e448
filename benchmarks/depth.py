"""Accuracy of depth from photos: a synthetic hand-held phone sequence, and the Middlebury Motorcycle
pair next to plain OpenCV StereoSGBM.

- hand-held: 6 views rendered from the Motorcycle photo and its ground truth (benchmarks/handheld.py:
  rotations 1–3°, translations 1–5 cm, exposure and white balance, noise, JPEG 85, 741×500 with
  EXIF focal length; disocclusions left as holes), read from the JPEG files like any phone photos.
- Motorcycle: the rectified lab pair, fab's photo path with its own SfM poses (not the dataset's
  calibration) against plain StereoSGBM on the pair with the true calibration.

Scores against the ground-truth disparity of the reference: bad-2.0 (% of pixels with ground truth
off by > 2 px) over all pixels (holes filled) and over measured pixels, the fraction measured,
wall time, peak memory (the child process's maximum resident set), and determinism: each case runs
twice in fresh processes, once pinned to one core with one OpenCV thread and once on every core,
and the written files must be identical byte for byte. fab's depth has no scale (SfM is up to
scale): its disparity is d = a · depth + b with a, b fitted by least squares on the measured pixels
that have ground truth (depth is inverse distance, so disparity is affine in it).

The machine is shared (2 cores, several jobs): times are pessimistic and noisy; the load average is
printed beside them.

Usage: python -m benchmarks depth [--views N] [--seed S]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

TARGETS = {
    "hand-held": {"measured_pct": 90.0, "bad2_pct": 8.0, "time_s": 10.0},
    "Motorcycle": {"bad2_pct": 5.0},
}


def plain_sgbm(left_bgr, right_bgr, num_disp_px: int = 64, block_px: int = 5) -> np.ndarray:
    """OpenCV's StereoSGBM as its documentation suggests, on the rectified pair (NaN = no value)."""
    m = cv2.StereoSGBM_create(
        minDisparity=0, numDisparities=num_disp_px, blockSize=block_px,
        P1=8 * 3 * block_px**2, P2=32 * 3 * block_px**2, disp12MaxDiff=1,
        uniquenessRatio=10, speckleWindowSize=100, speckleRange=2,
    )
    d = m.compute(left_bgr, right_bgr).astype(np.float32) / 16.0
    d[d < 0] = np.nan
    return d


def score(disparity, gt, valid_gt, mask=None) -> dict:
    """bad-2.0, mean error and coverage over the ground-truth pixels (``mask``: where scored)."""
    has = np.isfinite(disparity) & valid_gt
    if mask is not None:
        has &= mask
    err = np.abs(disparity[has] - gt[has])
    return {
        "bad2_pct": 100.0 * float((err > 2.0).mean()),
        "mean_px": float(err.mean()),
        "coverage_pct": 100.0 * float(has.sum() / valid_gt.sum()),
    }


def fit_disparity(depth, gt, mask) -> tuple[float, float]:
    A = np.stack([depth[mask], np.ones(int(mask.sum()))], axis=1).astype(np.float64)
    (a, b), *_ = np.linalg.lstsq(A, gt[mask].astype(np.float64), rcond=None)
    return float(a), float(b)


def _photos(case: str, folder: Path, views: int, seed: int = 0) -> list[Path]:
    from benchmarks import handheld
    from fab.sample import motorcycle

    s = motorcycle()
    if case == "hand-held":
        return handheld.write_views(handheld.handheld_views(s.left_bgr, s.disparity_px, n_views=views, seed=seed), folder)
    paths = [folder / "left.png", folder / "right.png"]
    cv2.imwrite(str(paths[0]), s.left_bgr)
    cv2.imwrite(str(paths[1]), s.right_bgr)
    return paths


def _one(case: str, out: Path, views: int, seed: int = 0) -> dict:
    """One run in this process: fab depth on the case's photos, written to ``out``; its figures."""
    import pycolmap

    pycolmap.logging.minloglevel = 3
    from fab.depth.sequence import depth_from_photos
    from fab.depth.write import write_depth
    from fab.sample import motorcycle

    s = motorcycle()
    with tempfile.TemporaryDirectory(prefix="fab-bench-depth-") as tmp:
        paths = _photos(case, Path(tmp), views, seed)
        t0, c0 = time.perf_counter(), time.process_time()
        depth = depth_from_photos(paths)
        write_depth(depth, out)
        seconds, cpu_s = time.perf_counter() - t0, time.process_time() - c0
    gt, valid = s.disparity_px, s.valid
    a, b = fit_disparity(depth.depth, gt, valid & depth.valid_mask)
    fab_disp = a * depth.depth + b
    result = {
        "time_s": seconds,
        "cpu_s": cpu_s,
        "peak_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "measured_pct": 100.0 * float(depth.valid_mask.mean()),
        "all": score(fab_disp, gt, valid),
        "measured": score(fab_disp, gt, valid, depth.valid_mask),
        "source": depth.source,
        "views": [(name, round(100 * share, 1)) for name, share in depth.views],
    }
    if case == "Motorcycle":
        plain = plain_sgbm(s.left_bgr, s.right_bgr)
        both = np.isfinite(plain) & depth.valid_mask
        result["plain"] = score(plain, gt, valid)
        result["fab_on_both"] = score(fab_disp, gt, valid, both)
        result["plain_on_both"] = score(plain, gt, valid, both)
    return result


def _run_child(case: str, out: Path, views: int, one_core: bool, seed: int = 0) -> dict:
    env = dict(os.environ, OPENCV_FOR_THREADS_NUM="1" if one_core else str(os.cpu_count() or 2))
    root = Path(__file__).resolve().parents[1]
    env["PYTHONPATH"] = str(root) + os.pathsep + env.get("PYTHONPATH", "")
    cmd = [sys.executable, "-m", "benchmarks", "depth", "--one", case, "--out", str(out), "--views", str(views), "--seed", str(seed)]
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=root,
                       preexec_fn=(lambda: os.sched_setaffinity(0, {0})) if one_core else None)
    if r.returncode != 0:
        raise SystemExit(f"benchmark run failed: {r.stderr.strip().splitlines()[-1] if r.stderr.strip() else r.returncode}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def main(argv) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks depth")
    parser.add_argument("--views", type=int, default=6, help="views of the hand-held sequence (5–8)")
    parser.add_argument("--seed", type=int, default=0,
                        help="the hand-held sequence's random poses, looks and noise (0, the benchmark; "
                             "the depth settings were chosen on 1 and 2)")
    parser.add_argument("--one", help=argparse.SUPPRESS)
    parser.add_argument("--out", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.one:
        print(json.dumps(_one(args.one, Path(args.out), args.views, args.seed)))
        return 0

    print(f"depth from photos; machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} "
          "(shared: times are pessimistic)")
    with tempfile.TemporaryDirectory(prefix="fab-bench-depth-") as tmp:
        for case in ("hand-held", "Motorcycle"):
            runs = []
            for k, one_core in enumerate((False, True)):
                out = Path(tmp) / f"{case}-{k}" / "DEPTH.png"
                runs.append(_run_child(case, out, args.views, one_core, args.seed))
            files = [sorted((Path(tmp) / f"{case}-{k}").iterdir()) for k in range(2)]
            same = [p.name for p in files[0]] == [p.name for p in files[1]] and all(
                a.read_bytes() == b.read_bytes() for a, b in zip(*files))
            r = runs[0]
            print(f"\n{case}: {r['source']}; measured by each photo: "
                  + ", ".join(f"{n} {p:.0f} %" for n, p in r["views"]))
            print(f"  fab, all pixels (holes filled)   bad-2.0 {r['all']['bad2_pct']:5.2f} %   mean {r['all']['mean_px']:5.2f} px")
            print(f"  fab, measured pixels only        bad-2.0 {r['measured']['bad2_pct']:5.2f} %   mean {r['measured']['mean_px']:5.2f} px"
                  f"   {r['measured_pct']:5.1f} % of pixels measured")
            if "plain" in r:
                p, fb, pb = r["plain"], r["fab_on_both"], r["plain_on_both"]
                print(f"  plain StereoSGBM (true calib.)   bad-2.0 {p['bad2_pct']:5.2f} %   mean {p['mean_px']:5.2f} px   coverage {p['coverage_pct']:5.1f} %")
                print(f"  on the {fb['coverage_pct']:.1f} % both measure: fab {fb['bad2_pct']:.2f} %, plain {pb['bad2_pct']:.2f} % "
                      f"bad-2.0 (ratio {fb['bad2_pct'] / max(pb['bad2_pct'], 1e-9):.2f})")
            print(f"  time {runs[0]['time_s']:.2f} s on every core ({runs[0]['cpu_s']:.2f} s CPU), "
                  f"{runs[1]['time_s']:.2f} s on one; "
                  f"peak memory {max(x['peak_mib'] for x in runs):.0f} MiB; "
                  f"rerun on one core {'identical, byte for byte' if same else 'DIFFERENT'}")
            target = TARGETS[case]
            checks = [("bad-2.0 (all pixels)", r["all"]["bad2_pct"], target["bad2_pct"], "≤")]
            if "measured_pct" in target:
                checks.append(("measured", r["measured_pct"], target["measured_pct"], "≥"))
                checks.append(("time", r["time_s"], target["time_s"], "≤"))
            if "plain" in r:
                checks.append(("bad-2.0 vs plain on pixels both measure", r["fab_on_both"]["bad2_pct"],
                               r["plain_on_both"]["bad2_pct"], "≤"))
            for name, value, bound, op in checks:
                ok = value <= bound if op == "≤" else value >= bound
                print(f"  target {name} {op} {bound:.2f}: {value:.2f}, {'met' if ok else 'NOT met'}")
            print(f"  target identical rerun: {'met' if same else 'NOT met'}")
    return 0
