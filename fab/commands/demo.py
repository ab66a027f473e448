"""`fab demo`: the main job on the embedded Motorcycle sample, written to ./fab-out/demo/."""

from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("demo", help="run the whole way on the embedded sample (Middlebury Motorcycle)")
    p.add_argument("-o", "--out", default="fab-out/demo", help="output folder (default: %(default)s)")
    p.set_defaults(func=run)


def run(args) -> int:
    from fab.demo import run_demo
    from fab.progress import TextProgress

    progress = TextProgress()
    try:
        written = run_demo(Path(args.out), progress=progress)
    finally:
        progress.close()
    print(f"demo outputs in {Path(args.out).resolve()}:")
    for path in written:
        print(f"  {path.name}")
    return 0
