"""The README's two set-up lines are what a person types and what CI runs."""

import re

from tests.conftest import REPO, run_fab


def quick_start_lines():
    text = (REPO / "README.md").read_text()
    section = text.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    block = re.search(r"```\n(.*?)```", section, re.S).group(1)
    return [line for line in block.splitlines() if line.strip()]


def test_quick_start_has_exactly_two_lines_demo_then_tests():
    lines = quick_start_lines()
    assert len(lines) == 2, lines
    assert lines[0].endswith("fab demo")
    assert "pytest" in lines[1] and "[test]" in lines[1]


def test_ci_runs_the_readme_test_line_verbatim():
    test_line = quick_start_lines()[1]
    ci_lines = [line.strip() for line in (REPO / ".ci" / "run").read_text().splitlines()]
    assert test_line in ci_lines


def test_unknown_subcommand_is_one_line_exit_2():
    result = run_fab("no-such-command")
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
