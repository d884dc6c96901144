"""The `robocal` console script: calib's sub-commands plus the workbench's `serve`.

`calib` never imports `app`, so the web sub-commands register themselves here, at import time, in the
registry of :mod:`calib.cli`; `main` then hands over to calib's parser and error handling.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from calib.cli import command
from calib.cli import main as calib_main

DEFAULT_CELL = Path(__file__).resolve().parents[1] / "datasets" / "puma560-sim"


def _serve_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("cell", nargs="?", type=Path, default=DEFAULT_CELL,
                   help=f"cell directory (default: the embedded example, {DEFAULT_CELL.name})")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default: 127.0.0.1, this machine only)")
    p.add_argument("--port", type=int, default=8080,
                   help="port to serve on (default: 8080; the next free port if it is busy)")


@command("serve", "serve the workbench for a cell in the browser (until Ctrl-C)")(_serve_args)
def serve(args: argparse.Namespace) -> int:
    from app.viewer import start_viewer

    workbench = start_viewer(args.cell, host=args.host, port=args.port)
    try:
        print(f"robocal workbench for {workbench.cell.name!r}: {workbench.url}  (Ctrl-C to stop)", flush=True)
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        workbench.stop()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return calib_main(argv)


if __name__ == "__main__":
    sys.exit(main())
