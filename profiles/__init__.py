"""Printer and material profiles: TOML data in this package and in the operator's own folder
(``user_dir``, looked at first), loaded and validated by one loader.

>>> p = load_printer("ultimaker2")
>>> p.machine.width_mm, p.link.baud
(223.0, 250000)

Sections and keys are those of ``schema.PRINTER`` / ``schema.MATERIAL``; every value is checked,
and a bad file is a ``FabError`` naming the file, the key and the allowed range.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from pathlib import Path
from typing import Any, get_args, get_origin

from fab.errors import FabError
from profiles import schema, types

HERE = Path(__file__).parent
PRINTERS_DIR = HERE / "printers"
MATERIALS_DIR = HERE / "materials"


Printer = types.checked(types.Printer, schema.PRINTER)
Material = types.checked(types.Material, schema.MATERIAL)


def _describe(spec) -> str:
    t, *rest = spec
    if t is str and rest and isinstance(rest[0], list):
        return "one of " + ", ".join(repr(v) for v in rest[0])
    low, high = rest[0], rest[1]
    if get_origin(t) is list:
        return f"a list of {low} to {high} {_item_name(get_args(t)[0])}"
    if t is bool:
        return "true or false"
    if t is str:
        return f"text of {low} to {high} characters"
    return f"a number from {low} to {high}"


def _item_name(t) -> str:
    if t in (float, int, str):
        return f"{t.__name__} values"
    if get_origin(t) is tuple:
        return "[x, y] points"
    return "lists of " + _item_name(get_args(t)[0])  # list[list[...]]


def _conform(value: Any, t) -> Any:
    """``value`` as type ``t`` (lists become tuples), or ValueError."""
    if t is float or t is int:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or (t is int and not isinstance(value, int)):
            raise ValueError
        if not math.isfinite(value):  # TOML reads nan and inf as floats
            raise ValueError
        return t(value)
    if t is str or t is bool:
        if not isinstance(value, t):
            raise ValueError
        return value
    if not isinstance(value, (list, tuple)):
        raise ValueError
    args = get_args(t)
    if get_origin(t) is tuple:
        if len(value) != len(args):
            raise ValueError
        return tuple(_conform(v, a) for v, a in zip(value, args))
    return tuple(_conform(v, args[0]) for v in value)


def _check_value(where: str, key: str, value: Any, spec) -> Any:
    t, *rest = spec
    bad = FabError(where, f"key '{key}' = {value!r}: must be {_describe(spec)}")
    try:
        value = _conform(value, t)
    except ValueError:
        raise bad from None
    if t is bool:
        return value
    if t is str and rest and isinstance(rest[0], list):
        if value not in rest[0]:
            raise bad
        return value
    low, high = rest[0], rest[1]
    size = len(value) if t is str or get_origin(t) is list else value
    if (low is not None and size < low) or (high is not None and size > high):
        raise bad
    return value


def _build(cls, data: dict, where: str, overrides: dict | None = None):
    spec = cls._spec
    data = {k: dict(v) if isinstance(v, dict) else v for k, v in data.items()}
    for dotted, value in (overrides or {}).items():
        section, _, key = dotted.partition(".")
        if section not in spec or key not in spec[section]:
            known = ", ".join(f"{section}.{k}" for k in spec[section]) if section in spec else ", ".join(spec)
            raise FabError(f"--set {dotted}", f"no such key in {where} (allowed: {known})")
        data.setdefault(section, {})[key] = value
    for section in data:
        if section not in spec:
            raise FabError(where, f"unknown section [{section}] (allowed: {', '.join(spec)})")
    sections = {}
    for section, keys in spec.items():
        given = data.get(section)
        if not isinstance(given, dict):
            raise FabError(where, f"missing section [{section}]")
        for key in given:
            if key not in keys:
                raise FabError(where, f"unknown key '{section}.{key}' (allowed: {', '.join(keys)})")
        values = {}
        for key, kspec in keys.items():
            has_default = len(kspec) == 4
            if key not in given:
                if has_default:
                    values[key] = _conform(kspec[3], kspec[0])
                    continue
                raise FabError(where, f"missing key '{section}.{key}' ({_describe(kspec)})")
            dotted = f"{section}.{key}"
            source = f"--set {dotted} (over {where})" if dotted in (overrides or {}) else where
            values[key] = _check_value(source, dotted, given[key], kspec[:3] if has_default else kspec)
        sections[section] = cls._sections[section](**values)
    return cls(**sections, path=where)


def parse_overrides(assignments) -> tuple[dict, dict]:
    """``["machine.nozzle_mm=0.6", "material.hotend_c=215"]`` -> (printer overrides, material overrides).

    Values are read as TOML values (numbers, true/false, [lists], "text"); a bare word is text.
    Keys of the ``material`` section go to the material, all others to the printer.
    """
    printer, material = {}, {}
    for text in assignments or ():
        dotted, eq, raw = text.partition("=")
        dotted = dotted.strip()
        if not eq or "." not in dotted:
            raise FabError(f"--set {text}", "expected SECTION.KEY=VALUE, for example machine.nozzle_mm=0.6")
        try:
            value = tomllib.loads(f"v = {raw.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw.strip()
        (material if dotted.partition(".")[0] in schema.MATERIAL else printer)[dotted] = value
    return printer, material


def _read_toml(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise FabError(path, "no such profile file") from None
    except tomllib.TOMLDecodeError as err:
        raise FabError(path, f"not valid TOML: {err}") from None
    except UnicodeDecodeError:
        raise FabError(path, "not valid TOML: not UTF-8 text") from None
    except OSError as err:
        raise FabError(path, f"cannot read: {err.strerror}") from None


def user_dir(kind: str) -> Path:
    """The operator's own profiles of ``kind`` ("printer" or "material"):
    ``$XDG_CONFIG_HOME/fab/profiles/printers/`` (``~/.config`` when XDG_CONFIG_HOME is unset)."""
    base = os.environ.get("XDG_CONFIG_HOME") or Path.home() / ".config"
    return Path(base) / "fab" / "profiles" / f"{kind}s"


def package_dir(kind: str) -> Path:
    return PRINTERS_DIR if kind == "printer" else MATERIALS_DIR


def _search_dirs(kind: str, beside: Path | None = None) -> list[Path]:
    """Where a profile named without a path is looked for, first match wins: the user folder, the
    folder of the file that names it (for ``inherits``), then the package."""
    dirs = [user_dir(kind)] + ([beside] if beside is not None else []) + [package_dir(kind)]
    return list(dict.fromkeys(d.resolve() if d.exists() else d for d in dirs))


def _read_inherited(path: Path, kind: str, seen=()) -> dict:
    """The file's tables laid over those of the profile its ``inherits`` key names (a variant of a
    machine says only what differs), looked up in the user folder, beside the file, then in the
    package. The child's value of a key replaces the parent's whole."""
    data = _read_toml(path)
    head = data.get(kind)
    parent = head.get("inherits") if isinstance(head, dict) else None
    if not parent:
        return data
    if not isinstance(parent, str):
        raise FabError(path, f"key '{kind}.inherits' = {parent!r}: must be the name of another {kind} profile")
    seen = seen + (str(Path(path).resolve()),)
    try:
        parent_path = _resolve(parent, kind, beside=Path(path).resolve().parent, skip=seen)
    except FabError as err:
        raise FabError(path, f"key '{kind}.inherits' = {parent!r}: {err.problem}") from None
    if str(parent_path.resolve()) in seen:
        raise FabError(path, f"key '{kind}.inherits' = {parent!r}: profiles inherit from each other in a loop")
    merged = _read_inherited(parent_path, kind, seen)
    for section, table in data.items():
        if isinstance(table, dict) and isinstance(merged.get(section), dict):
            merged[section] = {**merged[section], **table}
        else:
            merged[section] = table
    merged[kind]["inherits"] = parent
    return merged


def _resolve(name_or_path, kind: str, beside: Path | None = None, skip=()) -> Path:
    """The file of a profile given by path, or by name in the search folders. ``skip``: files
    already on an ``inherits`` chain (a user's ultimaker2.toml may inherit the shipped one)."""
    candidate = Path(str(name_or_path))
    if candidate.suffix == ".toml" or candidate.parent != Path("."):
        return candidate
    found = [d / f"{name_or_path}.toml" for d in _search_dirs(kind, beside) if (d / f"{name_or_path}.toml").is_file()]
    for path in found:
        if str(path.resolve()) not in skip:
            return path
    if found:
        return found[0]  # only the file itself: the caller reports the loop
    known = ", ".join(_all_names(kind)) or "none"
    raise FabError(name_or_path, f"no {kind} profile of that name (known: {known})")


def _names(directory: Path) -> list[str]:
    return sorted(p.stem for p in directory.glob("*.toml"))


def _all_names(kind: str) -> list[str]:
    return sorted(set(_names(user_dir(kind))) | set(_names(package_dir(kind))))


def source_of(name: str, kind: str) -> Path:
    """The file a profile name stands for (the user's own first)."""
    return _resolve(name, kind)


def load_printer(name_or_path="ultimaker2", overrides: dict | None = None):
    """A printer profile by name (``NAME.toml`` in ``user_dir("printer")``, else in
    ``profiles/printers/``) or by path.

    ``overrides`` maps ``"section.key"`` to a value, checked like the file's own values.
    """
    path = _resolve(name_or_path, "printer")
    profile = _build(Printer, _read_inherited(path, "printer"), str(path), overrides)
    _check_printer(profile, overrides or {})
    return profile


def _check_printer(p, overrides: dict) -> None:
    def culprit(*keys):  # the --set the operator typed, if it set one of the keys, else the file
        given = [k for k in keys if k in overrides]
        return " ".join(f"--set {k}={overrides[k]}" for k in given) + f" (over {p.path})" if given else p.path

    layers = p.layers
    if not layers.min_mm <= layers.default_mm <= layers.max_mm:
        raise FabError(culprit("layers.default_mm", "layers.min_mm", "layers.max_mm"),
                       f"key 'layers.default_mm' = {layers.default_mm}: must be from layers.min_mm ({layers.min_mm}) to layers.max_mm ({layers.max_mm})")
    if p.machine.nozzle_mm not in p.machine.nozzle_options_mm:
        raise FabError(culprit("machine.nozzle_mm", "machine.nozzle_options_mm"),
                       f"key 'machine.nozzle_mm' = {p.machine.nozzle_mm}: must be one of machine.nozzle_options_mm {list(p.machine.nozzle_options_mm)}")


def load_material(name_or_path="pla", overrides: dict | None = None):
    """A material profile by name (the user's ``NAME.toml`` first, else ``profiles/materials/``) or by path."""
    path = _resolve(name_or_path, "material")
    return _build(Material, _read_inherited(path, "material"), str(path), overrides)


def check_material(printer, material) -> None:
    """A material the printer cannot reach is an error naming both files."""
    m, lim = material.material, printer.limits
    hot = max(m.hotend_c, m.first_layer_hotend_c)
    if hot > lim.max_hotend_c:
        raise FabError(material.path, f"needs a {hot:g} °C hot end; {printer.printer.display_name} reaches {lim.max_hotend_c:g} °C ({printer.path})")
    bed = max(m.bed_c, m.first_layer_bed_c)
    if printer.machine.heated_bed and bed > lim.max_bed_c:
        raise FabError(material.path, f"needs a {bed:g} °C bed; {printer.printer.display_name} reaches {lim.max_bed_c:g} °C ({printer.path})")


def printer_names() -> list[str]:
    return _all_names("printer")


def material_names() -> list[str]:
    return _all_names("material")
