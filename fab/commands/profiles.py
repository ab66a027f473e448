"""`fab profiles [NAME]`: list the printer and material profiles, or show one with its overrides.

Other commands take the same three options through ``add_arguments`` / ``from_args``:
``--profile NAME|FILE``, ``--material NAME|FILE`` and ``--set SECTION.KEY=VALUE`` (repeatable).
"""

from __future__ import annotations

import argparse
import dataclasses

from fab.errors import FabError


def add_arguments(p, material: bool = True) -> None:
    """The printer/material options every command that needs a printer shares."""
    p.add_argument("--profile", default="ultimaker2", metavar="NAME|FILE",
                   help="printer profile (default: %(default)s; `fab profiles` lists them)")
    if material:
        p.add_argument("--material", default="pla", metavar="NAME|FILE",
                       help="material profile (default: %(default)s)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override one profile value, e.g. machine.nozzle_mm=0.6 or material.hotend_c=215 (repeatable)")


def from_args(args):
    """(printer, material) from the options of ``add_arguments``; material is None without --material."""
    import profiles

    printer_overrides, material_overrides = profiles.parse_overrides(args.set)
    printer = profiles.load_printer(args.profile, printer_overrides)
    name = getattr(args, "material", None)
    if name is None:
        if material_overrides:
            raise FabError("--set", "material.* overrides need a --material")
        return printer, None
    material = profiles.load_material(name, material_overrides)
    profiles.check_material(printer, material)
    return printer, material


def register(sub) -> None:
    p = sub.add_parser("profiles", help="list the printer and material profiles, or show one")
    p.add_argument("name", nargs="?", help="a printer or material to show in full (with any --set applied), "
                   "or import-cura DEFINITION.def.json to make a printer profile from Cura's definition")
    p.add_argument("definition", nargs="?", help=argparse.SUPPRESS)
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a value of the profile shown")
    p.add_argument("--copy", metavar="NAME", help="start a profile of your own: copy the shipped NAME into your profile folder")
    p.add_argument("--resources", metavar="DIR", help="import-cura: Cura's resources folder "
                   "(default: beside the definition, $FAB_CURA_RESOURCES or /usr/share/cura/resources)")
    p.add_argument("-o", "--out", metavar="FILE", help="import-cura: the profile file to write "
                   "(default: the user profile folder, named after the definition)")
    p.set_defaults(func=run)


def _import_cura(args) -> int:
    from profiles import cura

    if not args.definition:
        raise FabError("fab profiles import-cura", "give the Cura definition, e.g. creality_ender3.def.json")
    written, notes = cura.import_definition(args.definition, args.resources, args.out)
    for note in notes:
        print(f"note: {note}")
    print(f"wrote {written} (use it with --profile {written})")
    return 0


def run(args) -> int:
    import profiles

    if args.name == "import-cura":
        return _import_cura(args)
    if args.definition:
        raise FabError(args.definition, "unexpected argument (only import-cura takes a second one)")
    if args.copy:
        return _copy(args.copy)
    if args.name:
        printer_overrides, material_overrides = profiles.parse_overrides(args.set)
        if _is_material(args.name):
            print(_as_toml(profiles.load_material(args.name, material_overrides)))
        else:
            print(_as_toml(profiles.load_printer(args.name, printer_overrides)))
        return 0
    print("printers (--profile NAME):")
    rows = []
    for name in profiles.printer_names():
        p = profiles.load_printer(name)
        m = p.machine
        nozzles = "/".join(f"{n:g}" for n in m.nozzle_options_mm)
        rows.append((name, p.printer.display_name,
                     f"{m.width_mm:g}×{m.depth_mm:g}×{m.height_mm:g} mm",
                     f"nozzle {nozzles} mm", f"{m.filament_mm:g} mm filament",
                     f"layers {p.layers.min_mm:g}–{p.layers.max_mm:g} mm",
                     "heated bed" if m.heated_bed else "no heated bed",
                     f"{p.link.baud} baud {p.link.dialect}", _source(name, "printer")))
    _table(rows)
    print("materials (--material NAME):")
    rows = []
    for name in profiles.material_names():
        m = profiles.load_material(name).material
        rows.append((name, m.display_name, f"hot end {m.hotend_c:g} °C", f"bed {m.bed_c:g} °C",
                     f"fan {m.fan_percent:g} %", f"{m.density_g_cm3:g} g/cm³", _source(name, "material")))
    _table(rows)
    print("override any value with --set SECTION.KEY=VALUE; `fab profiles NAME` shows every key")
    print(f"your own profiles: {profiles.user_dir('printer')}/, {profiles.user_dir('material')}/ "
          "(looked at first; `fab profiles --copy NAME` starts one from a shipped profile)")
    return 0


def _source(name: str, kind: str) -> str:
    """Where the profile of that name comes from: "yours: PATH" or "shipped"."""
    import profiles

    path = profiles.source_of(name, kind)
    return "shipped" if path.parent.resolve() == profiles.package_dir(kind).resolve() else f"yours: {path}"


def _copy(name: str) -> int:
    """The shipped profile NAME copied into the user folder, to be edited there."""
    import profiles
    from fab.outputs import write_atomic

    kind = "material" if (profiles.package_dir("material") / f"{name}.toml").is_file() else "printer"
    shipped = profiles.package_dir(kind) / f"{name}.toml"
    if not shipped.is_file():
        known = ", ".join(profiles._names(profiles.package_dir("printer")) + profiles._names(profiles.package_dir("material")))
        raise FabError("--copy", f"{name!r}: no shipped profile of that name (shipped: {known})")
    target = profiles.user_dir(kind) / shipped.name
    if target.exists():
        raise FabError(target, "already exists: edit it, or remove it to copy the shipped one afresh")
    write_atomic(target, shipped.read_bytes())
    print(f"{target}: a copy of the shipped {kind} {name!r}; edit it, and `--profile {name}` uses it"
          if kind == "printer" else f"{target}: a copy of the shipped {kind} {name!r}; edit it, and `--material {name}` uses it")
    return 0


def _is_material(name: str) -> bool:
    import tomllib

    import profiles

    if name in profiles.material_names() or name in profiles.printer_names():
        return name in profiles.material_names()
    if name.endswith(".toml"):
        try:
            with open(name, "rb") as f:
                return "material" in tomllib.load(f)
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
            return False  # the printer loader reports the file's problem
    raise FabError(name, "no printer or material profile of that name (`fab profiles` lists them)")


def _table(rows) -> None:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for r in rows:
        print("  " + "  ".join(cell.ljust(w) for cell, w in zip(r, widths)).rstrip())


def _as_toml(profile) -> str:
    lines = [f"# {profile.path}"]
    for f in dataclasses.fields(profile):
        if f.name == "path":
            continue
        lines.append(f"[{f.name}]")
        for key, value in dataclasses.asdict(getattr(profile, f.name)).items():
            lines.append(f"{key} = {_toml_value(value)}")
        lines.append("")
    return "\n".join(lines).rstrip()


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, float):
        return f"{value:g}" if value == int(value) and abs(value) < 1e15 else repr(value)
    return str(value)
