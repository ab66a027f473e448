"""`python -m benchmarks slicer`: fab's heightfield slicer side by side with CuraEngine and PrusaSlicer.

Each relief (100 mm wide, 3 mm relief on a 2 mm base) is sliced by `fab slice` from its relief PNG,
and by CuraEngine 4.13 and PrusaSlicer 2.5 from the STL of the same solid (fab.mesh.grid_mesh: two
triangles per grid cell), all with 0.4 mm nozzle, 2.85 mm filament, 0.2 mm first layer then 0.1 mm,
2 walls, 20 % infill, 0.8 mm top/bottom, a skirt, the UM2 profile's speeds, acceleration and jerk,
Marlin flavour. Every G-code file is then read back and judged the same way:

- wall time and peak memory (RSS of the slicer's process; fab's includes reading the PNG and
  building the solid), G-code lines, extruding moves shorter than 0.5 mm, the slicer's own
  print-time estimate, extruded volume;
- top-surface MAE: every layer's extrusion drawn as roads of the width its E implies at the layer's
  height (volume / length / height) on a 0.02 mm grid, the
  printed top of a point is the highest layer whose roads cover it; mean |printed top - relief| over
  the footprint, next to the floor a perfect print with these layers would reach (each point at the
  layer boundary nearest its height);
- unfilled top skin: share of the footprint where a layer of the top 0.5 mm that should cover the
  point (the one forming the surface or one of those just under it) has no road;
- overfill: share of the footprint printed higher than a perfect print with these layers would
  (a road spilt beyond its layer's cross-section, onto the terrace below; the grid pixel every road
  is drawn wider by counts here too, along every outer wall);
- retractions (firmware G10, or a move that draws E back; readback counts them the same for every
  slicer);
- next to them, per relief, what a print of roads as wide as the judge draws them reaches when each
  layer covers exactly the points a road can reach without leaving the cross-section (no spill):
  the parts of a relief narrower than a road can only be left unfilled or be covered by spilling onto
  the terrace beside them. ``--bounds`` adds prints that also cover those parts with roads along
  their middle (slow: a thinning per layer on the judging grid).

Peers (Debian packages; nothing is downloaded here): `apt-get install -y --no-install-recommends
cura-engine prusa-slicer`; CuraEngine needs Cura's machine definitions from the Debian `cura` package:
`apt-get download cura && dpkg -x cura_*.deb DIR`, then `--cura-resources DIR/usr/share/cura/resources`
(or FAB_CURA_RESOURCES). A peer that is missing is skipped with a message. CuraEngine from the
command line reads only the definitions' literal defaults, so the definition chain's `value`
formulas are evaluated here (as the Cura GUI does) and every resolved setting is passed with -s.

Options: --quick (the 200-px reliefs only), --only fab|cura|prusa (repeatable), --relief TEXT
(repeatable), --bounds, --keep DIR.
The machine is shared: timings are noisy; ratios come from one run.
"""

from __future__ import annotations

import argparse
import ast
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

WIDTH_MM, RELIEF_MM, BASE_MM = 100.0, 3.0, 2.0
LAYER_MM, FIRST_MM, LINE_MM = 0.1, 0.2, 0.4
GRID_MM = 0.02
FILAMENT_MM = 2.85
BAND_MM = 0.5  # unfilled skin is counted over this much of the surface, not its top layer alone
MAX_ROAD_MM = 3 * LINE_MM


# ---------------------------------------------------------------- reliefs

