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

from app.cellio import DEFAULT_CELL
from calib.cli import command
from calib.cli import main as calib_main


def _serve_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("cell", nargs="?", type=Path, default=DEFAULT_CELL,
                   help=f"cell directory (default: the embedded example, {DEFAULT_CELL.name}; a shipped cell is "
                        "opened as a working copy in the workspace, $ROBOCAL_WORKSPACE or ~/.robocal/cells)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to bind (default: 127.0.0.1, this machine only)")
    p.add_argument("--port", type=int, default=8080,
                   help="port of the view (default: 8080, or the next free one); the HTTP API takes the next port")
    token = p.add_mutually_exclusive_group()
    token.add_argument("--token", default=None,
                       help="access token to require (default: a generated one, printed in the URL)")
    token.add_argument("--no-token", action="store_true",
                       help="require no token (127.0.0.1 only): every program and user of this machine can then "
                            "drive the workbench")


@command("serve", "serve the workbench for a cell in the browser (until Ctrl-C)")(_serve_args)
def serve(args: argparse.Namespace) -> int:
    from app.server import start_workbench

    workbench = start_workbench(args.cell, host=args.host, port=args.port, token=args.token, no_token=args.no_token)
    try:
        session = workbench.session
        print(f"robocal workbench for {session.cell.name!r} (cell directory {session.cell_dir})", flush=True)
        if session.restored:
            print(f"  restored the saved session: step {session.step}", flush=True)
        print(f"  open {workbench.view_url}", flush=True)
        print(f"  api  {workbench.api_url}", flush=True)
        if workbench.token:
            print("  the access token is in the URLs above (scripts may send Authorization: Bearer <token>); "
                  "Ctrl-C to stop", flush=True)
        else:
            print("  warning: no access token: every program and user of this machine can drive the workbench; "
                  "Ctrl-C to stop", file=sys.stderr, flush=True)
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
