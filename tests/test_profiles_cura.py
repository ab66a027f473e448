"""`fab profiles import-cura`: Cura machine definitions into fab printer profiles.

A small definition chain written here checks the rules (inherits, the extruder, formulas,
placeholders, refusals); Cura's own definitions (Debian's `cura` package, found through
FAB_CURA_RESOURCES or /usr/share/cura/resources) check real machines, and are skipped without them.
"""

from __future__ import annotations

import dataclasses
import json
import re
import tomllib

import pytest

import profiles
from printer import gcode, preflight
from profiles import cura
from tests.conftest import assert_one_line_error, run_fab
from tests.test_slicer_cli import _relief_png

# The settings fab reads, with fdmprinter-like defaults (fdmprinter.def.json holds hundreds).
BASE = {
    "machine_name": ("str", "Unknown"), "machine_width": ("float", 100), "machine_depth": ("float", 100),
    "machine_height": ("float", 100), "machine_heated_bed": ("bool", False), "machine_center_is_zero": ("bool", False),
    "machine_gcode_flavor": ("enum", "RepRap (Marlin/Sprinter)"), "gantry_height": ("float", 99999999999),
    "machine_head_with_fans_polygon": ("polygon", [[-20, 10], [10, 10], [10, -10], [-20, -10]]),
    "machine_disallowed_areas": ("polygons", []), "machine_start_gcode": ("str", "G28"),
    "machine_end_gcode": ("str", "M84"), "machine_firmware_retract": ("bool", False),
    "layer_height": ("float", 0.1), "layer_height_0": ("float", 0.3),
    "material_print_temperature": ("float", 210), "material_bed_temperature": ("float", 60),
    "speed_print": ("float", 60), "speed_wall": ("float", 30), "speed_wall_0": ("float", 30),
    "speed_wall_x": ("float", 60), "speed_topbottom": ("float", 30), "speed_infill": ("float", 60),
    "speed_layer_0": ("float", 30), "speed_print_layer_0": ("float", 30), "speed_travel": ("float", 120),
    "speed_z_hop": ("float", 10), "retraction_amount": ("float", 6.5), "retraction_speed": ("float", 25),
    "retraction_min_travel": ("float", 1.5), "retraction_hop_enabled": ("bool", False),
    "retraction_hop": ("float", 1), "machine_acceleration": ("float", 4000), "machine_max_jerk_xy": ("float", 20),
    "machine_max_jerk_z": ("float", 0.4), "machine_max_jerk_e": ("float", 5),
    **{f"machine_max_feedrate_{a}": ("float", v) for a, v in zip("xyze", (299792458000, 299792458000, 299792458000, 299792458000))},
    **{f"machine_max_acceleration_{a}": ("float", v) for a, v in zip("xyze", (9000, 9000, 100, 10000))},
    **{f"machine_steps_per_mm_{a}": ("float", v) for a, v in zip("xyze", (50, 50, 50, 1600))},
}
EXTRUDER = {"extruder_nr": ("int", 0), "machine_nozzle_size": ("float", 0.4), "material_diameter": ("float", 2.85)}


def _settings(table, extra=None):
    out = {k: {"type": t, "default_value": v} for k, (t, v) in table.items()}
    for key, props in (extra or {}).items():
        out[key].update(props)
    return {"machine_settings": {"type": "category", "children": out}}


