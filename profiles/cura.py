"""Read a Cura machine definition (``*.def.json``) into a fab printer profile.

    settings = CuraSettings.load("creality_ender3.def.json", resources="/usr/share/cura/resources")
    settings.value("machine_width")        # 235, from the definition's inherits chain
    text, notes = profile_toml(settings)   # a fab printer profile (TOML) and what was guessed

A definition names its parent with ``inherits`` down to ``fdmprinter.def.json`` (which holds every
setting and its default); each level's ``overrides`` replace properties of a setting, and the
extruder definition (``metadata.machine_extruder_trains["0"]``, down to ``fdmextruder.def.json``)
wins for the settings it defines, as in Cura's extruder stack. A setting's ``value`` (a Python
expression over other settings) wins over its ``default_value`` where both are given, as in Cura.
Expressions are evaluated when they are plain arithmetic (numbers, other settings, + - * / ** %,
comparisons, ``a if c else b``, min/max/round/abs/math.*, ``extruderValue(s)``); anything else
falls back to the ``default_value`` and is reported by key.

Cura's definitions are not shipped with fab: they come from an installed Cura (Debian's ``cura``
package holds them in ``/usr/share/cura/resources``).
"""

from __future__ import annotations

import ast
import json
import math
import os
import re
from pathlib import Path

from fab.errors import FabError

# Cura's G-code flavours fab can stream: its own writer speaks Marlin, and UltiGCode printers (the
# UM2 family) take Marlin G-code over USB as well.
FLAVORS = {"RepRap (Marlin/Sprinter)": "marlin", "UltiGCode": "ultigcode"}

# Placeholders of Cura's front end that are not settings (CuraEngineBackend's StartSliceJob).
ALIASES = {"travel_speed": "speed_travel", "print_temperature": "material_print_temperature",
           "print_bed_temperature": "material_bed_temperature"}
# fab heats to the material's first-layer temperatures itself, just before the start code: a
# heating command whose temperature is one of these is that same heating, and is left out.
HEATING_PLACEHOLDERS = {"material_print_temperature", "material_print_temperature_layer_0",
                        "material_initial_print_temperature", "default_material_print_temperature",
                        "material_bed_temperature", "material_bed_temperature_layer_0",
                        "default_material_bed_temperature", "print_temperature", "print_bed_temperature"}
HEATING_CODES = ("M104", "M109", "M140", "M190")

# Machine facts worth a note when the definition does not set them itself.
GENERIC_WATCH = ("machine_steps_per_mm_x", "machine_steps_per_mm_y", "machine_steps_per_mm_z", "machine_steps_per_mm_e",
                 "machine_max_feedrate_e", "machine_max_acceleration_x", "machine_max_acceleration_y",
                 "machine_max_jerk_xy", "machine_acceleration")

_PLACEHOLDER = re.compile(r"\{([^{}]*)\}")


class Unreadable(Exception):
    """A ``value`` expression that is not plain arithmetic over settings."""


def default_resources() -> Path | None:
    """Where an installed Cura keeps its resources: $FAB_CURA_RESOURCES, else Debian's folder."""
    env = os.environ.get("FAB_CURA_RESOURCES")
    for candidate in ([Path(env)] if env else []) + [Path("/usr/share/cura/resources")]:
        if (candidate / "definitions" / "fdmprinter.def.json").exists():
            return candidate
    return None


