"""The one place a command's numbers are checked: finite, in range, and named by the option typed.

Every numeric option is declared with one of these as its argparse ``type``, so a bad value stops
in argument parsing with one line naming the option (``fab slice: error: argument --top-mm: ...``)
and exit status 2, before any work. Limits that depend on the printer (layer heights, the bed) are
checked where the profile is known, by the same option's name.

>>> p.add_argument("--top-mm", type=numbers.real(0, 100, unit="mm"), default=0.8)
"""

from __future__ import annotations

import argparse
import math


def real(low: float | None = None, high: float | None = None, *, unit: str = "", above: bool = False):
    """A finite float in [low, high] (``above``: strictly more than ``low``)."""
    return _checked(float, low, high, unit, above)


def integer(low: int | None = None, high: int | None = None, *, unit: str = ""):
    """A whole number in [low, high]."""
    return _checked(int, low, high, unit, False)


def pair(low: float, high: float, *, unit: str = "mm", example: str = "5,4"):
    """Two finite floats "A,B", each more than ``low`` and at most ``high``."""
    one = real(low, high, unit=unit, above=True)

    def parse(text: str) -> tuple[float, float]:
        parts = text.split(",")
        if len(parts) != 2:
            raise argparse.ArgumentTypeError(f"{text!r}: give two numbers A,B, e.g. {example}")
        return one(parts[0]), one(parts[1])

    parse.__name__ = "pair"
    return parse


def _checked(kind, low, high, unit: str, above: bool):
    def parse(text: str):
        try:
            value = kind(text.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {'a whole number' if kind is int else 'a number'}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{text!r}: give a finite number{_range(low, high, unit, above)}")
        if (low is not None and (value <= low if above else value < low)) or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"{text.strip()}{' ' + unit if unit else ''}: must be{_range(low, high, unit, above)}")
        return value

    parse.__name__ = kind.__name__  # argparse names the type in its own messages
    parse.limits = (low, high, above)  # for the tests that throw values at every option
    return parse


def _range(low, high, unit: str, above: bool) -> str:
    u = f" {unit}" if unit else ""
    if low is not None and high is not None:
        return f" more than {low:g}{u} and at most {high:g}{u}" if above else f" from {low:g} to {high:g}{u}"
    if low is not None:
        return f" more than {low:g}{u}" if above else f" {low:g}{u} or more"
    if high is not None:
        return f" at most {high:g}{u}"
    return ""