def write_chain(folder, overrides=None, extruder_overrides=None, name="testbot"):
    """fdmprinter -> testbot_base -> NAME, and testbot_extruder_0 -> fdmextruder, in one folder."""
    folder.mkdir(parents=True, exist_ok=True)
    fdm = _settings(BASE, {
        "layer_height": {"minimum_value_warning": "0.04",
                         "maximum_value_warning": "0.8 * min(extruderValues('machine_nozzle_size'))"},
        "material_print_temperature": {"maximum_value_warning": "285"},
        "material_bed_temperature": {"maximum_value_warning": "130"},
        "speed_wall": {"value": "speed_print / 2"}, "speed_wall_0": {"value": "speed_wall"},
        "speed_print_layer_0": {"value": "speed_layer_0"},
        "gantry_height": {"value": "machine_height"},
    })
    files = {
        "fdmprinter.def.json": {"name": "FFF", "version": 2, "metadata": {}, "settings": fdm},
        "fdmextruder.def.json": {"name": "Extruder", "version": 2, "metadata": {}, "settings": _settings(EXTRUDER)},
        "testbot_base.def.json": {
            "name": "Testbot base", "version": 2, "inherits": "fdmprinter",
            "metadata": {"machine_extruder_trains": {"0": "testbot_extruder_0"}},
            "overrides": {"machine_heated_bed": {"default_value": True}, "speed_print": {"value": 50},
                          "machine_nozzle_size": {"default_value": 0.8}},  # the extruder's wins
        },
        "testbot_extruder_0.def.json": {
            "name": "Extruder 1", "version": 2, "inherits": "fdmextruder",
            "overrides": {"machine_nozzle_size": {"default_value": 0.6}, "material_diameter": {"default_value": 1.75},
                          **(extruder_overrides or {})},
        },
        f"{name}.def.json": {
            "name": "Testbot 3000", "version": 2, "inherits": "testbot_base",
            "overrides": {
                "machine_name": {"default_value": "Testbot 3000"},
                "machine_width": {"default_value": 220}, "machine_depth": {"default_value": 200},
                "machine_height": {"default_value": 180},
                "machine_steps_per_mm_x": {"default_value": 80}, "machine_steps_per_mm_y": {"default_value": 80},
                "machine_steps_per_mm_z": {"default_value": 400}, "machine_steps_per_mm_e": {"default_value": 93},
                "machine_max_feedrate_x": {"value": 500}, "machine_max_feedrate_y": {"value": 500},
                "machine_max_feedrate_z": {"value": "5 * 2"}, "machine_max_feedrate_e": {"value": 25},
                "machine_acceleration": {"value": 500},
                "machine_disallowed_areas": {"default_value": [[[-110, 100], [-100, 100], [-100, 90], [-110, 90]]]},
                "speed_travel": {"value": "150.0 if speed_print < 60 else 250.0"},
                # a formula that is no arithmetic: its default is used and the key named
                "speed_infill": {"default_value": 45, "value": "__import__('os').getpid()"},
                "retraction_hop_enabled": {"value": "True"}, "retraction_hop": {"value": "layer_height * 2"},
                "machine_start_gcode": {"default_value": "G28 ; home\nM190 S{material_bed_temperature}\n"
                                                         "M109 S{material_print_temperature_layer_0}\n"
                                                         "G1 X5 Y{machine_depth} F{travel_speed}\nG92 E0"},
                "machine_end_gcode": {"default_value": "M104 S0\nG1 Y{machine_depth, 0}\nM84"},
                **(overrides or {}),
            },
        },
    }
    for file_name, data in files.items():
        (folder / file_name).write_text(json.dumps(data))
    return folder / f"{name}.def.json"


