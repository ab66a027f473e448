"""`fab depth INPUTS... -o DEPTH.png`: the depth map of a phone depth photo or a photo sequence.

Writes DEPTH.png (16-bit, larger = nearer), DEPTH-confidence.png (16-bit, 0 = none, 65535 = sure),
DEPTH-image.png (the reference photo on the same grid, for `fab relief IMAGE --depth DEPTH`) and
DEPTH-preview.png (photo | depth | confidence side by side, filled pixels tinted red).
"""

from __future__ import annotations

import sys
from pathlib import Path

from fab.commands.numbers import integer
from fab.errors import FabError

DEPTH_SUFFIXES = {".png", ".tif", ".tiff"}


def register(sub) -> None:
    p = sub.add_parser(
        "depth",
        help="depth map from a phone depth photo, or from 2–30 photos (or a folder of them)",
        description="Depth of one phone depth photo (Lens Blur GDepth, Android Dynamic Depth, iPhone "
        "Portrait HEIC), or of the first of 2–30 photos taken a few centimetres apart.",
    )
    p.add_argument("inputs", nargs="+", metavar="INPUTS", help="photos, or a folder of photos")
    p.add_argument("-o", "--out", required=True, metavar="DEPTH.png", help="16-bit depth map to write")
    p.add_argument("--max-side-px", type=integer(64, 20000, unit="px"), default=1600, help="work at most at this long side (default: %(default)s)")
    p.set_defaults(func=run)


def run(args) -> int:
    from fab.depth import load_inputs
    from fab.depth.write import write_depth
    from fab.progress import TextProgress, no_progress

    out = Path(args.out)
    if out.suffix.lower() not in DEPTH_SUFFIXES:
        raise FabError(out, "the depth map is written as 16-bit PNG or TIFF: name it DEPTH.png")
    # A bar on a terminal; nothing when piped, so a failure stays one line on stderr.
    progress = TextProgress() if sys.stderr.isatty() else no_progress
    try:
        depth = load_inputs(args.inputs, progress=progress, max_side_px=args.max_side_px)
    finally:
        if isinstance(progress, TextProgress):
            progress.close()
    from fab.depth.files import check_size

    check_size(depth.depth.shape, args.inputs[0])  # too small for a relief: say so here, not at the next step
    written = write_depth(depth, out)
    h, w = depth.depth.shape
    print(f"depth of {depth.source}: {w}×{h} px, {100 * depth.valid_mask.mean():.1f} % measured")
    if depth.views:
        print("  measured by each photo: " + ", ".join(f"{name} {100 * share:.0f} %" for name, share in depth.views))
    for path in written:
        print(f"  {path}")
    return 0
