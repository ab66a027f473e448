"""`fab depth` (not built yet)."""

from fab.errors import FabError


def register(sub) -> None:
    p = sub.add_parser("depth", help="(not built yet)")
    p.set_defaults(func=run)


def run(args) -> int:
    raise FabError("fab depth", "not built yet")