def test_a_definition_chain_becomes_a_profile_that_loads(tmp_path):
    definition = write_chain(tmp_path / "defs")
    res = run_fab("profiles", "import-cura", definition, env={"XDG_CONFIG_HOME": str(tmp_path / "config")})
    assert res.returncode == 0, res.stderr
    written = tmp_path / "config" / "fab" / "profiles" / "testbot.toml"
    assert str(written) in res.stdout
    p = profiles.load_printer(written)
    m = p.machine
    assert (m.width_mm, m.depth_mm, m.height_mm) == (220, 200, 180)
    assert m.nozzle_mm == 0.6 and m.filament_mm == 1.75  # the extruder's values win over the machine's
    assert m.heated_bed  # from the middle of the chain
    assert m.disallowed_areas_mm == (((-110, 100), (-100, 100), (-100, 90), (-110, 90)),)
    assert m.gantry_height_mm == 0  # Cura's "gantry = machine height": no one-at-a-time limit
    assert p.motion.max_feedrate_z_mm_s == 10  # "5 * 2"
    assert p.motion.steps_per_mm == (80, 80, 400, 93)
    assert p.speeds.print_mm_s == 50 and p.speeds.wall_outer_mm_s == 25  # speed_print / 2, through speed_wall
    assert p.speeds.travel_mm_s == 150  # the conditional
    assert p.speeds.infill_mm_s == 45  # its default: the formula was refused
    assert p.layers.max_mm == pytest.approx(0.48)  # 0.8 x the extruder's nozzle
    assert p.retraction.z_hop_mm == pytest.approx(0.2)
    # placeholders filled in, fab's own heating instead of Cura's, nothing else lost
    assert list(p.gcode.start_usb) == ["G28 ; home", "G1 X5 Y200 F150", "G92 E0"]
    assert list(p.gcode.end_usb) == ["M104 S0", "G1 Y200", "M84"]
    assert "could not be read" in res.stdout and "speed_infill" in res.stdout
    text = written.read_text()
    assert "testbot.def.json -> testbot_base.def.json -> fdmprinter.def.json" in text


def test_what_cannot_be_read_is_refused_by_name_and_nothing_is_written(tmp_path):
    out = tmp_path / "out.toml"
    bad_flavor = write_chain(tmp_path / "a", {"machine_gcode_flavor": {"default_value": "Griffin"}})
    assert_one_line_error(run_fab("profiles", "import-cura", bad_flavor, "-o", out), "Griffin", "Marlin")
    placeholder = write_chain(tmp_path / "b", {"machine_end_gcode": {"default_value": "M117 {print_time}"}})
    assert_one_line_error(run_fab("profiles", "import-cura", placeholder, "-o", out), "{print_time}")
    text_heat = write_chain(tmp_path / "c", {"machine_start_gcode": {"default_value": "M117 {material_print_temperature}"}})
    assert_one_line_error(run_fab("profiles", "import-cura", text_heat, "-o", out), "{material_print_temperature}")
    orphan = write_chain(tmp_path / "d")
    (tmp_path / "d" / "testbot_base.def.json").unlink()
    assert_one_line_error(run_fab("profiles", "import-cura", orphan, "-o", out, "--resources", tmp_path / "d"),
                          "testbot_base.def.json")
    junk = tmp_path / "junk.def.json"
    junk.write_text("{not json")
    assert_one_line_error(run_fab("profiles", "import-cura", junk, "-o", out), "junk.def.json", "JSON")
    # values a fab profile cannot hold: no file at all
    tiny = write_chain(tmp_path / "e", {"machine_width": {"default_value": 1}})
    assert_one_line_error(run_fab("profiles", "import-cura", tiny, "-o", out), "machine.width_mm")
    assert_one_line_error(run_fab("profiles", "import-cura", tmp_path / "missing.def.json", "-o", out), "missing")
    assert not out.exists()


def test_formulas_are_plain_arithmetic_only(tmp_path):
    s = cura.CuraSettings.load(write_chain(tmp_path / "defs"))
    assert s.evaluate("math.sqrt(machine_max_feedrate_x ** 2 + machine_max_feedrate_y ** 2)") == pytest.approx(707.1, abs=0.1)
    assert s.evaluate("max(1, min(extruderValues('machine_nozzle_size')))") == 1
    assert s.evaluate("'a' if machine_heated_bed and not machine_center_is_zero else 'b'") == "a"
    for bad in ("__import__('os')", "open('/etc/passwd')", "machine_width.real", "[x for x in (1, 2)]",
                "no_such_setting + 1", "lambda: 1"):
        with pytest.raises(cura.Unreadable):
            s.evaluate(bad)


# -- Cura's own definitions ----------------------------------------------------------------------------

needs_cura = pytest.mark.skipif(cura.default_resources() is None,
                                reason="Cura's definitions not installed (apt-get download cura; dpkg -x cura_*.deb DIR; "
                                       "FAB_CURA_RESOURCES=DIR/usr/share/cura/resources)")


