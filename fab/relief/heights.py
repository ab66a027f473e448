"""β and γ from heights on the print: the printer's spellings of the detail weights.

D_final is the blend α·D_base + β·I_contrast + γ·E scaled by its range, so on a print ``relief_mm``
high a weight w of a map in [0, 1] rises w·relief_mm/span at full strength, span being the blend's
range, which itself depends on the weights. Given heights h_i in mm for some terms (the others keep
their unitless weights), we look for the span s with weights w_i = s·h_i/relief_mm:

    s = range(F + s·W),   F = the terms with unitless weights,   W = Σ (h_i/relief_mm)·X_i.

h(s) = range(F + s·W) - s is convex (a range is a max of linear functions of s), h(0) = range(F) > 0,
and its slope is below range(W) - 1 < 0 when the heights together are below the relief: one root,
which Newton's method reaches from s = 0 without overshooting, exactly in a few steps (h is
piecewise linear).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fab.errors import FabError
from fab.relief.params import HEIGHT_SPELLINGS, ReliefParams


@dataclass(frozen=True)
class PrintHeights:
    """The print's vertical scale: ``relief_mm`` for D_final = 1, ``layer_mm`` (None: not known)."""

    relief_mm: float
    layer_mm: float | None = None


def target_mm(params: ReliefParams, unitless: str, heights: PrintHeights | None) -> float | None:
    """The height in mm that decides ``unitless`` ('beta' or 'gamma'), or None (its own weight)."""
    spelling = params.spelled_as(unitless)
    if spelling is None:
        return None
    value = float(getattr(params, spelling))
    flag = "--" + spelling.replace("_", "-")
    if heights is None or not heights.relief_mm > 0:
        raise FabError(flag, "a height on the print needs the print's relief height (--relief-mm, more than 0)")
    if spelling.endswith("_layers"):
        if heights.layer_mm is None:
            raise FabError(flag, "a height in layers needs the layer height: give --profile or --layer-mm")
        value *= heights.layer_mm
    if abs(value) > heights.relief_mm:
        raise FabError(flag, f"{abs(value):g} mm is more than the whole relief ({heights.relief_mm:g} mm)")
    return value


def resolve_weights(params: ReliefParams, base: np.ndarray, contrast: np.ndarray, edges: np.ndarray,
                    heights: PrintHeights | None) -> ReliefParams:
    """``params`` with β and γ worked out from their heights on the print (unchanged if none is given)."""
    targets = {name: target_mm(params, name, heights) for name, _, _ in HEIGHT_SPELLINGS}
    if all(t is None for t in targets.values()):
        return params
    maps = {"beta": contrast, "gamma": edges}
    fixed = np.multiply(base, np.float32(params.alpha))
    varying = np.zeros_like(fixed)
    for name, mm in targets.items():
        if mm is None:
            fixed += np.float32(getattr(params, name)) * maps[name]
        else:
            varying += np.float32(mm / heights.relief_mm) * maps[name]
    span = _root(fixed.ravel(), varying.ravel())
    if span is None:
        given = " + ".join(f"{params.spelled_as(n)} ({abs(t):.3g} mm)" for n, t in targets.items() if t is not None)
        raise FabError("--" + next(params.spelled_as(n) for n, t in targets.items() if t is not None).replace("_", "-"),
                       f"{given} cannot be reached on a {heights.relief_mm:g} mm relief: the detail would be "
                       "the whole relief (give smaller heights, a taller --relief-mm, or alpha > 0)")
    return params.replace(**{name: float(span * mm / heights.relief_mm) for name, mm in targets.items() if mm is not None})


def _root(fixed: np.ndarray, varying: np.ndarray, steps: int = 50) -> float | None:
    """The s > 0 with range(fixed + s·varying) = s, or None when there is none."""
    if float(np.ptp(varying)) >= 1.0 - 1e-6 or not float(np.ptp(fixed)) > 0:
        return None
    s = 0.0
    for _ in range(steps):
        blend = fixed + np.float32(s) * varying
        hi, lo = int(np.argmax(blend)), int(np.argmin(blend))
        h = float(blend[hi] - blend[lo]) - s
        slope = float(varying[hi] - varying[lo]) - 1.0
        if abs(h) <= 1e-7 * max(s, 1e-6):
            break
        s -= h / slope
    return s if s > 0 else None
