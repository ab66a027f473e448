"""`python -m benchmarks NAME`: run one benchmark module (benchmarks/NAME.py, its ``main()``)."""

import importlib
import pkgutil
import sys
from pathlib import Path


def main(argv) -> int:
    names = sorted(m.name for m in pkgutil.iter_modules([str(Path(__file__).parent)]) if not m.name.startswith("_"))
    if not argv or argv[0] not in names:
        print("usage: python -m benchmarks NAME [ARGS]   where NAME is one of: " + ", ".join(names))
        return 2
    return int(importlib.import_module(f"benchmarks.{argv[0]}").main(argv[1:]) or 0)


raise SystemExit(main(sys.argv[1:]))