@needs_cura
def test_curas_ender3_imports_slices_and_passes_preflight(tmp_path):
    definition = cura.default_resources() / "definitions" / "creality_ender3.def.json"
    profile = tmp_path / "ender3.toml"
    res = run_fab("profiles", "import-cura", definition, "-o", profile)
    assert res.returncode == 0, res.stderr
    p = profiles.load_printer(profile)
    assert (p.machine.width_mm, p.machine.depth_mm, p.machine.height_mm) == (235, 235, 250)
    assert p.machine.filament_mm == 1.75 and p.machine.heated_bed
    assert "G1 X0 Y235 ;Present print" in p.gcode.end_usb  # {machine_depth} filled in
    out = tmp_path / "e3.gcode"
    res = run_fab("slice", _relief_png(tmp_path / "relief.png"), "-o", out, "--profile", profile, "--width-mm", "20",
                  "--relief-mm", "1", "--layer-mm", "0.2")
    assert res.returncode == 0, res.stderr
    job = gcode.read_job(out.read_text().splitlines())
    assert preflight.check(job, p) == []
    assert any(jl.command.startswith("G1 X0.1 Y200") for jl in job.lines)  # Cura's purge line is in it


def _normal(line: str) -> str:
    return re.sub(r"(\d)\.0\b", r"\1", gcode.strip(line)).replace("+", "")


@needs_cura
def test_curas_ultimaker2_matches_the_shipped_profile_or_the_profile_says_why():
    s = cura.CuraSettings.load(cura.default_resources() / "definitions" / "ultimaker2.def.json")
    ours = profiles.load_printer("ultimaker2")
    theirs = cura._section_values(s, [])
    shipped = (profiles.PRINTERS_DIR / "ultimaker2.toml").read_text().splitlines()
    unexplained, compared = [], 0
    for section, table in theirs.items():
        mine = dataclasses.asdict(getattr(ours, section))
        for key, value in table.items():
            if key in ("name", "display_name"):
                continue
            compared += 1
            have = json.loads(json.dumps(mine[key]))
            if key in ("start_usb", "end_usb"):
                same = [c for c in map(_normal, have) if c] == [c for c in map(_normal, value) if c]
            elif isinstance(value, float) or isinstance(have, float):
                same = value == pytest.approx(have)
            else:
                same = value == have
            if same:
                continue
            # the key's line (or the comment line just above it) must say what Cura has
            i = next(n for n, line in enumerate(shipped) if re.match(rf"{key}\s*=", line))
            said = shipped[i] + (shipped[i - 1] if shipped[i - 1].startswith("#") else "")
            if "Cura" not in said.partition("#")[2] and "Cura" not in shipped[i - 1]:
                unexplained.append(f"{section}.{key}: Cura {value!r}, fab {have!r}")
    assert compared > 40
    assert not unexplained, unexplained
    # the values that matter most for a print agree outright
    m = ours.machine
    assert (m.width_mm, m.depth_mm, m.height_mm, m.filament_mm, m.nozzle_mm) == (
        s.value("machine_width"), s.value("machine_depth"), s.value("machine_height"),
        s.value("material_diameter"), s.value("machine_nozzle_size"))
    assert [list(map(list, a)) for a in m.disallowed_areas_mm] == s.value("machine_disallowed_areas")
    assert ours.retraction.firmware == s.value("machine_firmware_retract")


def test_import_cura_without_a_definition_is_one_line():
    assert_one_line_error(run_fab("profiles", "import-cura"), "import-cura")


def test_the_written_toml_is_plain_toml(tmp_path):
    text, notes = cura.profile_toml(cura.CuraSettings.load(write_chain(tmp_path / "defs")))
    data = tomllib.loads(text)
    assert data["printer"]["name"] == "testbot" and data["link"]["baud"] == 115200
    assert any("baud" in n for n in notes)
