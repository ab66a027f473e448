"""`python -m benchmarks mesh`: the adaptive relief mesh against the grid and against hmm (pydelatin).

For each map (100 mm wide, 3 mm relief on a 2 mm base, meshed at the map's own resolution): the
grid's triangles, then fab's top surface and hmm run directly on the same heights at the same
bound — triangles, the max vertical error measured at every grid node against the grid mesh,
time — and the whole closed, checked solid (walls, bottom, manifold3d + trimesh checks).
Maps: the demo's D_final of the embedded sample (Middlebury Motorcycle, 741×500) resized to
1024×768 and 4032×3024, and scikit-image's "camera" photo as a heightmap at 500×375 and 1024×768.

Options: --quick (skip 4032×3024), --max-error-mm E (default: half the UM2's 0.02 mm layer).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

SOLID_RUNS = 3  # the closed solid is timed this often (median): one run is at the mercy of the load


def _maps(quick: bool):
    import cv2
    import skimage.data

    from fab.depth.files import sample_depth
    from fab.relief.params import ReliefParams
    from fab.relief.pipeline import compute_relief

    depth = sample_depth()  # the demo's D_final, as fab.demo.relief_stage computes it
    sample = compute_relief(depth.image_gray, depth.depth, ReliefParams(), depth.valid_mask).final
    camera = skimage.data.camera().astype(np.float32) / 255.0
    sizes = [("sample", sample, 1024, 768, cv2.INTER_AREA)]
    if not quick:
        sizes.append(("sample", sample, 4032, 3024, cv2.INTER_CUBIC))
    sizes += [("camera", camera, 500, 375, cv2.INTER_AREA), ("camera", camera, 1024, 768, cv2.INTER_CUBIC)]
    for name, image, cols, rows, interp in sizes:
        yield f"{name} {cols}×{rows}", np.clip(cv2.resize(image, (cols, rows), interpolation=interp), 0, 1)


def main(argv) -> int:
    import profiles

    from fab import mesh as M
    from fab.solid import make_solid

    ap = argparse.ArgumentParser(prog="python -m benchmarks mesh")
    ap.add_argument("--quick", action="store_true", help="skip the 4032×3024 map")
    ap.add_argument("--max-error-mm", type=float, default=None)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    import manifold3d  # noqa: F401
    import pydelatin  # noqa: F401
    import trimesh  # noqa: F401
    imports_s = time.perf_counter() - t0
    printer = profiles.load_printer("ultimaker2")
    bound = args.max_error_mm or M.default_max_error_mm(printer)
    print(f"mesh benchmark: 100 mm wide, 3 mm relief, 2 mm base, vertical error bound {bound * 1000:g} µm; each map "
          "meshed at its own resolution, then as `fab mesh` sizes it for the UM2")
    print(f"(times from one run on a shared 2-core machine: noisy; solid s is the median of {SOLID_RUNS} runs; importing "
          f"manifold3d, pydelatin and trimesh took {imports_s:.2f} s once, before any timing)")
    header = f"{'map':<26} {'grid tris':>10} | {'fab tris':>9} {'% grid':>6} {'err µm':>7} {'time s':>6} | " \
             f"{'hmm tris':>9} {'err µm':>7} {'time s':>6} | {'fab/hmm':>7} | {'solid tris':>10} {'solid s':>7}"
    print(header)
    print("-" * len(header))
    for name, relief in _maps(args.quick):
        cols = relief.shape[1]
        # the mesher at the map's own resolution, then the map as `fab mesh` sizes it (pitch no finer
        # than half the nozzle: 501 nodes across 100 mm)
        shapes = set()
        for label, pitch_mm in ((name, 100.0 / (cols - 1)), ("  as fab mesh", None)):
            t0 = time.perf_counter()
            solid = make_solid(relief, printer, width_mm=100.0, relief_mm=3.0, base_mm=2.0, pitch_mm=pitch_mm)
            sizing_s = time.perf_counter() - t0
            if solid.top_mm.shape in shapes:
                continue  # already at the printer's pitch
            shapes.add(solid.top_mm.shape)
            _row(f"{label} {solid.cols}×{solid.rows}" if pitch_mm is None else label, solid, bound, sizing_s)
    print("fab tris / err / time: the adaptive top surface alone; solid: the closed mesh with walls and bottom, checked by")
    print("manifold3d and trimesh (and, for the `as fab mesh` rows, the resampling by make_solid).")
    print("targets: fab/hmm <= 1.000 at the same bound; solid time <= 1.5 s at 1024×768 (the sample).")
    return 0


def _row(label, solid, bound, sizing_s):
    from pydelatin import Delatin

    from fab import mesh as M

    grid_tris = 2 * (solid.rows - 1) * (solid.cols - 1)
    t0 = time.perf_counter()
    v, t = M.top_surface(solid, bound)
    fab_s = time.perf_counter() - t0
    fab_err = M.max_vertical_error_mm(v, t, solid)

    t0 = time.perf_counter()
    tin = Delatin(solid.top_mm, max_error=bound)
    hmm_v, hmm_t = tin.vertices.astype(np.float64), tin.triangles
    hmm_s = time.perf_counter() - t0
    # hmm's vertices in the solid's millimetres (x = column, y = rows-1-row)
    hmm_mm = np.column_stack([hmm_v[:, 0] * solid.pitch_mm, hmm_v[:, 1] * solid.pitch_mm, hmm_v[:, 2]])
    hmm_err = M.max_vertical_error_mm(hmm_mm, hmm_t.astype(np.int64), solid)

    runs_s = []
    for _ in range(SOLID_RUNS):
        t0 = time.perf_counter()
        closed = M.relief_mesh(solid, bound)
        runs_s.append(time.perf_counter() - t0)
    solid_s = float(np.median(runs_s)) + sizing_s
    print(f"{label:<26} {grid_tris:>10,} | {len(t):>9,} {100 * len(t) / grid_tris:>5.1f}% {fab_err * 1000:>7.2f} "
          f"{fab_s:>6.2f} | {len(hmm_t):>9,} {hmm_err * 1000:>7.2f} {hmm_s:>6.2f} | {len(t) / len(hmm_t):>7.3f} | "
          f"{len(closed.triangles):>10,} {solid_s:>7.2f}", flush=True)
