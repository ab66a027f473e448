"""`fab mesh RELIEF.png -o relief.stl`: a relief map as a watertight solid sized to the printer.

Writes the mesh (.stl binary, .3mf, .obj; -o may be repeated) and a preview PNG beside the first
output, all or nothing.
"""

from __future__ import annotations

from contextlib import ExitStack
from pathlib import Path

from fab.commands import profiles as profile_options
from fab.commands import solid_options
from fab.commands.numbers import real
from fab.errors import FabError


def register(sub) -> None:
    p = sub.add_parser("mesh", help="a relief map as a watertight solid (STL/3MF/OBJ) sized to the printer")
    p.add_argument("relief", help="relief map: 8/16-bit PNG (0 = base, white = full relief), float TIFF or .npy in [0, 1]")
    p.add_argument("-o", "--out", action="append", required=True, metavar="FILE",
                   help="mesh file, .stl (binary), .3mf or .obj; repeat for several formats")
    profile_options.add_arguments(p, material=False)
    solid_options.add_arguments(p)
    p.add_argument("--layer-mm", type=real(0, 10, unit="mm", above=True), help="layer height the print will use, for the warnings (default: the profile's)")
    p.add_argument("--max-error-mm", type=real(0, 100, unit="mm", above=True),
                   help="largest vertical deviation of the mesh from the relief (default: half the profile's thinnest layer)")
    p.add_argument("--preview", metavar="FILE.png", help="preview image (default: beside the first output, NAME.preview.png)")
    p.set_defaults(func=run)


def run(args) -> int:
    from fab.mesh import FORMATS, default_max_error_mm, relief_mesh, write_mesh
    from fab.mesh_preview import render_preview
    from fab.outputs import OutputSet
    from fab.progress import TextProgress

    outs = [Path(o) for o in args.out]
    for o in outs:
        if o.suffix.lower().lstrip(".") not in FORMATS:
            raise FabError(o, "unknown mesh format (use .stl, .3mf or .obj)")
    preview = Path(args.preview) if args.preview else outs[0].with_name(outs[0].stem + ".preview.png")
    if preview.suffix.lower() != ".png":
        raise FabError(preview, "the preview is a .png")
    printer, _ = profile_options.from_args(args)
    # sizing first: a request that cannot be met stops here, before any progress output
    solid = solid_options.solid_from_args(args, printer)
    max_error = args.max_error_mm if args.max_error_mm is not None else default_max_error_mm(printer)
    if not max_error > 0:
        raise FabError("--max-error-mm", f"{max_error!r}: must be more than zero")
    progress = TextProgress()
    try:
        mesh = relief_mesh(solid, max_error, progress=progress)
        progress("writing", None)
        import cv2

        with ExitStack() as stack:  # every file appears only when all are complete
            sets = {d: stack.enter_context(OutputSet(d)) for d in {o.parent for o in outs} | {preview.parent}}
            for o in outs:
                write_mesh(mesh, sets[o.parent], o.name)
            image = render_preview(mesh.vertices, mesh.triangles, title=Path(args.relief).name,
                                   base_mm=solid.base_mm)
            if not cv2.imwrite(str(sets[preview.parent].path(preview.name)), image):
                raise FabError(preview, "could not write the preview image")
    finally:
        progress.close()
    solid_options.print_warnings(solid, printer, args.layer_mm)
    print(f"{solid.width_mm:.2f} × {solid.depth_mm:.2f} × {solid.height_mm:.2f} mm on the {printer.printer.display_name}, "
          f"grid {solid.cols}×{solid.rows} at {solid.pitch_mm:.3f} mm, {len(mesh.triangles):,} triangles "
          f"(vertical error ≤ {max_error * 1000:.0f} µm), {mesh.volume_mm3 / 1000:.1f} cm³")
    for path in outs + [preview]:
        print(f"  {path}")
    return 0