def reliefs(quick: bool) -> dict[str, np.ndarray]:
    """name -> relief map in [0, 1]."""
    from skimage import data

    def photo(img, cols):
        g = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
        rows = round(g.shape[0] * cols / g.shape[1])
        return cv2.resize(g, (cols, rows), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0

    def smooth(cols):
        y, x = np.mgrid[0:cols, 0:cols] / cols
        h = np.zeros_like(x)
        for cx, cy, s, a in ((0.3, 0.3, 0.12, 1.0), (0.7, 0.4, 0.15, 0.8), (0.5, 0.75, 0.1, 0.6)):
            h += a * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * s * s))
        return (h / h.max()).astype(np.float32)

    def sample(cols):
        # The demo's relief: the sample's photo and depth through the paper's pipeline (D_final).
        from fab.depth.files import sample_depth
        from fab.relief.params import ReliefParams
        from fab.relief.pipeline import compute_relief

        depth = sample_depth()
        final = compute_relief(depth.image_gray, depth.depth, ReliefParams(), depth.valid_mask).final
        final = np.where(np.isfinite(final), final, 0).astype(np.float32)
        rows = round(final.shape[0] * cols / final.shape[1])
        return np.clip(cv2.resize(final, (cols, rows), interpolation=cv2.INTER_AREA), 0, 1)

    cols = 200 if quick else 400
    return {
        f"sample relief (demo D_final) {cols} px": sample(cols),
        f"smooth Gaussians {cols} px": smooth(cols),
        f"camera photo {cols} px": photo(data.camera(), cols),
        f"astronaut photo {cols} px": photo(data.astronaut(), cols),
    }


# ---------------------------------------------------------------- running a slicer

# A small process that starts the slicer and reports the slicer's own peak RSS: a child forked from
# this (large) benchmark process would inherit its high-water mark across exec.
_LAUNCHER = r"""
import os, sys, time
t0 = time.perf_counter()
pid = os.fork()
if pid == 0:
    os.execvp(sys.argv[2], sys.argv[2:])
_, status, usage = os.wait4(pid, 0)
with open(sys.argv[1], "w") as f:
    f.write(f"{time.perf_counter() - t0} {usage.ru_maxrss} {os.waitstatus_to_exitcode(status)}")
"""


def run_measured(cmd, env=None):
    """(wall s, peak RSS MiB, returncode, stdout, stderr) of one slicer process."""
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err, \
            tempfile.NamedTemporaryFile("r", suffix=".txt") as report:
        subprocess.run([sys.executable, "-S", "-c", _LAUNCHER, report.name, *cmd], stdout=out, stderr=err, env=env)
        wall, rss_kib, rc = report.read().split()
        out.seek(0)
        err.seek(0)
        return (float(wall), int(rss_kib) / 1024.0, int(rc), out.read().decode(errors="replace"),
                err.read().decode(errors="replace"))


def slice_fab(png: Path, out: Path):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    cmd = [sys.executable, "-m", "fab", "slice", str(png), "-o", str(out), "--flavor", "usb",
           "--width-mm", str(WIDTH_MM), "--relief-mm", str(RELIEF_MM), "--base-mm", str(BASE_MM),
           "--layer-mm", str(LAYER_MM), "--first-layer-mm", str(FIRST_MM), "--walls", "2", "--infill", "20",
           "--top-mm", "0.8", "--bottom-mm", "0.8",
           "--no-printer-aware"]  # the relief as it is, like the peers' STL (relief_print judges the printable one)
    wall, mem, rc, so, se = run_measured(cmd, env)
    if rc:
        raise RuntimeError(f"fab slice failed: {se.strip()}")
    text = out.read_text()
    est = re.search(r"^;TIME:(\d+)", text, re.M)
    return wall, mem, float(est.group(1)) if est else float("nan")


def um2_profile():
    """The Ultimaker 2 profile, whose speeds, acceleration and jerk every slicer is given."""
    import profiles

    return profiles.load_printer("ultimaker2")


