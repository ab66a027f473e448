"""`fab relief IMAGE --depth DEPTH -o DIR` (or `fab relief --photos INPUTS... -o DIR`): the paper's
relief maps from a photo and its depth map (or from what `fab depth` makes of phone photos)."""

from __future__ import annotations

from pathlib import Path

from fab.commands.numbers import integer, real

# The relief maps take about 85 bytes a pixel at their peak (1.0 GB at 12 MP): a larger photo is
# worked at this size so that no input takes more than 2 GiB.
MAX_PIXELS = 16_000_000


def register(sub) -> None:
    p = sub.add_parser(
        "relief",
        help="the paper's relief maps: D_base, D_detail, D_final",
        description="Photo + depth map -> D_orig, D_base, D_detail, D_final (16-bit PNG), params.toml, "
        "a shaded render of D_final and a contact sheet, all in DIR.",
    )
    p.add_argument("image", metavar="IMAGE", nargs="?", help="reference photo (anything OpenCV reads)")
    p.add_argument("--depth", metavar="DEPTH", help="depth map: PNG (8/16 bit), float TIFF, .npy or .pfm")
    p.add_argument("--photos", nargs="+", metavar="INPUT", help="instead of IMAGE --depth: a phone depth photo, or 2-30 photos (see fab depth)")
    p.add_argument("-o", "--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--params", metavar="FILE", help="relief parameters (TOML, e.g. a params.toml written by fab)")
    focus = p.add_mutually_exclusive_group()
    focus.add_argument("--focus", metavar="X,Y", help="focus on the depth of this image point (pixels)")
    focus.add_argument("--focal-depth", type=real(0, 1), metavar="V", help="focal depth, 0 = farthest .. 1 = nearest")
    p.add_argument("--depth-is-distance", action="store_true", help="the depth map holds distances (larger = farther)")
    p.add_argument("--lithophane", choices=["positive", "negative"],
                   help="instead of the paper's maps: thickness from brightness for a backlit print (no depth needed; "
                        "positive: dark is thick, 0.8 to 3 mm unless --base-mm/--relief-mm say otherwise)")
    maps = p.add_argument_group("relief parameters (override --params; `fab relief -h` lists them all)")
    for name, (meaning, unit) in _flag_params().items():
        about = meaning.replace("%", "%%") + (f" [{unit}]" if unit else "")
        if name == "cutout":
            maps.add_argument("--cutout", dest="param_cutout", action="store_const", const=1,
                              help="no background at all beyond --background-depth: a cut-out relief (D_final.png's alpha is 0 there)")
            continue
        kind = integer() if name in ("bins", "reference_width_px") else real()
        maps.add_argument(f"--{name.replace('_', '-')}", dest=f"param_{name}", type=kind, metavar="N" if name in ("bins", "reference_width_px") else "V",
                          help=about)
    pr = p.add_argument_group("the print (with --profile the maps are made printable: D_printable.png, printability.png)")
    pr.add_argument("--profile", metavar="NAME|FILE", help="printer profile the relief will be printed on (`fab profiles`)")
    pr.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="override a profile value (repeatable)")
    pr.add_argument("--width-mm", type=real(0, 2000, unit="mm", above=True), default=100.0, help="width of the print (default: %(default)s)")
    pr.add_argument("--relief-mm", type=real(0, 1000, unit="mm"), help="height of D_final = 1 above the base (default: 3; lithophane 2.2)")
    pr.add_argument("--relief-layers", type=real(0, 10000, above=True), metavar="N", help="instead of --relief-mm: that height in layers (--layer-mm or the profile's)")
    pr.add_argument("--base-mm", type=real(0, 1000, unit="mm", above=True), help="thickness of the base (default: 2; lithophane 0.8, its thinnest)")
    pr.add_argument("--layer-mm", type=real(0, 10, unit="mm", above=True), help="layer height (default: the profile's)")
    pr.add_argument("--no-printer-aware", dest="printer_aware", action="store_false",
                    help="with --profile: the paper's maps alone")
    p.set_defaults(func=run)