class CuraSettings:
    """The settings of one machine definition and its first extruder, evaluated on demand."""

    def __init__(self, machine: dict, extruder: dict, chain: list[Path], name: str, display_name: str,
                 fixed: dict | None = None):
        self._fixed = dict(fixed or {})  # key -> value taken as given (see ``assuming``)
        self._machine = machine  # key -> merged properties (type, default_value, value, ...)
        self._extruder = extruder
        self.chain = chain  # the files read, leaf first
        self.name = name
        self.display_name = display_name
        self.unreadable: dict[str, str] = {}  # key -> why its value expression was not used
        self._memo: dict = {}
        self._busy: set = set()

    @classmethod
    def load(cls, path, resources=None) -> "CuraSettings":
        path = Path(path)
        dirs = _search_dirs(path, resources)
        machine_files = _chain(path, dirs)
        machine, metadata = _merge(machine_files)
        trains = metadata.get("machine_extruder_trains") or {}
        extruder_files = []
        if "0" in trains:
            extruder_path = _find(trains["0"], dirs, path)
            extruder_files = _chain(extruder_path, dirs)
        extruder, _ = _merge(extruder_files)
        leaf = _read_json(path)
        display = leaf.get("name") or path.name
        name = path.name.removesuffix(".def.json")
        return cls(machine, extruder, machine_files + extruder_files, name, display)

    def assuming(self, **values) -> "CuraSettings":
        """The same definitions with some settings taken as given (e.g. another G-code flavour)."""
        view = CuraSettings(self._machine, self._extruder, self.chain, self.name, self.display_name,
                            {**self._fixed, **values})
        view.unreadable = self.unreadable
        return view

    def generic(self, key: str) -> bool:
        """True when no file above fdmprinter/fdmextruder sets the key: Cura's generic default,
        not the machine's own value."""
        return self._spec(key).get("_from") in (None, "fdmprinter.def.json", "fdmextruder.def.json")

    def has(self, key: str) -> bool:
        return key in self._extruder or key in self._machine

    def prop(self, key: str, prop: str):
        spec = self._spec(key)
        return spec.get(prop)

    def _spec(self, key: str) -> dict:
        spec = self._extruder.get(key) or self._machine.get(key)
        if spec is None:
            raise KeyError(key)
        return spec

    def value(self, key: str):
        """The setting's value: its expression evaluated where that is plain arithmetic, else its
        default (the key is then listed in ``unreadable``)."""
        if key in self._fixed:
            return self._fixed[key]
        if key in self._memo:
            return self._memo[key]
        spec = self._spec(key)
        v = spec.get("default_value")
        if "value" in spec and key not in self._busy:
            self._busy.add(key)
            try:
                v = self.evaluate(spec["value"])
            except Unreadable as why:
                self.unreadable[key] = str(why)
            finally:
                self._busy.discard(key)
        v = _typed(v, spec.get("type"))
        self._memo[key] = v
        return v

    def evaluate(self, expression):
        """A Cura ``value``/``maximum_value_warning`` expression (or a plain value) evaluated."""
        if not isinstance(expression, str):
            return expression
        try:
            tree = ast.parse(expression.strip(), mode="eval")
        except SyntaxError:
            raise Unreadable(f"not an expression: {expression!r}") from None
        return _Evaluator(self).visit(tree.body)


def _typed(v, kind):
    if kind == "float" and isinstance(v, (int, float)) and not isinstance(v, bool):
        return float(v)
    if kind == "int" and isinstance(v, float) and v == int(v):
        return int(v)
    return v