def cura_settings(resources: Path) -> dict:
    """Cura's definition chain for the UM2 evaluated with our inputs: {key: value as text}."""
    p = um2_profile()
    s = p.speeds
    user = {
        "layer_height": LAYER_MM, "layer_height_0": FIRST_MM, "line_width": LINE_MM,
        "wall_thickness": 2 * LINE_MM, "wall_line_count": 2, "infill_sparse_density": 20,
        "top_bottom_thickness": 0.8, "top_thickness": 0.8, "bottom_thickness": 0.8,
        "machine_nozzle_size": 0.4, "material_diameter": 2.85,
        "machine_gcode_flavor": "RepRap (Marlin/Sprinter)",
        "speed_print": s.print_mm_s, "speed_wall_0": s.wall_outer_mm_s, "speed_wall_x": s.wall_inner_mm_s,
        "speed_topbottom": s.skin_mm_s, "speed_infill": s.infill_mm_s, "speed_travel": s.travel_mm_s,
        "speed_layer_0": s.first_layer_mm_s, "speed_print_layer_0": s.first_layer_mm_s,
        "retraction_amount": p.retraction.length_mm, "retraction_speed": p.retraction.speed_mm_s,
        "retraction_min_travel": p.retraction.min_travel_mm,
        "machine_acceleration": p.motion.acceleration_mm_s2, "machine_max_jerk_xy": p.motion.jerk_xy_mm_s,
        "machine_max_jerk_z": p.motion.jerk_z_mm_s, "machine_max_jerk_e": p.motion.jerk_e_mm_s,
        "material_print_temperature": 210, "material_print_temperature_layer_0": 210,
        "material_bed_temperature": 60, "material_bed_temperature_layer_0": 60,
        "adhesion_type": "skirt", "skirt_line_count": 1, "skirt_gap": 3, "skirt_brim_minimal_length": 250,
        "support_enable": False, "center_object": True,
    }
    chain = [resources / "definitions" / "fdmprinter.def.json", resources / "definitions" / "fdmextruder.def.json",
             resources / "definitions" / "ultimaker.def.json", resources / "definitions" / "ultimaker2.def.json",
             resources / "extruders" / "ultimaker2_extruder_0.def.json"]
    defs: dict[str, dict] = {}

    def walk(tree):
        for key, spec in tree.items():
            if "type" in spec and spec["type"] != "category":
                defs[key] = {k: v for k, v in spec.items() if k in ("type", "default_value", "value")}
            walk(spec.get("children", {}))

    for path in chain:
        d = json.loads(path.read_text())
        walk(d.get("settings", {}))
        for key, over in d.get("overrides", {}).items():
            entry = defs.setdefault(key, {"type": "str"})
            if "default_value" in over:
                entry["default_value"] = over["default_value"]
                if "value" not in over:
                    entry.pop("value", None)
            if "value" in over:
                entry["value"] = over["value"]
    memo: dict[str, object] = {}
    busy: set[str] = set()

    def value(key):
        if key in user:
            return user[key]
        if key in memo:
            return memo[key]
        spec = defs.get(key)
        if spec is None:
            raise KeyError(key)
        v = spec.get("default_value")
        if "value" in spec and key not in busy:
            busy.add(key)
            try:
                v = evaluate(str(spec["value"]))
            except Exception:
                v = spec.get("default_value")
            finally:
                busy.discard(key)
        memo[key] = v
        return v

    funcs = {
        "extruderValue": lambda ext, key: value(key), "extruderValues": lambda key: [value(key)],
        "resolveOrValue": lambda key: value(key), "defaultExtruderPosition": lambda: "0",
        "anyExtruderWithMaterial": lambda key: "0", "anyExtruderNrWithOrDefault": lambda key: "0",
        "valueFromContainer": lambda *a: None, "extruderValueFromContainer": lambda *a: None,
        "math": math, "max": max, "min": min, "round": round, "int": int, "float": float, "str": str,
        "sum": sum, "len": len, "map": map, "any": any, "all": all, "abs": abs, "list": list, "bool": bool,
    }

    def evaluate(expr):
        tree = ast.parse(expr, mode="eval")
        names = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}
        env = dict(funcs)
        for name in names:
            if name in defs or name in user:
                env[name] = value(name)
        return eval(compile(tree, "<cura>", "eval"), env)

    out = {}
    for key in defs:
        try:
            v = value(key)
        except Exception:
            continue
        if v is None:
            continue
        if isinstance(v, bool):
            text = "true" if v else "false"
        elif isinstance(v, (list, tuple)):
            text = json.dumps(v)
        else:
            text = str(v)
        out[key] = text
    return out


