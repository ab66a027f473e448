"""A lithophane: thickness from brightness, for a print lit from behind.

Not the paper's relief: the photo alone sets the thickness, thick where it is dark (positive; a
negative swaps them), so that light through the print shows the photo. The map is in [0, 1]: 0 the
thinnest (the base), 1 the thickest; with a printer it goes through the same printer-aware step as
a relief (fab.relief.printable), and `fab mesh` / `fab slice` size it with --base-mm (thinnest,
0.8 mm by default) and --relief-mm (thickest less thinnest, 2.2 mm).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fab.outputs import OutputSet

THIN_MM = 0.8
THICK_MM = 3.0


def lithophane_map(image_gray: np.ndarray, negative: bool = False) -> np.ndarray:
    """Thickness (float32, 0 = thinnest … 1 = thickest) of a [0, 1] grey photo: 1 - brightness
    (positive), or brightness (negative). Linear: the light through the print falls roughly
    linearly with thickness over the 0.8-3 mm of a white PLA lithophane."""
    image = np.clip(np.asarray(image_gray, dtype=np.float32), 0.0, 1.0)
    return image.copy() if negative else (np.float32(1.0) - image)


def write_lithophane_outputs(thickness: np.ndarray, printable, out_dir: Path, args) -> list[Path]:
    """D_final.png (the thickness map), its shaded render (of the printable map when there is one),
    and with a printer D_printable.png and printability.png; all or nothing."""
    from fab.errors import FabError
    from fab.relief import render
    from fab.relief.io import PRINTABILITY_FILE, PRINTABLE_FILE, SHADED_FILE, _imwrite, to_png16

    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise FabError(out_dir, f"cannot create the output folder ({err.strerror})") from None
    shown = printable.relief if printable is not None else thickness
    with OutputSet(out_dir) as out:
        _imwrite(out.path("D_final.png"), to_png16(thickness))
        _imwrite(out.path(SHADED_FILE), render.shaded(shown))
        out.path("lithophane.toml").write_text(
            f"# fab lithophane of {args.image}\nmode = \"{args.lithophane}\"\nthinnest_mm = {args.base_mm!r}\n"
            f"thickest_mm = {args.base_mm + args.relief_mm!r}\n")
        if printable is not None:
            _imwrite(out.path(PRINTABLE_FILE), to_png16(printable.relief))
            _imwrite(out.path(PRINTABILITY_FILE), render.printability(printable))
    return out.finals
