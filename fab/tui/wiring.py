"""Where each step's functions live, and a readable message while a stage is not in this build."""

from __future__ import annotations

import importlib

from fab.errors import FabError


def need(module: str, name: str, stage: str):
    """``module.name``, or a FabError saying that ``stage`` is missing from this build."""
    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError):
        raise FabError(None, f"the {stage} stage is not in this build of fab yet ({module}.{name} is missing)") from None


def available(module: str, name: str) -> bool:
    try:
        return hasattr(importlib.import_module(module), name)
    except ImportError:
        return False
