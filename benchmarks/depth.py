"""Accuracy of depth from photos on real data: the Middlebury Motorcycle pair (scikit-image).

fab's photo path (its own SfM poses, not the dataset's calibration; rectify, SGBM, checks, filling)
against plain OpenCV StereoSGBM on the already rectified pair with the true calibration, both scored
against the ground-truth disparity: bad-2.0 (% of pixels with ground truth off by > 2 px), mean
absolute error (px), coverage (% of ground-truth pixels with a value) and time.

fab's depth has no scale (SfM is up to scale), so its disparity is recovered as d = a · depth + b with
a, b fitted by least squares on the measured pixels that have ground truth (depth is inverse distance,
so disparity is affine in it). Timings are on a shared machine: noisy.

Usage: python -m benchmarks depth [--repeat N]
"""

from __future__ import annotations

import argparse
import os
import time

import cv2
import numpy as np

TARGET_BAD2_PCT = 10.0
TARGET_TIME_S = 3.0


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
        "coverage_pct": 100.0 * has.sum() / valid_gt.sum(),
    }


def fit_disparity(depth, gt, mask) -> tuple[float, float]:
    A = np.stack([depth[mask], np.ones(int(mask.sum()))], axis=1).astype(np.float64)
    (a, b), *_ = np.linalg.lstsq(A, gt[mask].astype(np.float64), rcond=None)
    return float(a), float(b)


def main(argv) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks depth")
    parser.add_argument("--repeat", type=int, default=3, help="runs of the photo path; the fastest is reported")
    args = parser.parse_args(argv)

    import pycolmap

    pycolmap.logging.minloglevel = 2  # COLMAP's own log would drown the figures
    from fab.depth.sequence import depth_from_images
    from fab.sample import motorcycle

    s = motorcycle()
    gt, valid = s.disparity_px, s.valid
    h, w = gt.shape
    print(f"Middlebury Motorcycle (scikit-image) {w}×{h}, {valid.sum()} px with ground truth; 2 cores shared, timings noisy")

    times, cpu_times, stages = [], [], {}
    for _ in range(max(1, args.repeat)):
        marks = []
        t0, c0 = time.perf_counter(), time.process_time()
        depth = depth_from_images([s.left_bgr, s.right_bgr], ["left", "right"],
                                  progress=lambda stage, _f: marks.append((stage, time.perf_counter())))
        end = time.perf_counter()
        times.append(end - t0)
        cpu_times.append(time.process_time() - c0)
        if times[-1] == min(times):  # the stage split of the fastest run
            stages = {}
            for (stage, t), (_, t_next) in zip(marks, marks[1:] + [("end", end)]):
                stages[stage] = stages.get(stage, 0.0) + t_next - t
    a, b = fit_disparity(depth.depth, gt, valid & depth.valid_mask)
    fab_disp = a * depth.depth + b
    filled = score(fab_disp, gt, valid)
    measured = score(fab_disp, gt, valid, depth.valid_mask)

    t0 = time.perf_counter()
    plain = plain_sgbm(s.left_bgr, s.right_bgr)
    plain_s = time.perf_counter() - t0
    base = score(plain, gt, valid)

    def line(name, r, t_s):
        return (f"{name:<44} bad-2.0 {r['bad2_pct']:5.2f} %   mean {r['mean_px']:5.2f} px   "
                f"coverage {r['coverage_pct']:5.1f} %   time {t_s:5.2f} s")

    print(f"fab disparity recovered as d = {a:.4g} · depth + {b:.3g} (least squares on measured pixels; SfM has no scale)")
    print(line("fab photo path, all pixels (holes filled)", filled, min(times)))
    print(line("fab photo path, measured pixels only", measured, min(times)))
    print(line("plain OpenCV StereoSGBM, true calibration", base, plain_s))
    print(f"fab photo path times: {', '.join(f'{t:.2f}' for t in times)} s wall, "
          f"{', '.join(f'{t:.2f}' for t in cpu_times)} s CPU (all threads); load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print("fastest run by stage: " + ", ".join(f"{k} {v:.2f} s" for k, v in stages.items()))
    ok = filled["bad2_pct"] <= TARGET_BAD2_PCT and min(times) <= TARGET_TIME_S
    print(f"target: ≤ {TARGET_BAD2_PCT:.0f} % bad-2.0 (all pixels) in ≤ {TARGET_TIME_S:.0f} s: "
          f"{'met' if ok else 'NOT met'}; ratio bad-2.0 fab/plain {filled['bad2_pct'] / base['bad2_pct']:.2f}")
    return 0
