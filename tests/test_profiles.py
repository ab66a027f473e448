"""Printer and material profiles: the shipped data, validation of bad files, overrides, `fab profiles`."""

import math
import tomllib

import pytest

import profiles
from fab.errors import FabError
from profiles import schema
from tests.conftest import assert_one_line_error, run_fab

UM2 = profiles.PRINTERS_DIR / "ultimaker2.toml"


def test_every_shipped_profile_loads():
    assert {"ultimaker2", "ultimaker2_plus", "ultimaker2_go", "ultimaker2_extended", "marlin_i3"} <= set(profiles.printer_names())
    assert {"pla", "abs", "cpe"} <= set(profiles.material_names())
    for name in profiles.printer_names():
        p = profiles.load_printer(name)
        assert p.printer.name == name
        for material in profiles.material_names():
            profiles.check_material(p, profiles.load_material(material))
    for name in profiles.material_names():
        assert profiles.load_material(name).material.name == name


@pytest.mark.parametrize("name, size, heated, nozzles", [
    ("ultimaker2", (223, 223, 205), True, (0.4,)),
    ("ultimaker2_plus", (223, 223, 205), True, (0.25, 0.4, 0.6, 0.8)),
    ("ultimaker2_go", (120, 120, 115), False, (0.4,)),
    ("ultimaker2_extended", (223, 223, 305), True, (0.4,)),
])
def test_ultimaker2_family_facts(name, size, heated, nozzles):
    p = profiles.load_printer(name)
    m = p.machine
    assert (m.width_mm, m.depth_mm, m.height_mm) == size
    assert m.heated_bed is heated and m.nozzle_options_mm == nozzles and m.filament_mm == 2.85
    assert (p.layers.min_mm, p.layers.max_mm) == (0.02, 0.3)
    assert p.limits.max_hotend_c == 275 and p.limits.max_bed_c == (130 if heated else 0)
    mo = p.motion
    assert (mo.max_feedrate_x_mm_s, mo.max_feedrate_y_mm_s, mo.max_feedrate_z_mm_s, mo.max_feedrate_e_mm_s) == (300, 300, 40, 45)
    assert (mo.acceleration_mm_s2, mo.jerk_xy_mm_s) == (3000, 20)
    assert (p.link.baud, p.link.rx_buffer_bytes, p.link.command_slots, p.link.dialect) == (250000, 128, 8, "um2")
    assert (p.gcode.sd_flavor, p.gcode.usb_flavor) == ("ultigcode", "marlin")
    assert len(m.disallowed_areas_mm) == 4 and all(len(area) == 4 for area in m.disallowed_areas_mm)


def test_a_175mm_marlin_printer_exists():
    p = profiles.load_printer("marlin_i3")
    assert p.machine.filament_mm == 1.75
    assert (p.machine.width_mm, p.machine.depth_mm, p.machine.height_mm) == (250, 210, 210)
    assert (p.link.baud, p.link.dialect) == (115200, "marlin2")


