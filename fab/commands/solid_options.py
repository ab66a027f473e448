"""The options that size a relief map into a solid, shared by `fab mesh` and `fab slice`.

One set of options and one function, so the STL and the G-code always describe the same object.
"""

from __future__ import annotations

from fab.errors import FabError
from fab.progress import Progress, no_progress


def add_arguments(parser) -> None:
    g = parser.add_argument_group("size of the solid")
    size = g.add_mutually_exclusive_group()
    size.add_argument("--width-mm", type=float, help="width (X); the depth follows the map's aspect ratio (default 100)")
    size.add_argument("--fit", action="store_true", help="as large as the bed allows, less --margin-mm on every side")
    g.add_argument("--margin-mm", type=float, default=10.0, help="free border on the bed with --fit (default: %(default)s)")
    g.add_argument("--pitch-mm", type=float, help="finest grid spacing (default: half the nozzle width)")
    g.add_argument("--relief-mm", type=float, default=3.0, help="height of white above the base (default: %(default)s)")
    g.add_argument("--base-mm", type=float, default=2.0, help="thickness of the flat base (default: %(default)s)")
    g.add_argument("--frame-mm", metavar="W,H", help="a raised frame W mm wide, its top H mm above the base")
    g.add_argument("--hole-mm", type=float, default=0.0, metavar="D", help="a hanging hole of diameter D at the top middle")
    g.add_argument("--no-printer-aware", dest="printer_aware", action="store_false",
                   help="take the map as it is (default: no ridge or pit narrower than a road, terraces on layers)")


def solid_from_args(args, printer, progress: Progress = no_progress, layers: dict | None = None):
    """Read ``args.relief`` and size it for ``printer`` as the options say; ``layers`` (the slicer's
    resolved first_mm and base_layer_mm) puts terraces on the layers the G-code will have."""
    from fab.relief.io import read_relief_map
    from fab.solid import make_solid

    frame_w, frame_h = parse_frame(args.frame_mm)
    relief = read_relief_map(args.relief)
    return make_solid(relief, printer, width_mm=args.width_mm, fit=args.fit, margin_mm=args.margin_mm,
                      relief_mm=args.relief_mm, base_mm=args.base_mm, frame_width_mm=frame_w,
                      frame_height_mm=frame_h, hole_diameter_mm=args.hole_mm, pitch_mm=args.pitch_mm,
                      layer_mm=args.layer_mm, progress=progress, printer_aware=args.printer_aware,
                      first_layer_mm=(layers or {}).get("first_mm"), base_layer_mm=(layers or {}).get("base_layer_mm"))


def parse_frame(text) -> tuple[float, float]:
    if not text:
        return 0.0, 0.0
    try:
        w, h = (float(v) for v in text.split(","))
    except ValueError:
        raise FabError("--frame-mm", f"{text!r}: give the frame as WIDTH,HEIGHT in mm, e.g. 5,4") from None
    return w, h


def print_warnings(solid, printer, layer_mm) -> None:
    """What the operator should know before printing (e.g. a relief spanning too few layers), and
    what the printer-aware step changed (one line)."""
    import sys

    if solid.printable is not None:
        print(solid.printable.report())

    from fab.solid import solid_warnings

    for warning in solid_warnings(solid, printer, layer_mm):
        print(f"fab: warning: {warning}", file=sys.stderr)
