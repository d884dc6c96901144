"""The running workbench: viser view, wizard, session, jobs and the HTTP service, started together.

`start_workbench(cell_dir, host=..., port=..., token=...)` loads the cell (raising
:class:`calib.errors.CellError` before any port is bound), restores its saved session, starts viser
and the FastAPI service on the next free port, and returns a :class:`Workbench` with `.view_url`,
`.api_url`, `.token` and `.stop()`.

Binding: 127.0.0.1 by default. On any other address an access token is required (generated when
`--token` is not given, and printed in the URLs); viser then listens on 127.0.0.1 only and a token
gateway (:func:`app.api.create_gateway`) serves the view on the requested address.
"""

from __future__ import annotations

import contextlib
import io
import ipaddress
import logging
import secrets
import socket
from pathlib import Path

from app import cellio
from app.api import BackgroundServer, create_app, create_gateway
from app.jobs import JobRunner
from app.scene import SceneView
from app.state import Session
from app.wizard import Wizard
from app.wizard._base import Context
from calib.cell import Cell, load_cell

log = logging.getLogger(__name__)


def is_loopback(host: str) -> bool:
    """True for addresses of this machine only (127.0.0.0/8, ::1, localhost)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def free_port(host: str, start: int) -> int:
    """The first port from `start` that `host` can bind (0: any free port)."""
    for port in range(start, start + 200) if start else [0]:
        with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
            try:
                s.bind((host, port))
            except OSError:
                continue
            return s.getsockname()[1]
    raise OSError(f"no free port on {host} from {start}")


class Workbench:
    """A running workbench (see the module docstring). Use as a context manager or call `stop()`."""

    def __init__(self, cell_dir: str | Path, *, host: str = "127.0.0.1", port: int = 8080, token: str | None = None,
                 workspace: str | Path | None = None) -> None:
        import viser

        load_cell(cell_dir)  # fail with the cell's own message before creating, copying or binding anything
        workspace = Path(workspace) if workspace is not None else cellio.workspace_dir()
        self.session = session = Session(cellio.working_copy(Path(cell_dir), workspace), workspace=workspace)
        self.host = host
        self.token = token if token else (None if is_loopback(host) else secrets.token_urlsafe(18))
        gated = self.token is not None
        viser_host = "127.0.0.1" if gated else host
        with contextlib.redirect_stdout(io.StringIO()):  # viser's banner; the CLI prints the URLs itself
            self.viser = server = viser.ViserServer(host=viser_host, port=free_port(viser_host, 0) if gated else port,
                                                    verbose=False)
        self._http: list[BackgroundServer] = []
        try:
            server.gui.configure_theme(show_share_button=False, control_width="large")
            server.gui.main_panel.dock_right()
            self.jobs = JobRunner(session)
            self.scene = SceneView(server, session)
            session.subscribe(self.scene.refresh)
            view_port = port if gated else server.get_port()
            if gated:
                assert self.token is not None
                view_port = free_port(host, port)
                self._http.append(BackgroundServer(create_gateway(server.get_port(), self.token), host, view_port))
            self.view_port = view_port
            api_port = free_port(host, view_port + 1)
            self.ctx = Context(session=session, jobs=self.jobs, scene=self.scene, scene_html=server.scene.as_html)
            scene, ctx = self.scene, self.ctx

            def select_pose(row: int) -> None:  # the wizard sets ctx.select_pose once built: look it up now
                ctx.select_pose(row)

            app = create_app(session, self.jobs, token=self.token, scene_html=server.scene.as_html,
                             select_pose=select_pose, current_pose=lambda: scene.current)
            self._http.append(BackgroundServer(app, host, api_port))
            self.api_port = api_port
            self.ctx.api_url = self._url(api_port)
            self.ctx.api_query = self._query
            self.wizard = Wizard(server, self.ctx)
        except BaseException:
            self.stop()
            raise

    @property
    def cell(self) -> Cell:
        return self.session.cell

    @property
    def _query(self) -> str:
        return f"?token={self.token}" if self.token else ""

    def _url(self, port: int) -> str:
        host = self.host
        if host in ("0.0.0.0", "::", ""):
            host = socket.gethostname()
        if ":" in host:
            host = f"[{host}]"
        return f"http://{host}:{port}"

    @property
    def view_url(self) -> str:
        """The page to open (with the token when one is required)."""
        return self._url(self.view_port) + "/" + self._query

    @property
    def api_url(self) -> str:
        """GET /api/state (with the token when one is required)."""
        return self._url(self.api_port) + "/api/state" + self._query

    def stop(self) -> None:
        """Cancel a running job, stop the HTTP services and viser (only what this workbench started)."""
        if hasattr(self, "jobs"):
            self.jobs.cancel()
            self.jobs.wait(5)
        for http in reversed(self._http):
            http.stop()
        self._http.clear()
        self.viser.stop()

    def __enter__(self) -> Workbench:
        return self

    def __exit__(self, *_: object) -> None:
        self.stop()


def start_workbench(cell_dir: str | Path, *, host: str = "127.0.0.1", port: int = 8080, token: str | None = None,
                    workspace: str | Path | None = None) -> Workbench:
    """Load `cell_dir`, restore its session and serve the workbench; raise CellError on bad input."""
    return Workbench(cell_dir, host=host, port=port, token=token, workspace=workspace)