def _flag_params() -> dict:
    from fab.relief.params import ReliefParams

    return {name: about for name, about in ReliefParams.describe().items() if name != "focal_depth"}


def _params_from_args(args):
    """--params FILE, then the single-parameter flags over it (a flag for β or γ, in any spelling,
    replaces the file's spelling of it; two spellings of one given as flags are an error)."""
    from fab.errors import FabError
    from fab.relief.params import HEIGHT_SPELLINGS, ReliefParams

    params = ReliefParams.load(args.params) if args.params else ReliefParams()
    given = {name: getattr(args, f"param_{name}") for name in _flag_params() if getattr(args, f"param_{name}", None) is not None}
    if not given:
        return params
    base = {f: getattr(params, f) for f in params.describe() if getattr(params, f) is not None}
    for spellings in HEIGHT_SPELLINGS:
        flags = [name for name in spellings if name in given]
        if len(flags) > 1:
            raise FabError(" ".join("--" + f.replace("_", "-") for f in flags), "give one of these, not both: they set the same weight")
        if flags:
            for name in spellings:
                base.pop(name, None)
        elif params.spelled_as(spellings[0]):
            base.pop(spellings[0], None)  # the file's printer spelling decides, its unitless value is derived
    return ReliefParams.from_mapping({**base, **given}, source="--" + next(iter(given)).replace("_", "-"))


def _printer(args):
    """The --profile's printer (with --set), or None."""
    if not args.profile:
        return None
    import profiles

    printer_overrides, _ = profiles.parse_overrides(args.set)
    return profiles.load_printer(args.profile, printer_overrides)


def _layer_mm(args):
    """--layer-mm, checked against the profile; else the profile's; None without either."""
    from fab.solid import _checked_layer

    printer = _printer(args)
    return _checked_layer(printer, args.layer_mm) if printer is not None else args.layer_mm


def _geometry(args, cols: int):
    """The print's geometry for a map ``cols`` wide, or None (no --profile, or --no-printer-aware)."""
    if not args.profile or not args.printer_aware:
        return None
    from fab.errors import FabError
    from fab.relief.printable import geometry_for

    for flag, value in (("--width-mm", args.width_mm), ("--relief-mm", args.relief_mm), ("--base-mm", args.base_mm)):
        if not value > 0:
            raise FabError(flag, f"{value!r} mm: must be more than zero")
    return geometry_for(_printer(args), cols, args.width_mm, args.relief_mm, args.base_mm, _layer_mm(args))


def _sizes(args) -> None:
    """--relief-mm (or --relief-layers) and --base-mm default to the relief's 3 on 2 mm, or the
    lithophane's 0.8 to 3 mm."""
    relief_mm, base_mm = (2.2, 0.8) if args.lithophane else (3.0, 2.0)
    from fab.commands.solid_options import relief_from_args

    args.relief_mm = relief_from_args(args, relief_mm, _layer_mm(args) if args.relief_layers is not None else None)
    args.base_mm = base_mm if args.base_mm is None else args.base_mm


def parse_point(text: str) -> tuple[int, int]:
    from fab.errors import FabError

    try:
        x_text, y_text = text.split(",")
        return int(x_text), int(y_text)
    except ValueError:
        raise FabError("--focus", f"expected X,Y in pixels (e.g. 320,240), not '{text}'") from None