class _Evaluator(ast.NodeVisitor):
    """Plain arithmetic over settings; any other construct raises ``Unreadable`` naming it."""

    BINARY = {ast.Add: lambda a, b: a + b, ast.Sub: lambda a, b: a - b, ast.Mult: lambda a, b: a * b,
              ast.Div: lambda a, b: a / b, ast.FloorDiv: lambda a, b: a // b, ast.Mod: lambda a, b: a % b,
              ast.Pow: lambda a, b: a ** b}
    COMPARE = {ast.Eq: lambda a, b: a == b, ast.NotEq: lambda a, b: a != b, ast.Lt: lambda a, b: a < b,
               ast.LtE: lambda a, b: a <= b, ast.Gt: lambda a, b: a > b, ast.GtE: lambda a, b: a >= b,
               ast.In: lambda a, b: a in b, ast.NotIn: lambda a, b: a not in b}
    FUNCTIONS = {"min": min, "max": max, "round": round, "abs": abs, "int": int, "float": float,
                 "bool": bool, "str": str, "len": len, "sum": sum}
    MATH = {"sqrt", "ceil", "floor", "radians", "degrees", "tan", "atan", "sin", "cos", "pi", "log", "exp"}
    CONSTANTS = {"True": True, "False": False, "None": None}

    def __init__(self, settings: CuraSettings):
        self.s = settings

    def generic_visit(self, node):
        raise Unreadable(f"uses {type(node).__name__}, not plain arithmetic")

    def visit_Constant(self, node):
        return node.value

    def visit_Name(self, node):
        if node.id in self.CONSTANTS:
            return self.CONSTANTS[node.id]
        if not self.s.has(node.id):
            raise Unreadable(f"names '{node.id}', which is no setting")
        return self.s.value(node.id)

    def visit_List(self, node):
        return [self.visit(e) for e in node.elts]

    visit_Tuple = visit_List

    def visit_UnaryOp(self, node):
        v = self.visit(node.operand)
        if isinstance(node.op, ast.USub):
            return -v
        if isinstance(node.op, ast.UAdd):
            return +v
        if isinstance(node.op, ast.Not):
            return not v
        raise Unreadable(f"uses {type(node.op).__name__}")

    def visit_BinOp(self, node):
        op = self.BINARY.get(type(node.op))
        if op is None:
            raise Unreadable(f"uses {type(node.op).__name__}")
        return op(self.visit(node.left), self.visit(node.right))

    def visit_BoolOp(self, node):
        if isinstance(node.op, ast.And):
            v = True
            for e in node.values:
                v = self.visit(e)
                if not v:
                    return v
            return v
        v = False
        for e in node.values:
            v = self.visit(e)
            if v:
                return v
        return v

    def visit_Compare(self, node):
        left = self.visit(node.left)
        for op, right_node in zip(node.ops, node.comparators):
            right = self.visit(right_node)
            fn = self.COMPARE.get(type(op))
            if fn is None:
                raise Unreadable(f"uses {type(op).__name__}")
            if not fn(left, right):
                return False
            left = right
        return True

    def visit_IfExp(self, node):
        return self.visit(node.body) if self.visit(node.test) else self.visit(node.orelse)

    def visit_Attribute(self, node):
        if isinstance(node.value, ast.Name) and node.value.id == "math" and node.attr in self.MATH:
            return getattr(math, node.attr)
        raise Unreadable(f"uses the attribute {ast.unparse(node)}")

    def visit_Call(self, node):
        if node.keywords:
            raise Unreadable(f"calls {ast.unparse(node.func)} with keywords")
        name = ast.unparse(node.func)
        args = [self.visit(a) for a in node.args]
        # one extruder: every extruder's value is this one's
        if name == "extruderValue" and len(args) == 2:
            return self._setting(args[1])
        if name in ("extruderValues", "resolveOrValue") and len(args) == 1:
            v = self._setting(args[0])
            return [v] if name == "extruderValues" else v
        if name in self.FUNCTIONS:
            return self.FUNCTIONS[name](*args)
        if name.startswith("math.") and name[5:] in self.MATH:
            return getattr(math, name[5:])(*args)
        raise Unreadable(f"calls {name}(), which is not arithmetic")

    def _setting(self, key):
        if not isinstance(key, str) or not self.s.has(key):
            raise Unreadable(f"asks for {key!r}, which is no setting")
        return self.s.value(key)


# -- the definition files ---------------------------------------------------------------------------


def _search_dirs(path: Path, resources) -> list[Path]:
    dirs = []
    if resources is not None:
        r = Path(resources)
        if not r.is_dir():
            raise FabError(r, "no such folder (give Cura's resources folder, e.g. /usr/share/cura/resources)")
        dirs += [r / "definitions", r / "extruders"]
    here = path.parent
    dirs += [here, here.parent / "definitions", here.parent / "extruders"]
    default = default_resources()
    if resources is None and default is not None:
        dirs += [default / "definitions", default / "extruders"]
    return dirs


def _find(name: str, dirs: list[Path], asked_by: Path) -> Path:
    for d in dirs:
        candidate = d / f"{name}.def.json"
        if candidate.exists():
            return candidate
    raise FabError(asked_by, f"needs {name}.def.json, which is not beside it nor in a Cura resources folder "
                             "(give --resources DIR, e.g. /usr/share/cura/resources)")


def _read_json(path: Path) -> dict:
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FabError(path, "no such Cura definition file") from None
    except json.JSONDecodeError as err:
        raise FabError(path, f"not valid JSON: {err}") from None
    except OSError as err:
        raise FabError(path, f"cannot read: {err.strerror}") from None
    if not isinstance(data, dict):
        raise FabError(path, "not a Cura definition (expected a JSON object)")
    return data


def _chain(path: Path, dirs: list[Path]) -> list[Path]:
    """The file and its ancestors, leaf first, down to the one without ``inherits``."""
    chain = [path]
    while True:
        data = _read_json(chain[-1])
        parent = data.get("inherits")
        if not parent:
            return chain
        parent_path = _find(parent, dirs, chain[-1])
        if parent_path in chain:
            raise FabError(chain[-1], f"'inherits': \"{parent}\" makes a loop")
        chain.append(parent_path)


