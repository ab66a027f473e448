"""The moves of a ``Job`` as G-code lines, with the layer and type comments between them.

Lines of one shape (command and which of F, X Y, Z, E it carries) share one ``%`` template, applied
row by row: Python's own number formatting. Writing whole columns at once as packed bytes instead
was about 0.1 s faster on the benchmark reliefs, 2–4 % of ``fab slice``: not worth the code.
"""

from __future__ import annotations

import numpy as np

from slicer.gcode.moves import EXTRUDE, RETRACT, TRAVEL, UNRETRACT, ZMOVE, Job
from slicer.paths import KINDS

# Which fields a line carries, one bit each, in the order they are written.
_FIELDS = ((8, " F%.0f"), (4, " X%.3f Y%.3f"), (2, " Z%.3f"), (1, " E%.5f"))


def move_lines(commands: list[str], op: np.ndarray, feed: np.ndarray, has_f: np.ndarray, xyz: np.ndarray,
               has_xy: np.ndarray, has_z: np.ndarray, e: np.ndarray, has_e: np.ndarray) -> np.ndarray:
    """Each move's line (no newline): ``commands[op]`` and the fields it carries, F in mm/min (no
    decimals), X Y Z to 3 decimals, E to 5."""
    shape = op.astype(np.int64) * 16 + has_f * 8 + has_xy * 4 + has_z * 2 + has_e
    columns = {8: (feed,), 4: (xyz[:, 0], xyz[:, 1]), 2: (xyz[:, 2],), 1: (e,)}
    lines = np.empty(len(op), object)
    for s in np.unique(shape).tolist():
        rows = np.flatnonzero(shape == s)
        o, bits = divmod(s, 16)
        template = commands[o] + "".join(text for bit, text in _FIELDS if bits & bit)
        values = [column[rows].tolist() for bit, _ in _FIELDS if bits & bit for column in columns[bit]]
        lines[rows] = [template % row for row in zip(*values)] if values else template
    return lines


def body_text(job: Job, commands: list[str], e_abs: np.ndarray, retraction_e: float | None,
              layer_heads: dict, elapsed_s: np.ndarray) -> str:
    """The moves as text, one line each (each ends in a newline), with comments: the layer's head
    (``layer_heads[index]``: lines) before its first move, ``;TYPE:`` where the extrusion type
    changes within a layer, ``;TIME_ELAPSED:`` (``elapsed_s[index]``) after its last move.

    ``e_abs``: absolute E after each move; ``retraction_e``: a retraction's E (its moves write E),
    None with firmware retraction (G10/G11 carry none)."""
    op, lay, kind = job.op, job.layer, job.kind
    n = len(op)
    moving = (op == TRAVEL) | (op == EXTRUDE) | (op == ZMOVE)
    retracting = (op == RETRACT) | (op == UNRETRACT)
    # F only where the speed changes from the previous G0/G1 (a G1 E retraction resets it).
    feed = np.rint(job.speed * 60.0)
    mv = np.flatnonzero(moving)
    has_f = np.zeros(n, bool)
    has_f[mv] = feed[mv] != np.concatenate([[-1.0], feed[mv][:-1]])
    has_xy = (op == EXTRUDE) | (op == TRAVEL)
    has_xy[0] |= op[0] == ZMOVE  # the very first move goes to X Y Z at once
    has_z = op == ZMOVE
    has_e = op == EXTRUDE
    e = e_abs
    if retraction_e is not None:
        after_e = np.flatnonzero(retracting[:-1]) + 1
        has_f[after_e] = moving[after_e]
        e = np.where(op == RETRACT, e_abs - retraction_e, e_abs)
        has_e |= retracting
    lines = move_lines(commands, op, feed, has_f, job.xyz, has_xy, has_z, e, has_e)

    ei = np.flatnonzero(op == EXTRUDE)
    changed = (kind[ei] != np.concatenate([[-2], kind[ei][:-1]])) | (lay[ei] != np.concatenate([[-2], lay[ei][:-1]]))
    for i in ei[changed].tolist():
        lines[i] = f";TYPE:{KINDS[kind[i]]}\n" + lines[i]
    first = np.flatnonzero(np.diff(np.concatenate([[-1], lay])) != 0)
    last = np.concatenate([first[1:] - 1, [n - 1]])
    for s, t in zip(first.tolist(), last.tolist()):
        li = int(lay[s])
        lines[s] = "\n".join(layer_heads[li]) + "\n" + lines[s]
        lines[t] = lines[t] + f"\n;TIME_ELAPSED:{elapsed_s[li]:.3f}"
    return "\n".join(lines.tolist()) + "\n"
