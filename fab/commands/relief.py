"""`fab relief IMAGE --depth DEPTH -o DIR` (or `fab relief --photos INPUTS... -o DIR`): the paper's
relief maps from a photo and its depth map (or from what `fab depth` makes of phone photos)."""

from __future__ import annotations

from pathlib import Path

from fab.commands.numbers import real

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
    p.set_defaults(func=run)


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
    from fab.relief.pipeline import compute_relief, focal_depth_at, normalize_depth

    params = ReliefParams.load(args.params) if args.params else ReliefParams()
    focus = parse_point(args.focus) if args.focus else None
    if args.focal_depth is not None:
        try:
            params = dataclasses.replace(params, focal_depth=args.focal_depth)
        except ValueError as err:
            raise FabError("--focal-depth", str(err)) from None
    progress = TextProgress()
    try:
        depth = _load(args, progress)
        if focus is not None:
            depth01 = normalize_depth(depth.depth, depth.valid_mask)
            params = dataclasses.replace(params, focal_depth=focal_depth_at(depth01, *focus))
        maps = compute_relief(depth.image_gray, depth.depth, params, depth.valid_mask, progress=progress)
        progress("writing outputs", None)
        written = write_relief_outputs(depth, maps, params, Path(args.out))
    finally:
        progress.close()
    invalid = 1.0 - float(depth.valid_mask.mean())
    print(f"relief maps of {depth.source} (focal depth {maps.focal_depth:.3f}, {invalid * 100:.1f} % of depth filled) in {Path(args.out).resolve()}:")
    for path in written:
        print(f"  {path.name}")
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