def _merge(files: list[Path]) -> tuple[dict, dict]:
    """Settings (key -> properties) and metadata of a chain, root's first, overridden leafwards."""
    settings: dict[str, dict] = {}
    metadata: dict = {}

    def walk(tree: dict):
        for key, spec in tree.items():
            if not isinstance(spec, dict):
                continue
            if spec.get("type") != "category":
                settings[key] = {k: v for k, v in spec.items() if k != "children"}
            walk(spec.get("children") or {})

    for path in reversed(files):
        data = _read_json(path)
        walk(data.get("settings") or {})
        metadata.update(data.get("metadata") or {})
        for key, props in (data.get("overrides") or {}).items():
            if isinstance(props, dict):
                settings.setdefault(key, {}).update(props, _from=path.name)
    return settings, metadata


# -- the fab profile ----------------------------------------------------------------------------------


def _section_values(s: CuraSettings, notes: list[str]) -> dict:
    """fab's printer profile as data (section -> key -> value), each value from Cura's settings."""
    v = s.value
    flavor_name = v("machine_gcode_flavor")
    flavor = FLAVORS.get(flavor_name)
    if flavor is None:
        raise FabError(s.chain[0], f"machine_gcode_flavor = \"{flavor_name}\": fab streams Marlin G-code only "
                                   f"(Cura's {' or '.join(FLAVORS)})")
    nozzle = v("machine_nozzle_size")
    gantry = v("gantry_height")
    one_at_a_time = gantry if gantry < min(v("machine_height"), 2000) else 0.0  # Cura's "no gantry"
    layer_max = s.evaluate(s.prop("layer_height", "maximum_value_warning") or 0.3)
    layer_min = s.evaluate(s.prop("layer_height", "minimum_value_warning") or 0.04)
    default_layer = v("layer_height")
    # fab streams Marlin G-code over USB: an UltiGCode printer's start and end code are the ones
    # Cura's own formulas give for the Marlin flavour (the SD-card ones are near empty).
    usb = s.assuming(machine_gcode_flavor="RepRap (Marlin/Sprinter)") if flavor == "ultigcode" else s
    start, end = (_gcode_lines(usb, key, notes) for key in ("machine_start_gcode", "machine_end_gcode"))
    generic = [k for k in GENERIC_WATCH if s.generic(k)]
    if generic:
        notes.append("the definition leaves these at Cura's generic defaults (check them against the "
                     "printer's firmware): " + ", ".join(generic))
    hop = v("retraction_hop") if v("retraction_hop_enabled") else 0.0
    notes.append("Cura does not say: link.baud 115200, receive buffer 128 bytes and 4 command slots are "
                 "Marlin 2's defaults (BAUDRATE, RX_BUFFER_SIZE, BUFSIZE); limits.min_extrude_c 170 is "
                 "Marlin's EXTRUDE_MINTEMP")
    return {
        "printer": {"name": s.name, "display_name": str(v("machine_name") or s.display_name)},
        "machine": {
            "width_mm": v("machine_width"), "depth_mm": v("machine_depth"), "height_mm": v("machine_height"),
            "heated_bed": bool(v("machine_heated_bed")), "nozzle_mm": nozzle, "nozzle_options_mm": [nozzle],
            "filament_mm": v("material_diameter"), "origin_at_center": bool(v("machine_center_is_zero")),
            "gantry_height_mm": float(one_at_a_time),
            "head_polygon_mm": v("machine_head_with_fans_polygon"),
            "disallowed_areas_mm": v("machine_disallowed_areas"),
        },
        "layers": {"min_mm": float(layer_min), "max_mm": round(float(layer_max), 3),
                   "default_mm": default_layer, "first_mm": v("layer_height_0")},
        "limits": {
            # Cura warns above these: the nearest it has to the firmware's maximum temperatures
            "max_hotend_c": float(s.evaluate(s.prop("material_print_temperature", "maximum_value_warning") or 285)),
            "max_bed_c": float(s.evaluate(s.prop("material_bed_temperature", "maximum_value_warning") or 130))
            if v("machine_heated_bed") else 0.0,
            "min_extrude_c": 170.0,
        },
        "motion": {
            "max_feedrate_x_mm_s": v("machine_max_feedrate_x"), "max_feedrate_y_mm_s": v("machine_max_feedrate_y"),
            "max_feedrate_z_mm_s": v("machine_max_feedrate_z"), "max_feedrate_e_mm_s": v("machine_max_feedrate_e"),
            "acceleration_mm_s2": v("machine_acceleration"),
            "jerk_xy_mm_s": v("machine_max_jerk_xy"), "jerk_z_mm_s": v("machine_max_jerk_z"),
            "jerk_e_mm_s": v("machine_max_jerk_e"),
            "max_acceleration_mm_s2": [v(f"machine_max_acceleration_{a}") for a in "xyze"],
            "steps_per_mm": [v(f"machine_steps_per_mm_{a}") for a in "xyze"],
        },
        "speeds": {
            "print_mm_s": v("speed_print"), "wall_outer_mm_s": v("speed_wall_0"), "wall_inner_mm_s": v("speed_wall_x"),
            "skin_mm_s": v("speed_topbottom"), "infill_mm_s": v("speed_infill"),
            "first_layer_mm_s": v("speed_print_layer_0"), "travel_mm_s": v("speed_travel"), "z_mm_s": v("speed_z_hop"),
        },
        "retraction": {
            "length_mm": v("retraction_amount"), "speed_mm_s": v("retraction_speed"),
            "min_travel_mm": v("retraction_min_travel"), "z_hop_mm": float(hop),
            "firmware": bool(v("machine_firmware_retract")),
        },
        "link": {"baud": 115200, "rx_buffer_bytes": 128, "command_slots": 4, "dialect": "marlin2"},
        "gcode": {"usb_flavor": "marlin", "sd_flavor": "ultigcode" if flavor == "ultigcode" else "marlin",
                  "start_usb": start, "end_usb": end},
    }