def slice_cura(stl: Path, out: Path, resources: Path):
    settings = cura_settings(resources)
    env = dict(os.environ, CURA_ENGINE_SEARCH_PATH=f"{resources / 'definitions'}:{resources / 'extruders'}")
    args = ["CuraEngine", "slice", "-v", "-j", str(resources / "definitions" / "ultimaker2.def.json")]
    for k, v in settings.items():
        args += ["-s", f"{k}={v}"]
    args += ["-e0"]
    for k, v in settings.items():
        args += ["-s", f"{k}={v}"]
    args += ["-l", str(stl), "-o", str(out)]
    wall, mem, rc, so, se = run_measured(args, env)
    if rc or not out.exists():
        raise RuntimeError(f"CuraEngine failed ({rc}): {se.strip().splitlines()[-1:] if se.strip() else ''}")
    m = re.search(r"Print time \(s\):\s*(\d+)", se) or re.search(r";TIME:(\d+)", out.read_text()[:2000])
    return wall, mem, float(m.group(1)) if m else float("nan")


def slice_prusa(stl: Path, out: Path):
    p = um2_profile()
    s, mo = p.speeds, p.motion
    args = ["prusa-slicer", "--export-gcode", "-o", str(out), "--perimeter-generator", "classic",
            "--center", "111.5,111.5", "--bed-shape", "0x0,223x0,223x223,0x223", "--max-print-height", "205",
            "--gcode-flavor", "marlin", "--nozzle-diameter", "0.4", "--filament-diameter", "2.85",
            "--layer-height", str(LAYER_MM), "--first-layer-height", str(FIRST_MM),
            "--extrusion-width", str(LINE_MM), "--first-layer-extrusion-width", str(LINE_MM),
            "--perimeters", "2", "--fill-density", "20%", "--fill-pattern", "grid",
            "--top-solid-layers", "8", "--bottom-solid-layers", "8",
            "--top-solid-min-thickness", "0.8", "--bottom-solid-min-thickness", "0.8",
            "--external-perimeter-speed", str(s.wall_outer_mm_s), "--perimeter-speed", str(s.wall_inner_mm_s),
            "--infill-speed", str(s.infill_mm_s), "--solid-infill-speed", str(s.skin_mm_s),
            "--top-solid-infill-speed", str(s.skin_mm_s), "--travel-speed", str(s.travel_mm_s),
            "--first-layer-speed", str(s.first_layer_mm_s), "--gap-fill-speed", str(s.skin_mm_s),
            "--retract-length", str(p.retraction.length_mm), "--retract-speed", str(p.retraction.speed_mm_s),
            "--retract-before-travel", str(p.retraction.min_travel_mm),
            "--machine-limits-usage", "time_estimate_only",
            "--machine-max-acceleration-extruding", str(mo.acceleration_mm_s2),
            "--machine-max-acceleration-travel", str(mo.acceleration_mm_s2),
            "--machine-max-acceleration-x", "9000", "--machine-max-acceleration-y", "9000",
            "--machine-max-jerk-x", str(mo.jerk_xy_mm_s), "--machine-max-jerk-y", str(mo.jerk_xy_mm_s),
            "--machine-max-jerk-z", str(mo.jerk_z_mm_s), "--machine-max-jerk-e", str(mo.jerk_e_mm_s),
            "--machine-max-feedrate-x", str(mo.max_feedrate_x_mm_s), "--machine-max-feedrate-y", str(mo.max_feedrate_y_mm_s),
            "--machine-max-feedrate-z", str(mo.max_feedrate_z_mm_s), "--machine-max-feedrate-e", str(mo.max_feedrate_e_mm_s),
            "--temperature", "210", "--first-layer-temperature", "210", "--bed-temperature", "60",
            "--first-layer-bed-temperature", "60", "--skirts", "1", "--skirt-distance", "3", "--min-skirt-length", "250",
            str(stl)]
    wall, mem, rc, so, se = run_measured(args)
    if rc or not out.exists():
        raise RuntimeError(f"PrusaSlicer failed ({rc}): {(so + se).strip().splitlines()[-1:]}")
    m = re.search(r"estimated printing time \(normal mode\) = (.*)$", out.read_text()[-20000:], re.M)
    return wall, mem, _duration_s(m.group(1)) if m else float("nan")


