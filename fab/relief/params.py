"""Every parameter of the paper's relief maps, in one frozen dataclass, saved next to every output.

Sizes ending in ``_px`` are pixels of an image ``reference_width_px`` wide; they scale with the
width of the image actually processed, so a 200-pixel preview and the full photo look alike.
Depths are fractions of the depth map's range: 0 = farthest measured pixel, 1 = nearest.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Optional

from fab.errors import FabError

# name -> (meaning, unit). The TUI lists these; the TOML file repeats them as comments.
_MEANING = {
    "alpha": ("weight of the base map D_base in the blend α·D_base + D_detail", ""),
    "beta": ("weight of the locally equalised photo I_contrast in D_detail", ""),
    "gamma": ("weight of the smoothed edge map E in D_detail (negative: incised edges)", ""),
    "bins": ("histogram bins B of the adaptive equalisations", "bins"),
    "window_px": ("side of the depth-weighted CLAHE window", "px"),
    "clip": ("reference clip threshold θ: largest share of a window's pixels one bin keeps (1 = plain AHE)", "fraction"),
    "spread_k": ("threshold spread k: 0 = plain CLAHE, 1 = out-of-focus pixels get no extra contrast", ""),
    "focal_depth": ("depth in focus (0 = farthest, 1 = nearest); unset = median depth of the central third", "depth"),
    "d_max": ("output range D'max of the base map", "depth"),
    "photo_window_px": ("side of the adaptive-equalisation window for the photo (I_contrast)", "px"),
    "photo_clip": ("clip threshold of the photo's equalisation (1 = plain AHE)", "fraction"),
    "edge_sigma_px": ("σ of the selective Gaussian that smooths the Sobel edge map", "px"),
    "edge_tau": ("τ: neighbours whose gradient differs by more than this are not averaged (1 = a black/white step)", "gradient"),
    "dof_mu_px": ("μ: circle-of-confusion diameter per unit of depth away from focus", "px"),
    "coc_max_px": ("largest circle of confusion (diameter); farther pixels blur no more", "px"),
    "smooth_sigma_px": ("light Gaussian smoothing of D_base and I_contrast against equalisation noise (0 = none)", "px"),
    "reference_width_px": ("image width the *_px sizes are given for; they scale with the real width", "px"),
    "background_depth": ("depth beyond which (farther) everything is flat background; unset = no background", "depth"),
    "background_height": ("height of that background in D_final (0 = the base)", "fraction"),
    "cutout": ("1 = no background at all beyond background_depth: a cut-out relief (alpha 0 in D_final.png)", "0/1"),
    "detail_mm": ("β given as the height β·I_contrast rises on the print (instead of beta)", "mm"),
    "detail_layers": ("β given as that height in layers (instead of beta)", "layers"),
    "edge_mm": ("γ given as the height γ·E rises on the print (negative: incised; instead of gamma)", "mm"),
    "edge_layers": ("γ given as that height in layers (instead of gamma)", "layers"),
}

# The printer's spellings of β and γ: (unitless field, its mm field, its layers field).
HEIGHT_SPELLINGS = (("beta", "detail_mm", "detail_layers"), ("gamma", "edge_mm", "edge_layers"))
_OPTIONAL = ("focal_depth", "background_depth", "detail_mm", "detail_layers", "edge_mm", "edge_layers")

_WHOLE = ("bins", "reference_width_px", "cutout")
_SPATIAL = ("window_px", "photo_window_px", "edge_sigma_px", "dof_mu_px", "coc_max_px", "smooth_sigma_px")


@dataclass(frozen=True)
class ReliefParams:
    """D_final = DOF(α·D_base + D_detail), D_detail = β·I_contrast + γ·E (paper, sections 3-6)."""

    alpha: float = 1.0
    beta: float = 0.25
    gamma: float = 0.2
    bins: int = 256
    window_px: float = 161.0
    clip: float = 0.02
    spread_k: float = 0.6
    focal_depth: Optional[float] = None
    d_max: float = 1.0
    photo_window_px: float = 65.0
    photo_clip: float = 0.01
    edge_sigma_px: float = 1.0
    edge_tau: float = 0.08
    dof_mu_px: float = 40.0
    coc_max_px: float = 16.0
    smooth_sigma_px: float = 1.0
    reference_width_px: int = 640
    background_depth: Optional[float] = None
    background_height: float = 0.0
    cutout: int = 0
    detail_mm: Optional[float] = None
    detail_layers: Optional[float] = None
    edge_mm: Optional[float] = None
    edge_layers: Optional[float] = None

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in _OPTIONAL and value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"{f.name} must be a number, not {value!r}")
        if self.bins != int(self.bins) or not 2 <= self.bins <= 4096:
            raise ValueError(f"bins must be a whole number from 2 to 4096, not {self.bins}")
        if not 0.0 <= self.spread_k <= 1.0:
            raise ValueError(f"spread_k must lie in [0, 1], not {self.spread_k}")
        if self.focal_depth is not None and not 0.0 <= self.focal_depth <= 1.0:
            raise ValueError(f"focal_depth must lie in [0, 1] (0 = farthest, 1 = nearest), not {self.focal_depth}")
        if self.cutout not in (0, 1):
            raise ValueError(f"cutout must be 0 or 1, not {self.cutout}")
        if self.cutout and self.background_depth is None:
            raise ValueError("cutout needs background_depth (the depth beyond which nothing is printed)")
        for unitless, in_mm, in_layers in HEIGHT_SPELLINGS:
            if getattr(self, in_mm) is not None and getattr(self, in_layers) is not None:
                raise ValueError(f"give {unitless} as {in_mm} or as {in_layers}, not both")
        for name in ("detail_mm", "detail_layers"):
            if getattr(self, name) is not None and getattr(self, name) < 0:
                raise ValueError(f"{name} must not be negative, not {getattr(self, name)}")
        for name in ("background_depth", "background_height"):
            value = getattr(self, name)
            if value is not None and not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must lie in [0, 1], not {value}")
        for name in ("clip", "photo_clip"):
            if not 0.0 < getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must lie in (0, 1] (1 = no limit), not {getattr(self, name)}")
        for name in ("window_px", "photo_window_px", "d_max", "edge_tau", "reference_width_px"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, not {getattr(self, name)}")
        for name in ("alpha", "beta", "edge_sigma_px", "dof_mu_px", "coc_max_px", "smooth_sigma_px"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must not be negative, not {getattr(self, name)}")

    # --- description, scaling -------------------------------------------------------------
    @staticmethod
    def describe() -> dict[str, tuple[str, str]]:
        """Parameter name -> (short meaning, unit), in declaration order."""
        return {f.name: _MEANING[f.name] for f in fields(ReliefParams)}

    def scale_for_width(self, width_px: int) -> float:
        """Factor from ``*_px`` sizes to pixels of an image ``width_px`` wide."""
        return float(width_px) / float(self.reference_width_px)

    def px(self, name: str, width_px: int) -> float:
        """The spatial parameter ``name`` in pixels of an image ``width_px`` wide."""
        if name not in _SPATIAL:
            raise KeyError(name)
        return getattr(self, name) * self.scale_for_width(width_px)

    # --- TOML -----------------------------------------------------------------------------
    def to_toml(self) -> str:
        lines = ["# fab relief parameters (load with: fab relief ... --params FILE)"]
        for name, (meaning, unit) in self.describe().items():
            value = getattr(self, name)
            comment = f"  # {meaning}" + (f" [{unit}]" if unit else "")
            if value is None:
                lines.append(f"# {name} ={comment}")
                continue
            derived_from = self.spelled_as(name)
            if derived_from:  # the printer's spelling decides; the unitless value is what it came to
                lines.append(f"# {name} = {float(value)!r}  # from {derived_from} on this print{comment}")
                continue
            if name in _WHOLE:
                text = str(int(value))
            else:
                text = repr(float(value))
            lines.append(f"{name} = {text}{comment}")
        return "\n".join(lines) + "\n"

    @classmethod
    def from_mapping(cls, data: dict, source="parameters") -> "ReliefParams":
        known = {f.name: f for f in fields(cls)}
        values = {}
        for key, value in data.items():
            if key not in known:
                raise FabError(source, f"unknown parameter '{key}' (known: {', '.join(known)})")
            if key in _WHOLE:
                if isinstance(value, float) and value.is_integer():
                    value = int(value)
                if not isinstance(value, int) or isinstance(value, bool):
                    raise FabError(source, f"parameter '{key}' must be a whole number, not {value!r}")
            elif isinstance(value, int) and not isinstance(value, bool):
                value = float(value)
            values[key] = value
        for unitless, in_mm, in_layers in HEIGHT_SPELLINGS:
            given = [k for k in (unitless, in_mm, in_layers) if values.get(k) is not None]
            if len(given) > 1:
                raise FabError(source, f"give {unitless} one way: {' or '.join(given)}, not both")
        try:
            return cls(**values)
        except (TypeError, ValueError) as err:
            raise FabError(source, f"bad parameter: {err}") from None

    @classmethod
    def load(cls, path) -> "ReliefParams":
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise FabError(path, "no such parameter file") from None
        except (OSError, UnicodeDecodeError) as err:
            raise FabError(path, f"cannot be read ({err})") from None
        except tomllib.TOMLDecodeError as err:
            raise FabError(path, f"is not valid TOML ({err})") from None
        data.pop("print", None)  # the print's sizes, written for people (fab.relief.io.print_table)
        return cls.from_mapping(data, source=path)

    def spelled_as(self, unitless: str) -> Optional[str]:
        """For beta or gamma: the printer's spelling that decides it ('detail_mm', ...), or None."""
        for name, in_mm, in_layers in HEIGHT_SPELLINGS:
            if name == unitless:
                return in_mm if getattr(self, in_mm) is not None else in_layers if getattr(self, in_layers) is not None else None
        return None

    def replace(self, **changes) -> "ReliefParams":
        return dataclasses.replace(self, **changes)