def _gcode_lines(s: CuraSettings, key: str, notes: list[str]) -> list[str]:
    """Cura's start/end code as fab's lines: setting placeholders filled in, fab's own heating in
    place of Cura's, anything else refused by name."""
    out = []
    for line in str(s.value(key) or "").splitlines():
        names = [m.group(1).split(",")[0].strip() for m in _PLACEHOLDER.finditer(line)]
        if not names:
            if line.strip():
                out.append(line.rstrip())
            continue
        command = line.split(";", 1)[0].strip().upper()
        if command.split(" ")[0] in HEATING_CODES and all(n in HEATING_PLACEHOLDERS for n in names):
            notes.append(f"{key}: left out `{line.strip()}`: fab heats to the material's first-layer "
                         "temperatures itself, just before the start code")
            continue

        def fill(m):
            name = m.group(1).split(",")[0].strip()
            name = ALIASES.get(name, name)
            if name in HEATING_PLACEHOLDERS or not s.has(name):
                raise FabError(s.chain[0], f"{key} uses {{{name}}}, which fab cannot fill in "
                                           "(edit that line of the start or end code, then import again)")
            value = s.value(name)
            if isinstance(value, float) and value == int(value):
                value = int(value)
            return str(value)

        out.append(_PLACEHOLDER.sub(fill, line).rstrip())
    return out


def profile_toml(s: CuraSettings) -> tuple[str, list[str]]:
    """The fab printer profile for ``s`` as TOML text, and the notes on what Cura did not say."""
    from fab.commands.profiles import _toml_value

    notes: list[str] = []
    data = _section_values(s, notes)
    for key, why in s.unreadable.items():
        notes.append(f"Cura's value of {key} could not be read ({why}): its default_value was used")
    head = [f"# Imported from Cura's {s.chain[0].name} by `fab profiles import-cura`.",
            "# Definition chain: " + " -> ".join(p.name for p in s.chain)]
    head += [f"# Note: {n}" for n in notes]
    lines = head
    for section, table in data.items():
        lines.append(f"\n[{section}]")
        for key, value in table.items():
            lines.append(f"{key} = {_toml_value(value)}")
    return "\n".join(lines) + "\n", notes


def user_profiles_dir() -> Path:
    """The user's own printer profiles: ``$XDG_CONFIG_HOME/fab/profiles`` (``~/.config/fab/profiles``)."""
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "fab" / "profiles"


def import_definition(path, resources=None, out=None) -> tuple[Path, list[str]]:
    """Write the fab profile of Cura definition ``path`` to ``out`` (default: the user profile
    folder, named after the definition) after checking it loads as a fab profile; returns (the file
    written, notes). Nothing is written when the profile would not load."""
    import tempfile

    import profiles
    from fab.outputs import write_atomic

    settings = CuraSettings.load(path, resources)
    text, notes = profile_toml(settings)
    target = Path(out) if out else user_profiles_dir() / f"{settings.name}.toml"
    with tempfile.TemporaryDirectory() as tmp:
        trial = Path(tmp) / target.name
        trial.write_text(text, encoding="utf-8")
        try:
            profiles.load_printer(trial)
        except FabError as err:
            raise FabError(path, f"Cura's values make no valid fab profile: {err.problem}") from None
    target.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(target, text)
    return target, notes