def _duration_s(text: str) -> float:
    total = 0.0
    for v, unit in re.findall(r"(\d+)([dhms])", text):
        total += int(v) * {"d": 86400, "h": 3600, "m": 60, "s": 1}[unit]
    return total


# ---------------------------------------------------------------- judging a G-code file

SKIRT_TYPES = {"SKIRT", "Skirt/Brim", "Skirt"}


def judge(gcode_path: Path, solid, heights: np.ndarray, maps: dict | None = None) -> dict:
    """Figures of one G-code file against the solid (``heights``: the solid's top on the judging grid)."""
    from slicer import readback

    text = gcode_path.read_text()
    lines = sum(1 for line in text.splitlines() if line.strip())
    mv = readback.read_moves(text)
    length = mv.length
    short = int(np.count_nonzero(length < 0.5))
    area = math.pi * (FILAMENT_MM / 2) ** 2
    volume = float(mv.e.sum()) * area
    part = np.array([k not in SKIRT_TYPES for k in mv.kind], bool)
    # Every slicer centres the object on the 223 × 223 bed (fab by itself, CuraEngine with
    # center_object, PrusaSlicer with --center); check that it did.
    off = (111.5 - solid.width_mm / 2, 111.5 - solid.depth_mm / 2)
    xs = np.concatenate([mv.x0[part], mv.x1[part]])
    ys = np.concatenate([mv.y0[part], mv.y1[part]])
    centre = ((xs.min() + xs.max()) / 2, (ys.min() + ys.max()) / 2)
    if max(abs(centre[0] - 111.5), abs(centre[1] - 111.5)) > 0.3:
        print(f"  warning: {gcode_path.name}: part centred at {centre[0]:.2f}, {centre[1]:.2f}, not 111.5, 111.5")
    shifted = readback.Moves(mv.x0 - off[0], mv.y0 - off[1], mv.x1 - off[0], mv.y1 - off[1], mv.z, mv.e, mv.kind,
                             mv.travel_mm, mv.min_xyz, mv.max_xyz, mv.retractions)
    bounds, _, k_ideal, ideal = ideal_layers(heights)
    printed = np.zeros(heights.shape)
    top_filled = np.zeros(heights.shape, bool)
    zs = np.round(mv.z, 4)
    # Each road as wide as its material makes it at its layer's height, and one grid pixel (20 µm)
    # more, so adjacent roads are not split by rounding.
    # (A road is never drawn wider than MAX_ROAD_MM: E rounded to 5 decimals on a move of a few
    # micrometres can imply anything.)
    width = np.minimum(readback.road_widths_mm(mv, FILAMENT_MM), MAX_ROAD_MM) + GRID_MM
    missing = np.zeros(heights.shape, bool)  # a layer of the top band that should cover the point does not
    for z in np.unique(zs[part]):
        sel = part & (zs == z)
        cover = readback.rasterize_roads(shifted, sel, width, GRID_MM, heights.shape, (GRID_MM / 2, GRID_MM / 2))
        printed = np.where(cover, np.maximum(printed, z), printed)
        k = int(np.argmin(np.abs(bounds - z)))
        if abs(bounds[k] - z) < 1e-3:
            top_filled |= cover & (k_ideal == k)
            missing |= in_top_band(bounds, k_ideal, k) & ~cover
    on = np.isfinite(heights)
    if maps is not None:
        maps.update(printed=printed, ideal=ideal, top_filled=top_filled & ~missing)
    mae = float(np.abs(printed - heights)[on].mean())
    floor = float(np.abs(ideal - heights)[on].mean())
    # A point counts as filled when every layer of the top band under it has a road over it.
    unfilled = 1.0 - np.count_nonzero(top_filled & ~missing & on) / np.count_nonzero(on)
    # Overfill: points printed higher than a perfect print would (a road spilt onto a lower terrace).
    overfill = np.count_nonzero((printed > ideal + 1e-6) & on) / np.count_nonzero(on)
    return dict(lines=lines, short=short, moves=len(length), volume_mm3=volume, mae_mm=mae, floor_mm=floor,
                unfilled=unfilled, overfill=overfill, retractions=mv.retractions)


