"""`pip install .` (not only editable) carries the profiles along.

A wheel holds what setuptools' build_py step collects plus the metadata from egg_info; this runs
those two steps of a real build, offline, on a copy of the checkout, and looks at what they made.
(``pip wheel --no-build-isolation`` would need the separate ``wheel`` package on setuptools < 70.1.)
"""

import shutil
import subprocess
import sys

from tests.conftest import REPO

IGNORE = shutil.ignore_patterns(".git", "__pycache__", "fab-out", "build", "*.egg-info", ".pytest_cache", ".hypothesis", "dist")


def test_a_build_carries_the_packages_the_profiles_and_the_fab_command(tmp_path):
    src, lib, meta = tmp_path / "src", tmp_path / "lib", tmp_path / "meta"
    shutil.copytree(REPO, src, ignore=IGNORE)
    meta.mkdir()
    result = subprocess.run(
        [sys.executable, "-c", "from setuptools import setup; setup()", "-q",
         "egg_info", "--egg-base", str(meta), "build_py", "--build-lib", str(lib)],
        cwd=src, capture_output=True, text=True, timeout=300,
    )
    assert result.returncode == 0, result.stderr
    built = {p.relative_to(lib).as_posix() for p in lib.rglob("*") if p.is_file()}
    profiles = {p.relative_to(REPO).as_posix() for p in (REPO / "profiles").rglob("*.toml")}
    assert profiles and profiles <= built, sorted(profiles - built)
    for module in ("fab/cli.py", "fab/relief/pipeline.py", "fab/depth/files.py", "profiles/__init__.py"):
        assert module in built
    entry_points = (meta / "fab.egg-info" / "entry_points.txt").read_text()
    assert "fab = fab.cli:main" in entry_points
