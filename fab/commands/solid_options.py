"""The options that size a relief map into a solid, shared by `fab mesh` and `fab slice`.

One set of options and one function, so the STL and the G-code always describe the same object.
"""

from __future__ import annotations

from fab.commands.numbers import pair, real
from fab.progress import Progress, no_progress


def add_arguments(parser) -> None:
    g = parser.add_argument_group("size of the solid")
    size = g.add_mutually_exclusive_group()
    size.add_argument("--width-mm", type=real(0, 2000, unit="mm", above=True), help="width (X); the depth follows the map's aspect ratio (default 100)")
    size.add_argument("--fit", action="store_true", help="as large as the bed allows, less --margin-mm on every side")
    g.add_argument("--margin-mm", type=real(0, 1000, unit="mm"), default=10.0, help="free border on the bed with --fit (default: %(default)s)")
    g.add_argument("--pitch-mm", type=real(0, 100, unit="mm", above=True), help="finest grid spacing (default: half the nozzle width)")
    g.add_argument("--relief-mm", type=real(0, 1000, unit="mm"), help="height of white above the base (default: 3)")
    g.add_argument("--relief-layers", type=real(0, 10000, above=True), metavar="N", help="instead of --relief-mm: that height in layers (--layer-mm or the profile's)")
    g.add_argument("--base-mm", type=real(0, 1000, unit="mm", above=True), default=2.0, help="thickness of the flat base (default: %(default)s)")
    g.add_argument("--frame-mm", type=pair(0, 1000), metavar="W,H", help="a raised frame W mm wide, its top H mm above the base")
    g.add_argument("--hole-mm", type=real(0, 1000, unit="mm"), default=0.0, metavar="D", help="a hanging hole of diameter D at the top middle")
    g.add_argument("--no-printer-aware", dest="printer_aware", action="store_false",
                   help="take the map as it is (default: no ridge or pit narrower than a road, terraces on layers)")


def solid_from_args(args, printer, progress: Progress = no_progress, keep_clear_mm: float | None = None,
                    layers=None):
    """Read ``args.relief`` and size it for ``printer`` as the options say (``keep_clear_mm``: what
    --fit keeps off the bed clips around the part, see ``make_solid``; ``layers``, the slicer's
    ``Resolved`` settings, puts terraces on the layers the G-code will have)."""
    from fab.relief.io import read_relief
    from fab.solid import _checked_layer, make_solid

    frame_w, frame_h = args.frame_mm or (0.0, 0.0)
    relief, footprint = read_relief(args.relief)  # a cut-out where its alpha is 0
    relief_mm = relief_from_args(args, 3.0, _checked_layer(printer, args.layer_mm))
    return make_solid(relief, printer, width_mm=args.width_mm, fit=args.fit, margin_mm=args.margin_mm,
                      relief_mm=relief_mm, base_mm=args.base_mm, frame_width_mm=frame_w, footprint=footprint,
                      frame_height_mm=frame_h, hole_diameter_mm=args.hole_mm, pitch_mm=args.pitch_mm,
                      layer_mm=args.layer_mm, keep_clear_mm=keep_clear_mm, progress=progress,
                      printer_aware=args.printer_aware,
                      first_layer_mm=layers.first_mm if layers else None,
                      base_layer_mm=layers.base_layer_mm if layers else None)


def relief_from_args(args, default_mm: float, layer_mm) -> float:
    """The relief height of --relief-mm or --relief-layers (× ``layer_mm``), else ``default_mm``."""
    from fab.errors import FabError

    if args.relief_layers is None:
        return default_mm if args.relief_mm is None else args.relief_mm
    if args.relief_mm is not None:
        raise FabError("--relief-layers", "give the relief height once: --relief-mm or --relief-layers, not both")
    if layer_mm is None:
        raise FabError("--relief-layers", "a height in layers needs the layer height: give --profile or --layer-mm")
    return args.relief_layers * layer_mm



def print_warnings(solid, printer, layer_mm) -> None:
    """What the operator should know before printing (e.g. a relief spanning too few layers), and
    what the printer-aware step changed (one line)."""
    import sys

    if solid.printable is not None:
        print(solid.printable.report())

    from fab.solid import solid_warnings

    for warning in solid_warnings(solid, printer, layer_mm):
        print(f"fab: warning: {warning}", file=sys.stderr)
