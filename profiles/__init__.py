"""Printer and material profiles: TOML data in this package, loaded and validated by one loader.

>>> p = load_printer("ultimaker2")
>>> p.machine.width_mm, p.link.baud
(223.0, 250000)

Sections and keys are those of ``schema.PRINTER`` / ``schema.MATERIAL``; every value is checked,
and a bad file is a ``FabError`` naming the file, the key and the allowed range.
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path
from typing import Any, get_args, get_origin

from fab.errors import FabError
from profiles import schema

HERE = Path(__file__).parent
PRINTERS_DIR = HERE / "printers"
MATERIALS_DIR = HERE / "materials"


def _section_class(kind: str, section: str, keys: dict) -> type:
    return dataclasses.make_dataclass(
        f"{kind.title()}{section.title()}",
        [(key, _python_type(spec[0])) for key, spec in keys.items()],
        frozen=True,
    )


def _python_type(t):
    return tuple if get_origin(t) is list else t


def _profile_class(kind: str, spec: dict) -> type:
    sections = {name: _section_class(kind, name, keys) for name, keys in spec.items()}
    cls = dataclasses.make_dataclass(
        kind.title(),
        [(name, sec) for name, sec in sections.items()] + [("path", str)],
        frozen=True,
    )
    cls._sections = sections
    cls._spec = spec
    return cls


Printer = _profile_class("printer", schema.PRINTER)
Material = _profile_class("material", schema.MATERIAL)


def _describe(spec) -> str:
    t, *rest = spec
    if t is str and rest and isinstance(rest[0], list):
        return "one of " + ", ".join(repr(v) for v in rest[0])
    low, high = rest[0], rest[1]
    if get_origin(t) is list:
        return f"a list of {low} to {high} {get_args(t)[0].__name__} values"
    if t is bool:
        return "true or false"
    if t is str:
        return f"text of {low} to {high} characters"
    return f"a number from {low} to {high}"


def _check_value(where: str, key: str, value: Any, spec) -> Any:
    t, *rest = spec
    bad = FabError(where, f"key '{key}' = {value!r}: must be {_describe(spec)}")
    if t is bool:
        if not isinstance(value, bool):
            raise bad
        return value
    if t is str:
        if not isinstance(value, str):
            raise bad
        if rest and isinstance(rest[0], list):
            if value not in rest[0]:
                raise bad
        elif not rest[0] <= len(value) <= rest[1]:
            raise bad
        return value
    if get_origin(t) is list:
        item = get_args(t)[0]
        if not isinstance(value, list) or not rest[0] <= len(value) <= rest[1]:
            raise bad
        if item is float:
            if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
                raise bad
            return tuple(float(v) for v in value)
        if not all(isinstance(v, item) for v in value):
            raise bad
        return tuple(value)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise bad
    if t is int and not isinstance(value, int):
        raise bad
    low, high = rest[0], rest[1]
    if (low is not None and value < low) or (high is not None and value > high):
        raise bad
    return t(value)


def _build(cls, data: dict, where: str, overrides: dict | None = None):
    spec = cls._spec
    data = {k: dict(v) if isinstance(v, dict) else v for k, v in data.items()}
    for dotted, value in (overrides or {}).items():
        section, _, key = dotted.partition(".")
        if section not in spec or key not in spec[section]:
            raise FabError(where, f"unknown override '{dotted}' (sections: {', '.join(spec)})")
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
                    values[key] = kspec[3]
                    continue
                raise FabError(where, f"missing key '{section}.{key}' ({_describe(kspec)})")
            values[key] = _check_value(where, f"{section}.{key}", given[key], kspec[:3] if has_default else kspec)
        sections[section] = cls._sections[section](**values)
    return cls(**sections, path=where)


def _read_toml(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise FabError(path, "no such profile file") from None
    except tomllib.TOMLDecodeError as err:
        raise FabError(path, f"not valid TOML: {err}") from None
    except OSError as err:
        raise FabError(path, f"cannot read: {err.strerror}") from None


def _resolve(name_or_path, directory: Path, kind: str) -> Path:
    candidate = Path(str(name_or_path))
    if candidate.suffix == ".toml" or candidate.parent != Path("."):
        return candidate
    path = directory / f"{name_or_path}.toml"
    if not path.exists():
        known = ", ".join(_names(directory)) or "none"
        raise FabError(name_or_path, f"no {kind} profile of that name (known: {known})")
    return path


def _names(directory: Path) -> list[str]:
    return sorted(p.stem for p in directory.glob("*.toml"))


def load_printer(name_or_path="ultimaker2", overrides: dict | None = None):
    """A printer profile by name (``profiles/printers/NAME.toml``) or by path.

    ``overrides`` maps ``"section.key"`` to a value, checked like the file's own values.
    """
    path = _resolve(name_or_path, PRINTERS_DIR, "printer")
    profile = _build(Printer, _read_toml(path), str(path), overrides)
    _check_printer(profile)
    return profile


def _check_printer(p) -> None:
    layers = p.layers
    if not layers.min_mm <= layers.default_mm <= layers.max_mm:
        raise FabError(p.path, f"key 'layers.default_mm' = {layers.default_mm}: must be from layers.min_mm ({layers.min_mm}) to layers.max_mm ({layers.max_mm})")
    if p.machine.nozzle_mm not in p.machine.nozzle_options_mm:
        raise FabError(p.path, f"key 'machine.nozzle_mm' = {p.machine.nozzle_mm}: must be one of machine.nozzle_options_mm {list(p.machine.nozzle_options_mm)}")


def load_material(name_or_path="pla", overrides: dict | None = None):
    """A material profile by name (``profiles/materials/NAME.toml``) or by path."""
    path = _resolve(name_or_path, MATERIALS_DIR, "material")
    return _build(Material, _read_toml(path), str(path), overrides)


def printer_names() -> list[str]:
    return _names(PRINTERS_DIR)


def material_names() -> list[str]:
    return _names(MATERIALS_DIR)
