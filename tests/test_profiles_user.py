"""Profiles a user can edit: the user folder, where `inherits` is looked up, `fab profiles --copy`."""

import os
from pathlib import Path

import pytest

import profiles
from fab.errors import FabError
from tests.conftest import assert_one_line_error, run_fab


def _user_printers() -> Path:
    return Path(os.environ["XDG_CONFIG_HOME"]) / "fab" / "profiles" / "printers"


def _edited_copy(folder: Path, name: str, width_mm: float) -> Path:
    """The shipped profile ``name`` written into ``folder`` with another bed width."""
    folder.mkdir(parents=True, exist_ok=True)
    text = (profiles.PRINTERS_DIR / f"{name}.toml").read_text()
    lines = [f"width_mm = {width_mm}" if line.startswith("width_mm =") else line for line in text.splitlines()]
    assert lines != text.splitlines()  # the key is there to edit
    path = folder / f"{name}.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_the_user_folder_follows_xdg_config_home():
    assert profiles.user_dir("printer") == _user_printers()
    assert profiles.user_dir("material") == _user_printers().parent / "materials"


def test_a_user_profile_is_found_by_name_before_the_shipped_one():
    _edited_copy(_user_printers(), "ultimaker2", 180.0)
    assert profiles.load_printer("ultimaker2").machine.width_mm == 180.0
    assert profiles.load_printer("ultimaker2_go").machine.width_mm == 120.0  # others stay shipped


def test_inherits_looks_in_the_user_folder_first():
    # the user's edited ultimaker2 is the parent of the shipped ultimaker2_plus and of a copy of it
    _edited_copy(_user_printers(), "ultimaker2", 180.0)
    (_user_printers() / "ultimaker2_plus.toml").write_text((profiles.PRINTERS_DIR / "ultimaker2_plus.toml").read_text())
    assert profiles.load_printer("ultimaker2_plus").machine.width_mm == 180.0


def test_inherits_looks_beside_the_file_before_the_package(tmp_path):
    _edited_copy(tmp_path, "ultimaker2", 190.0)
    plus = tmp_path / "my_plus.toml"
    plus.write_text((profiles.PRINTERS_DIR / "ultimaker2_plus.toml").read_text())
    assert profiles.load_printer(plus).machine.width_mm == 190.0
    # and the user folder still comes first
    _edited_copy(_user_printers(), "ultimaker2", 170.0)
    assert profiles.load_printer(plus).machine.width_mm == 170.0


def test_a_user_profile_of_a_shipped_name_may_inherit_the_shipped_one():
    _user_printers().mkdir(parents=True)
    (_user_printers() / "ultimaker2.toml").write_text('[printer]\ninherits = "ultimaker2"\n\n[machine]\nwidth_mm = 150.0\n')
    p = profiles.load_printer("ultimaker2")
    assert p.machine.width_mm == 150.0 and p.machine.depth_mm == 223.0


def test_a_profile_inheriting_itself_is_still_a_loop(tmp_path):
    path = tmp_path / "loop.toml"
    path.write_text('[printer]\ninherits = "loop"\n')
    with pytest.raises(FabError, match="loop"):
        profiles.load_printer(path)


def test_fab_profiles_lists_where_each_comes_from_and_copy_starts_one():
    result = run_fab("profiles", "--copy", "ultimaker2")
    assert result.returncode == 0, result.stderr
    copy = _user_printers() / "ultimaker2.toml"
    assert copy.read_bytes() == (profiles.PRINTERS_DIR / "ultimaker2.toml").read_bytes()
    listing = run_fab("profiles")
    assert listing.returncode == 0, listing.stderr
    rows = {line.split()[0]: line for line in listing.stdout.splitlines() if line.startswith("  ")}
    assert f"yours: {copy}" in rows["ultimaker2"]
    assert rows["ultimaker2_go"].rstrip().endswith("shipped") and rows["pla"].rstrip().endswith("shipped")
    assert str(_user_printers()) in listing.stdout
    # a second copy would overwrite the user's edits: refused
    assert_one_line_error(run_fab("profiles", "--copy", "ultimaker2"), "already exists")
    assert_one_line_error(run_fab("profiles", "--copy", "no_such_printer"), "--copy", "no_such_printer")
    material = run_fab("profiles", "--copy", "pla")
    assert material.returncode == 0 and (_user_printers().parent / "materials" / "pla.toml").is_file()
