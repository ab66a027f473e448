"""Every move of a print as parallel arrays (``Job``): travels, extrusions, retractions, Z moves.

Nothing here knows how G-code looks; ``slicer.gcode.text`` writes these arrays as lines.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fab.errors import FabError
from slicer.paths import FILL, KINDS, SKIN, SKIRT, WALL_INNER, WALL_OUTER

TRAVEL, EXTRUDE, RETRACT, UNRETRACT, ZMOVE = range(5)


@dataclass
class Job:
    """The whole print as parallel arrays, one entry per move (before it is written as text)."""

    op: np.ndarray
    xyz: np.ndarray  # target of each move (N, 3)
    vol: np.ndarray  # mm³ extruded by each move (extrude moves), 0 otherwise
    speed: np.ndarray  # mm/s
    layer: np.ndarray
    kind: np.ndarray  # index into KINDS, -1 for non-printing moves


def _speeds_mm_s(profile) -> np.ndarray:
    """Print speed of each path kind, in ``KINDS`` order."""
    s = profile.speeds
    by_kind = {WALL_OUTER: s.wall_outer_mm_s, WALL_INNER: s.wall_inner_mm_s, SKIN: s.skin_mm_s,
               FILL: s.infill_mm_s, SKIRT: s.first_layer_mm_s}
    return np.array([by_kind[k] for k in KINDS])


def z_hop_mm(result) -> float:
    s = result.settings
    return s.z_hop_mm if s.z_hop_mm is not None else result.printer.retraction.z_hop_mm


def filament_area_mm2(profile) -> float:
    return math.pi * (profile.machine.filament_mm / 2) ** 2


def build_job(result) -> Job:
    """Every move of the print, vectorised: each path is a travel to its first point and extruding
    moves to the rest; retracting travels get retract / Z-hop / unretract moves around them, and
    every layer starts with a retraction and a Z move."""
    profile = result.printer
    layers = [layer for layer in result.layers if len(layer.kind)]
    if not layers:
        raise FabError("solid", "nothing to print: the sliced solid has no toolpaths")
    hop = z_hop_mm(result)
    flow = result.material.material.flow_percent / 100.0
    pts = np.concatenate([layer.points_mm for layer in layers])
    sizes = np.concatenate([np.diff(layer.starts) for layer in layers])
    n_paths = len(sizes)
    path_kind = np.concatenate([layer.kind for layer in layers]).astype(np.int8)
    path_layer = np.concatenate([np.full(len(layer.kind), layer.index, np.int32) for layer in layers])
    path_z = np.concatenate([np.full(len(layer.kind), layer.z_mm) for layer in layers])
    path_h = np.concatenate([np.full(len(layer.kind), layer.height_mm) for layer in layers])
    path_w = np.concatenate([layer.path_widths_mm() for layer in layers])
    retract = np.concatenate([layer.retract for layer in layers]).astype(bool)
    first_in_layer = np.zeros(n_paths, bool)
    first_in_layer[np.cumsum([0] + [len(layer.kind) for layer in layers[:-1]])] = True
    retract |= first_in_layer
    retract[0] = False

    row_path = np.repeat(np.arange(n_paths), sizes)
    path_first_row = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    n = len(pts)
    op = np.full(n, EXTRUDE, np.int8)
    op[path_first_row] = TRAVEL
    z = path_z[row_path]
    travel_z = np.where(retract & (hop > 0), path_z + hop, path_z)
    z[path_first_row] = travel_z
    xyz = np.column_stack([pts, z])
    seg = np.zeros(n)
    seg[1:] = np.hypot(*np.diff(pts, axis=0).T)
    seg[path_first_row] = 0.0
    vol = seg * (path_w * path_h)[row_path] * flow
    if any(layer.point_flow is not None for layer in layers):  # variable-width roads
        vol *= np.concatenate([layer.segment_flow() for layer in layers])
    v_path = _speeds_mm_s(profile)[path_kind]
    v_path = np.where(path_layer == 0, np.minimum(v_path, profile.speeds.first_layer_mm_s), v_path)
    speed = v_path[row_path]
    speed[path_first_row] = profile.speeds.travel_mm_s
    kind = path_kind[row_path].copy()
    kind[path_first_row] = -1
    layer_of = path_layer[row_path]

    # Moves inserted around travels: (insert-before row index, op, xyz, speed, layer).
    ins_idx, ins_op, ins_xyz, ins_v, ins_layer = [], [], [], [], []

    def add(idx, o, where, v, lay):
        ins_idx.append(idx); ins_op.append(np.full(len(idx), o, np.int8)); ins_xyz.append(where)
        ins_v.append(np.full(len(idx), v)); ins_layer.append(lay)

    r_paths = np.flatnonzero(retract)
    t_rows = path_first_row[r_paths]
    prev_xyz = xyz[t_rows - 1]
    rv = profile.retraction.speed_mm_s
    zv = profile.speeds.z_mm_s
    lay = path_layer[r_paths]
    # Before each retracting travel: retract where the nozzle is, then lift (hop) or move to the new
    # layer's height, then travel; after it: lower, unretract.
    add(t_rows, RETRACT, prev_xyz, rv, lay)
    up = np.column_stack([prev_xyz[:, :2], np.maximum(travel_z[r_paths], prev_xyz[:, 2] * (hop > 0))])
    move_z = up[:, 2] != prev_xyz[:, 2]
    add(t_rows[move_z], ZMOVE, up[move_z], zv, lay[move_z])
    down = np.column_stack([pts[t_rows], path_z[r_paths]])
    lowered = travel_z[r_paths] != path_z[r_paths]
    add(t_rows[lowered] + 1, ZMOVE, down[lowered], zv, lay[lowered])
    add(t_rows + 1, UNRETRACT, down, rv, lay)
    # A combed travel (no retraction) passes its via point first, at the layer's height.
    via = np.concatenate([layer.via_mm if layer.via_mm is not None else np.full((len(layer.kind), 2), np.nan)
                          for layer in layers])
    combed = np.flatnonzero(np.isfinite(via[:, 0]) & ~retract)
    add(path_first_row[combed], TRAVEL, np.column_stack([via[combed], path_z[combed]]), profile.speeds.travel_mm_s,
        path_layer[combed])
    # The very first move: to above the start point at the travel speed, then down to the first
    # layer's height (the start code leaves the nozzle high).
    op[0], speed[0] = ZMOVE, zv
    add(np.array([0]), TRAVEL, xyz[:1], profile.speeds.travel_mm_s, path_layer[:1])
    idx = np.concatenate(ins_idx)
    # Stable order: same index keeps the order added (retract, lift, first move; lower, unretract).
    group = np.concatenate([np.full(len(a), g) for g, a in enumerate(ins_idx)])
    order = np.lexsort((group, idx))
    # As np.insert(array, idx[order], values) for each array, with the positions worked out once.
    at = idx[order] + np.arange(len(idx))  # where each inserted move lands
    kept = np.ones(n + len(idx), bool)
    kept[at] = False

    def merged(moves, inserted):
        out = np.empty((len(kept),) + moves.shape[1:], moves.dtype)
        out[at] = inserted
        out[kept] = moves
        return out

    return Job(merged(op, np.concatenate(ins_op)[order]), merged(xyz, np.concatenate(ins_xyz)[order]),
                merged(vol, 0.0), merged(speed, np.concatenate(ins_v)[order]),
                merged(layer_of, np.concatenate(ins_layer)[order]), merged(kind, -1))


def displacements(job: Job, profile) -> np.ndarray:
    """(N, 4) X, Y, Z, E (mm of filament) of each move, for ``estimate.move_times_s``."""
    area = filament_area_mm2(profile)
    start = np.vstack([[0.0, 0.0, job.xyz[0, 2]], job.xyz[:-1]])
    d = np.zeros((len(job.op), 4), order="F")  # column by column is how the planner reads it
    d[:, :3] = job.xyz - start
    d[:, 3] = job.vol / area
    r = profile.retraction.length_mm
    d[job.op == RETRACT, :3] = 0
    d[job.op == RETRACT, 3] = -r
    d[job.op == UNRETRACT, :3] = 0
    d[job.op == UNRETRACT, 3] = r
    return d