def in_top_band(bounds: np.ndarray, k_ideal: np.ndarray, k: int) -> np.ndarray:
    """Where layer ``k`` lies in the top ``BAND_MM`` of the surface (points whose top layer is ``k``
    or one at most that far above it): skin there must be solid."""
    top = bounds[np.clip(k_ideal, 0, len(bounds) - 1)]
    return (k_ideal >= k) & (top - bounds[k] < BAND_MM - 1e-6)


def ideal_layers(heights: np.ndarray):
    """Layer boundaries of a perfect print (first layer, then LAYER_MM steps), their mid-heights,
    each point's top layer (-1: none) and the height a perfect print gives it."""
    top = float(np.nanmax(heights))
    bounds = [FIRST_MM]
    while bounds[-1] + LAYER_MM / 2 <= top + 1e-9:
        bounds.append(bounds[-1] + LAYER_MM)
    bounds = np.round(np.array(bounds), 6)
    mids = bounds - np.diff(np.concatenate([[0.0], bounds])) / 2
    k_ideal = np.searchsorted(mids, heights, side="right") - 1
    ideal = np.where(k_ideal >= 0, bounds[np.clip(k_ideal, 0, len(bounds) - 1)], 0.0)
    return bounds, mids, k_ideal, ideal


def road_bound(heights: np.ndarray, cover_parts: float | None = None) -> dict:
    """What a print made of roads as wide as the judge draws them can reach on this relief: each
    layer printed as its cross-section opened by a disc of half the road width (every point a road
    can reach without spilling out of the cross-section). With ``cover_parts``, the parts a road
    cannot reach that are at least that share of a road's disc also get a road along their middle
    (spilling beside them). Judged like ``judge``: top-surface error / floor and unfilled share."""
    bounds, mids, k_ideal, ideal = ideal_layers(heights)
    on = np.isfinite(heights)
    hh = np.where(on, heights, -1.0)
    radius_px = (LINE_MM + GRID_MM) / 2 / GRID_MM
    printed = np.zeros(heights.shape)
    filled = np.zeros(heights.shape, bool)
    missing = np.zeros(heights.shape, bool)
    for k, (b, m) in enumerate(zip(bounds, mids)):
        region = (hh >= m).view(np.uint8)
        if not region.any():
            break
        centres = cv2.distanceTransform(region, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) >= radius_px
        cover = cv2.distanceTransform((~centres).view(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE) <= radius_px
        if cover_parts is not None:
            rest = (region.view(bool) & ~cover).view(np.uint8)
            n, lab, stats, _ = cv2.connectedComponentsWithStats(rest, connectivity=8)
            big = np.zeros(n, bool)
            big[1:] = stats[1:, cv2.CC_STAT_AREA] >= cover_parts * math.pi * radius_px ** 2
            middle = cv2.ximgproc.thinning(big[lab].view(np.uint8) * np.uint8(255)) > 0
            cover |= cv2.distanceTransform((~middle).view(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE) <= radius_px
        printed = np.where(cover, b, printed)  # layers go up: a higher layer's cover is on top
        filled |= cover & (k_ideal == k)
        missing |= in_top_band(bounds, k_ideal, k) & ~cover
    floor = float(np.abs(ideal - heights)[on].mean())
    return dict(mae_mm=float(np.abs(printed - heights)[on].mean()), floor_mm=floor,
                unfilled=1.0 - np.count_nonzero(filled & ~missing & on) / np.count_nonzero(on))


def judging_heights(solid) -> np.ndarray:
    """The solid's top at the centres of a GRID_MM grid, rows along +Y."""
    from slicer.layers import surface_mm

    nx = int(round(solid.width_mm / GRID_MM))
    ny = int(round(solid.depth_mm / GRID_MM))
    x = (np.arange(nx) + 0.5) * GRID_MM
    y = (np.arange(ny) + 0.5) * GRID_MM
    xx, yy = np.meshgrid(x, y)
    h = surface_mm(solid, xx, yy)
    return np.where(h > -1e8, h, np.nan)


# ---------------------------------------------------------------- main

def main(argv) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks slicer")
    ap.add_argument("--quick", action="store_true", help="200-px reliefs")
    ap.add_argument("--only", action="append", choices=["fab", "cura", "prusa"])
    ap.add_argument("--relief", action="append", help="only reliefs whose name contains this")
    ap.add_argument("--cura-resources", default=os.environ.get("FAB_CURA_RESOURCES", "/usr/share/cura/resources"))
    ap.add_argument("--keep", help="keep the G-code and STL files (and the peers' timings) in this folder")
    ap.add_argument("--bounds", action="store_true",
                    help="also what prints of roads this wide reach when they cover the narrow parts too (slow)")
    ap.add_argument("--reuse-peers", action="store_true",
                    help="with --keep: take the peers' G-code and timings from an earlier run there (marked)")
    args = ap.parse_args(argv)
    import profiles
    from fab.mesh import grid_mesh
    from fab.solid import make_solid

    which = args.only or ["fab", "cura", "prusa"]
    resources = Path(args.cura_resources)
    if "cura" in which and not shutil.which("CuraEngine"):
        print("cura: skipped: CuraEngine is not installed (apt-get install -y --no-install-recommends cura-engine)")
        which = [w for w in which if w != "cura"]
    elif "cura" in which and not (resources / "definitions" / "ultimaker2.def.json").exists():
        print(f"cura: skipped: no Cura definitions in {resources} (apt-get download cura; dpkg -x cura_*.deb DIR; "
              "--cura-resources DIR/usr/share/cura/resources)")
        which = [w for w in which if w != "cura"]
    if "prusa" in which and not shutil.which("prusa-slicer"):
        print("prusa: skipped: PrusaSlicer is not installed (apt-get install -y --no-install-recommends prusa-slicer)")
        which = [w for w in which if w != "prusa"]
    printer = profiles.load_printer("ultimaker2")
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="fab-bench-slicer-"))
    work.mkdir(parents=True, exist_ok=True)
    print("(timings on a shared 2-core machine are noisy)")
    # Every slicer runs before anything is judged: judging holds grids of gigabytes, and a slicer
    # timed beside that churn (or right after it) is timed on a different machine.
    sliced = []
    for name, relief in reliefs(args.quick).items():
        if args.relief and not any(s in name for s in args.relief):
            continue
        tag = re.sub(r"[^a-z0-9]+", "_", name.lower()).strip("_")
        png = work / f"{tag}.png"
        cv2.imwrite(str(png), np.rint(np.clip(relief, 0, 1) * 65535).astype(np.uint16))
        back = cv2.imread(str(png), cv2.IMREAD_UNCHANGED).astype(np.float32) / 65535.0
        solid = make_solid(back, printer, width_mm=WIDTH_MM, relief_mm=RELIEF_MM, base_mm=BASE_MM)
        stl = work / f"{tag}.stl"
        if {"cura", "prusa"} & set(which):
            grid_mesh(solid).to_trimesh().export(str(stl))
        runs = {}
        for slicer_name in which:
            out = work / f"{tag}.{slicer_name}.gcode"
            record = work / f"{tag}.{slicer_name}.json"
            reused = slicer_name != "fab" and args.reuse_peers and record.exists() and out.exists()
            try:
                if reused:
                    wall, mem, est = json.loads(record.read_text())
                elif slicer_name == "fab":
                    wall, mem, est = slice_fab(png, out)
                elif slicer_name == "cura":
                    wall, mem, est = slice_cura(stl, out, resources)
                else:
                    wall, mem, est = slice_prusa(stl, out)
            except RuntimeError as err:
                print(f"{name:34} {slicer_name:8} failed: {err}")
                continue
            if args.keep:
                record.write_text(json.dumps([wall, mem, est]))
            print(f"  sliced {name} with {slicer_name} in {wall:.2f} s", flush=True)
            runs[slicer_name] = (out, wall, mem, est, reused)
        sliced.append((name, solid, runs))
    header = f"{'relief':34} {'slicer':8} {'wall s':>8} {'MiB':>6} {'lines':>8} {'<0.5mm':>16} {'est.':>8} {'vol mm3':>9} {'top MAE':>8} {'floor':>7} {'unfilled':>8} {'over':>6} {'retr.':>6}"
    print(header)
    for name, solid, runs in sliced:
        heights = judging_heights(solid)
        rows = {}
        for slicer_name, (out, wall, mem, est, reused) in runs.items():
            j = judge(out, solid, heights)
            rows[slicer_name] = dict(wall=wall, mem=mem, est=est, **j)
            print(f"{name:34} {slicer_name:8} {wall:8.2f} {mem:6.0f} {j['lines']:8d} "
                  f"{j['short']:7d} ({100 * j['short'] / max(j['moves'], 1):4.1f} %) {_hms(est):>8} {j['volume_mm3']:9.0f} "
                  f"{j['mae_mm']:8.4f} {j['floor_mm']:7.4f} {100 * j['unfilled']:7.2f}% {100 * j['overfill']:5.2f}% {j['retractions']:6d}"
                  + ("  (reused from an earlier run)" if reused else ""), flush=True)
        _ratios(name, rows)
        _bounds(name, heights, args.bounds)
    if not args.keep:
        shutil.rmtree(work, ignore_errors=True)
    return 0