def _write(tmp_path, text, name="bad.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


def _um2_without(line_start):
    return "\n".join(line for line in UM2.read_text().splitlines() if not line.startswith(line_start))


def _um2_with(old, new):
    text = UM2.read_text()
    assert old in text
    return text.replace(old, new, 1)


def test_missing_key_names_file_key_and_range(tmp_path):
    path = _write(tmp_path, _um2_without("nozzle_mm"))
    with pytest.raises(FabError) as err:
        profiles.load_printer(path)
    assert err.value.path == str(path)
    assert "missing key 'machine.nozzle_mm'" in err.value.problem and "0.1 to 2.0" in err.value.problem


def test_unknown_key_names_file_and_allowed_keys(tmp_path):
    path = _write(tmp_path, _um2_with("heated_bed = true", "heated_bed = true\nnozle_mm = 0.4"))
    with pytest.raises(FabError) as err:
        profiles.load_printer(path)
    assert err.value.path == str(path)
    assert "unknown key 'machine.nozle_mm'" in err.value.problem and "nozzle_mm" in err.value.problem


@pytest.mark.parametrize("old, new, key, allowed", [
    ("max_hotend_c = 275", "max_hotend_c = 900", "limits.max_hotend_c", "from 100 to 500"),
    ("baud = 250000", "baud = 2.5e5", "link.baud", "from 1200 to 4000000"),  # not an integer
    ('dialect = "um2"', 'dialect = "klipper"', "link.dialect", "one of 'um2', 'marlin2'"),
    ("heated_bed = true", 'heated_bed = "yes"', "machine.heated_bed", "true or false"),
    ("nozzle_options_mm = [0.4]", "nozzle_options_mm = []", "machine.nozzle_options_mm", "a list of 1 to 16"),
    ("head_polygon_mm = [[-42, 12]", "head_polygon_mm = [[-42, 12, 3]", "machine.head_polygon_mm", "[x, y] points"),
])
def test_out_of_range_value_names_file_key_and_range(tmp_path, old, new, key, allowed):
    path = _write(tmp_path, _um2_with(old, new))
    with pytest.raises(FabError) as err:
        profiles.load_printer(path)
    assert err.value.path == str(path)
    assert f"key '{key}'" in err.value.problem and allowed in err.value.problem, err.value.problem


def test_cross_checks(tmp_path):
    path = _write(tmp_path, _um2_with("default_mm = 0.1", "default_mm = 0.01"))
    with pytest.raises(FabError, match="layers.default_mm"):
        profiles.load_printer(path)
    path = _write(tmp_path, _um2_with("nozzle_mm = 0.4", "nozzle_mm = 0.6"))
    with pytest.raises(FabError, match=r"nozzle_options_mm \[0.4\]"):
        profiles.load_printer(path)


def test_bad_material_and_bad_toml(tmp_path):
    pla = (profiles.MATERIALS_DIR / "pla.toml").read_text()
    path = _write(tmp_path, pla.replace("hotend_c = 210", "hotend_c = 20", 1))
    with pytest.raises(FabError, match=r"key 'material.hotend_c' = 20: must be a number from 150 to 400"):
        profiles.load_material(path)
    path = _write(tmp_path, "[material\nname=", "broken.toml")
    with pytest.raises(FabError, match="not valid TOML"):
        profiles.load_material(path)
    with pytest.raises(FabError, match="known: .*pla"):
        profiles.load_material("unobtainium")


def test_inheritance_takes_the_parent_and_overrides_keys(tmp_path):
    plus = profiles.load_printer("ultimaker2_plus")
    um2 = profiles.load_printer("ultimaker2")
    assert plus.motion == um2.motion and plus.link == um2.link
    assert plus.machine.gantry_height_mm == 52 and um2.machine.gantry_height_mm == 48
    a = _write(tmp_path, '[printer]\nname = "a"\ndisplay_name = "A"\ninherits = "' + str(tmp_path / "b.toml") + '"\n', "a.toml")
    _write(tmp_path, '[printer]\nname = "b"\ndisplay_name = "B"\ninherits = "' + str(a) + '"\n', "b.toml")
    with pytest.raises(FabError, match="loop"):
        profiles.load_printer(a)


def test_every_key_has_a_sensible_spec():
    """Schema as data: optional keys' defaults pass their own checks."""
    for spec in (schema.PRINTER, schema.MATERIAL):
        for section, keys in spec.items():
            for key, kspec in keys.items():
                if len(kspec) == 4:
                    profiles._check_value("schema", f"{section}.{key}", kspec[3], kspec[:3])


def test_overrides_parse_route_and_validate():
    printer_o, material_o = profiles.parse_overrides(["machine.nozzle_mm=0.6", "material.hotend_c=215", "printer.display_name=My UM2+"])
    assert printer_o == {"machine.nozzle_mm": 0.6, "printer.display_name": "My UM2+"}
    assert material_o == {"material.hotend_c": 215}
    p = profiles.load_printer("ultimaker2_plus", printer_o)
    assert p.machine.nozzle_mm == 0.6 and p.printer.display_name == "My UM2+"
    assert profiles.load_material("pla", material_o).material.hotend_c == 215
    with pytest.raises(FabError, match=r"--set machine.nozzle_mm .*must be a number from 0.1 to 2.0"):
        profiles.load_printer("ultimaker2_plus", {"machine.nozzle_mm": 7})
    with pytest.raises(FabError, match="no such key"):
        profiles.load_printer("ultimaker2", {"machine.nozzle": 0.4})
    with pytest.raises(FabError, match="SECTION.KEY=VALUE"):
        profiles.parse_overrides(["nozzle=0.4"])


def test_material_hotter_than_the_printer_is_refused():
    p = profiles.load_printer("ultimaker2")
    m = profiles.load_material("abs", {"material.hotend_c": 300, "material.first_layer_hotend_c": 300})
    with pytest.raises(FabError, match="275"):
        profiles.check_material(p, m)


def test_fab_profiles_lists_everything():
    result = run_fab("profiles")
    assert result.returncode == 0, result.stderr
    for name in profiles.printer_names() + profiles.material_names():
        assert f"  {name} " in result.stdout
    assert "120×120×115 mm" in result.stdout and "115200 baud" in result.stdout


def test_fab_profiles_shows_one_with_overrides_as_toml():
    result = run_fab("profiles", "ultimaker2_plus", "--set", "machine.nozzle_mm=0.6")
    assert result.returncode == 0, result.stderr
    data = tomllib.loads(result.stdout)
    assert math.isclose(data["machine"]["nozzle_mm"], 0.6) and data["link"]["baud"] == 250000


def test_fab_profiles_bad_input_is_one_line(tmp_path):
    assert_one_line_error(run_fab("profiles", "ultimaker2", "--set", "machine.nozzle_mm=0.6"), "nozzle_options_mm")
    assert_one_line_error(run_fab("profiles", "nonesuch"), "nonesuch")
    path = _write(tmp_path, _um2_without("baud"))
    assert_one_line_error(run_fab("profiles", path), str(path), "missing key 'link.baud'", "1200 to 4000000")
