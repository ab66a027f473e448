"""The installed dependencies are ones the suite has passed on: pyproject.toml's bounds."""

import tomllib
from importlib.metadata import PackageNotFoundError, version

import pytest
from packaging.requirements import Requirement
from packaging.version import Version

from tests.conftest import REPO


def requirements() -> list[Requirement]:
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    lines = project["dependencies"] + [r for extra in project["optional-dependencies"].values() for r in extra]
    return list({Requirement(line).name: Requirement(line) for line in lines}.values())


def outside_tested_range(reqs, version_of) -> list[str]:
    """One message per installed package whose version the bounds do not allow."""
    problems = []
    for req in reqs:
        try:
            installed = version_of(req.name)
        except PackageNotFoundError:
            continue  # an optional extra not installed: nothing to check
        if not req.specifier.contains(Version(installed), prereleases=True):
            problems.append(f"{req.name} {installed} is installed, outside the tested range {req.specifier} "
                            "(pyproject.toml): install a version in the range, or run the suite on this one "
                            "and widen the bound")
    return problems


def test_installed_versions_are_within_the_tested_ranges():
    problems = outside_tested_range(requirements(), version)
    assert not problems, "\n".join(problems)


def test_every_dependency_has_a_floor_and_a_ceiling_and_its_tested_versions_noted():
    text = (REPO / "pyproject.toml").read_text()
    for req in requirements():
        ops = {s.operator for s in req.specifier}
        assert ops == {">=", "<"}, f"{req}: bound it >=tested,<next major"
        assert f"{req.name} " in text.split("dependencies = [")[0], f"{req.name}: say which versions were tested"


def test_the_check_names_the_package_and_range_outside_and_passes_inside():
    reqs = [Requirement("numpy>=1.26,<3"), Requirement("manifold3d>=3.0,<5")]
    versions = {"numpy": "2.4.6", "manifold3d": "4.0.0"}
    assert outside_tested_range(reqs, versions.__getitem__) == []
    for bad in ("5.0.0", "2.4.5"):
        versions["manifold3d"] = bad
        (message,) = outside_tested_range(reqs, versions.__getitem__)
        assert message.startswith(f"manifold3d {bad} is installed") and "<5,>=3.0" in message
    versions["manifold3d"] = "4.0.0"
    versions["numpy"] = "3.0.0rc1"  # a pre-release of the next major is outside too
    assert len(outside_tested_range(reqs, versions.__getitem__)) == 1

    def missing(name):
        raise PackageNotFoundError(name)

    assert outside_tested_range(reqs, missing) == []