def _hms(s):
    if not np.isfinite(s):
        return "?"
    h, rem = divmod(int(round(s)), 3600)
    return f"{h}h{rem // 60:02d}"


def _bounds(name, heights, more: bool) -> None:
    parts = []
    for share in [None] + ([0.5, 0.1] if more else []):
        b = road_bound(heights, share)
        what = "spills nowhere" if share is None else f"also covers the parts of ≥ {share:g} road disc it cannot reach"
        parts.append(f"{what}: top MAE {b['mae_mm'] / b['floor_mm']:.3f}× floor, unfilled {100 * b['unfilled']:.2f} %")
    print(f"  → {name}: a print of roads {LINE_MM + GRID_MM:g} mm wide (as judged) that " + "; ".join(parts), flush=True)


def _ratios(name, rows):
    fab = rows.get("fab")
    peers = {k: v for k, v in rows.items() if k != "fab"}
    if not fab:
        return
    parts = [f"top MAE {fab['mae_mm'] / fab['floor_mm']:.3f}× floor (target ≤ 1.10)",
             f"unfilled {100 * fab['unfilled']:.2f} % (target < 1 %)",
             f"overfill {100 * fab['overfill']:.2f} % (target < 0.5 %)"]
    if peers:
        fastest = min(peers, key=lambda k: peers[k]["wall"])
        parts.insert(0, f"{peers[fastest]['wall'] / fab['wall']:.1f}× faster than {fastest} (target ≥ 20× on detailed reliefs)")
        fewest = min(v["short"] for v in peers.values())
        parts.append(f"sub-0.5 mm moves {fab['short'] / max(fewest, 1):.2f}× the fewest peer's (target < 0.5)")
        fewest = min(v["retractions"] for v in peers.values())
        parts.append(f"retractions {fab['retractions']} against the fewer peer's {fewest} (target ≤)")
    print(f"  → {name}: " + "; ".join(parts), flush=True)
