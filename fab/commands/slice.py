"""`fab slice RELIEF -o relief.gcode --flavor usb|sd`: fab's own heightfield slicer.

RELIEF is a relief map (D_final.png from `fab relief`, any 8/16-bit grey PNG, float TIFF or .npy:
0 = base level, 1 = ``--relief-mm`` above it), read and sized into a solid for the printer exactly as
`fab mesh` does, so the STL and the G-code describe the same object.
"""

from __future__ import annotations

from pathlib import Path

from fab.errors import FabError


def register(sub) -> None:
    from fab.commands import profiles as profile_opts
    from fab.commands import solid_options
    from fab.commands.numbers import integer, real

    p = sub.add_parser("slice", help="slice a relief into G-code for the SD card (sd) or USB (usb)",
                       description="Slice a relief map straight from its heightfield into G-code.")
    p.add_argument("relief", help="relief map image (PNG/TIFF, grey; 16-bit keeps the detail)")
    p.add_argument("-o", "--out", required=True, help="G-code file to write")
    p.add_argument("--flavor", choices=["usb", "sd"], default="usb",
                   help="usb: Marlin, for streaming (temperatures, start/end code, E in mm); "
                        "sd: UltiGCode for the UM2's SD card (E in mm³, the printer heats itself) (default: %(default)s)")
    profile_opts.add_arguments(p)
    solid_options.add_arguments(p)
    s = p.add_argument_group("slicing")
    s.add_argument("--layer-mm", type=real(0, 10, unit="mm", above=True), help="layer height (default: the profile's)")
    s.add_argument("--first-layer-mm", type=real(0, 10, unit="mm", above=True), help="first layer height (default: the profile's)")
    s.add_argument("--variable-layers", action="store_true", help="thick layers in the flat base, thin ones in the relief")
    s.add_argument("--walls", type=integer(0, 100), default=2, help="walls per layer (default: %(default)s)")
    s.add_argument("--infill", type=real(0, 100, unit="%", above=True), default=20.0, metavar="PERCENT", help="infill density (default: %(default)s)")
    s.add_argument("--top-mm", type=real(0, 100, unit="mm"), default=0.8, help="solid skin under every exposed top (default: %(default)s)")
    s.add_argument("--bottom-mm", type=real(0, 100, unit="mm"), default=0.8, help="solid bottom (default: %(default)s)")
    s.add_argument("--adhesion", choices=["skirt", "brim", "none"], default="skirt", help="(default: %(default)s)")
    s.add_argument("--z-hop-mm", type=real(0, 50, unit="mm"), help="lift on retracted travels (default: the profile's)")
    s.add_argument("--max-deviation-mm", type=real(0, 10, unit="mm", above=True), help="contour simplification tolerance (default: nozzle/10)")
    s.add_argument("--min-segment-mm", type=real(0, 100, unit="mm"), default=0.5, help="shortest contour segment worth a move (default: %(default)s)")
    s.add_argument("--preview", metavar="DIR", help="also write toolpath and as-printed PNG previews into DIR")
    p.set_defaults(func=run)


def run(args) -> int:
    import slicer
    from fab.commands import profiles as profile_opts
    from fab.commands import solid_options
    from fab.outputs import OutputSet
    import sys

    from fab.progress import TextProgress, no_progress
    from slicer import gcode, preview

    out = Path(args.out)
    if out.suffix.lower() not in (".gcode", ".g", ".gco"):
        raise FabError(out, "the output must end in .gcode")
    printer, material = profile_opts.from_args(args)
    try:
        settings = slicer.SliceSettings(
            layer_mm=args.layer_mm, first_layer_mm=args.first_layer_mm, variable_layers=args.variable_layers,
            walls=args.walls, infill_percent=args.infill, top_mm=args.top_mm, bottom_mm=args.bottom_mm,
            adhesion=args.adhesion, z_hop_mm=args.z_hop_mm, max_deviation_mm=args.max_deviation_mm,
            min_segment_mm=args.min_segment_mm)
    except ValueError as err:
        raise FabError("fab slice", str(err)) from None
    progress = TextProgress() if sys.stderr.isatty() else no_progress
    try:
        clear_mm = slicer.adhesion_margin_mm(settings, settings.line_width_mm or printer.machine.nozzle_mm)
        solid = solid_options.solid_from_args(args, printer, progress, keep_clear_mm=clear_mm,
                                              layers=slicer.resolved(settings, printer))
        result = slicer.slice_solid(solid, printer, material, settings, progress=progress)
        progress("writing G-code", None)
        text, stats = gcode.render(result, flavor=args.flavor)
        images = preview.previews(result) if args.preview else {}
        with OutputSet(out.parent) as outputs:
            outputs.path(out.name).write_text(text)
            if images:
                with OutputSet(Path(args.preview)) as pics:
                    for name, image in images.items():
                        preview.write_png(pics.path(name), image)
    finally:
        if isinstance(progress, TextProgress):
            progress.close()
    solid_options.print_warnings(solid, printer, args.layer_mm)
    print(f"{out}: {args.flavor} G-code, {stats.layer_count} layers, {stats.lines} lines, "
          f"about {gcode.estimate.format_duration(stats.time_s)}, "
          f"{stats.filament_mm / 1000:.2f} m of {printer.machine.filament_mm:g} mm filament ({stats.mass_g:.1f} g)")
    return 0