def run(args) -> int:
    import dataclasses

    from fab.errors import FabError
    from fab.progress import TextProgress
    from fab.relief.io import write_relief_outputs
    from fab.relief.params import ReliefParams
    from fab.relief.heights import PrintHeights, target_mm
    from fab.relief.pipeline import compute_relief, focal_depth_at, normalize_depth

    _sizes(args)
    if args.lithophane:
        return _lithophane(args)
    params = _params_from_args(args)
    if params.alpha == 0 and params.beta == 0 and params.gamma == 0 and not (params.spelled_as("beta") or params.spelled_as("gamma")):
        import sys

        print("fab: warning: alpha = beta = gamma = 0: the relief is flat (nothing is blended)", file=sys.stderr)
    focus = parse_point(args.focus) if args.focus else None
    if args.focal_depth is not None:
        try:
            params = dataclasses.replace(params, focal_depth=args.focal_depth)
        except ValueError as err:
            raise FabError("--focal-depth", str(err)) from None
    heights = PrintHeights(args.relief_mm, _layer_mm(args))
    for weight in ("beta", "gamma"):  # a height that cannot be converted stops here, before any work
        target_mm(params, weight, heights)
    progress = TextProgress()
    try:
        depth = _load(args, progress)
        if focus is not None:
            depth01 = normalize_depth(depth.depth, depth.valid_mask)
            params = dataclasses.replace(params, focal_depth=focal_depth_at(depth01, *focus))
        geometry = _geometry(args, depth.depth.shape[1])
        maps = compute_relief(depth.image_gray, depth.depth, params, depth.valid_mask, progress=progress, printer=geometry,
                              heights=heights)
        progress("writing outputs", None)
        written = write_relief_outputs(depth, maps, params, Path(args.out))
    finally:
        progress.close()
    invalid = 1.0 - float(depth.valid_mask.mean())
    print(f"relief maps of {depth.source} (focal depth {maps.focal_depth:.3f}, {invalid * 100:.1f} % of depth filled) in {Path(args.out).resolve()}:")
    for path in written:
        print(f"  {path.name}")
    if maps.printable is not None:
        print(maps.printable.report())
    return 0


def _load(args, progress):
    from fab.depth.files import load_image_and_depth
    from fab.errors import FabError

    if args.photos:
        if args.image or args.depth or args.depth_is_distance:
            raise FabError("--photos", "give either IMAGE --depth DEPTH or --photos INPUTS..., not both")
        import sys

        from fab.depth import load_inputs
        from fab.progress import no_progress

        # Piped, the depth stages stay quiet so that bad photos give one line on stderr.
        return load_inputs(args.photos, progress if sys.stderr.isatty() else no_progress)
    if not (args.image and args.depth):
        raise FabError("fab relief", "give IMAGE --depth DEPTH (or --photos INPUTS...)")
    _note_if_capped(args.image)
    return load_image_and_depth(args.image, args.depth, depth_is_distance=args.depth_is_distance,
                                max_pixels=MAX_PIXELS)


def _note_if_capped(image) -> None:
    import sys

    from fab.images import file_pixel_size

    size = file_pixel_size(image)
    if size and size[0] * size[1] > MAX_PIXELS:
        scale = (MAX_PIXELS / (size[0] * size[1])) ** 0.5
        print(f"fab: note: {image} is {size[0]}×{size[1]} px ({size[0] * size[1] / 1e6:.0f} MP); the relief is made at "
              f"{int(size[0] * scale)}×{int(size[1] * scale)} px (at most {MAX_PIXELS / 1e6:.0f} MP, to stay within 2 GiB)",
              file=sys.stderr)


def _lithophane(args) -> int:
    """`fab relief IMAGE --lithophane positive|negative -o DIR`: D_final.png is the thickness map."""
    from fab.depth.files import read_image_gray
    from fab.errors import FabError
    from fab.relief.lithophane import lithophane_map, write_lithophane_outputs
    from fab.relief.printable import printable_relief

    if args.photos or args.depth or not args.image:
        raise FabError("--lithophane", "give one IMAGE (a lithophane needs no depth)")
    image = read_image_gray(args.image)
    thickness = lithophane_map(image, negative=args.lithophane == "negative")
    geometry = _geometry(args, thickness.shape[1])
    printable = printable_relief(thickness, geometry) if geometry is not None else None
    written = write_lithophane_outputs(thickness, printable, Path(args.out), args)
    print(f"{args.lithophane} lithophane of {Path(args.image).name}, {args.base_mm:g} to {args.base_mm + args.relief_mm:g} mm thick, "
          f"in {Path(args.out).resolve()}:")
    for path in written:
        print(f"  {path.name}")
    if printable is not None:
        print(printable.report())
    print(f"mesh it with: fab mesh {Path(args.out) / 'D_final.png'} --base-mm {args.base_mm:g} --relief-mm {args.relief_mm:g} -o lithophane.stl")
    return 0
