"""The running workbench: viser view, wizard, session, jobs and the HTTP service, started together.

`start_workbench(cell_dir, host=..., port=..., token=...)` loads the cell (raising
:class:`calib.errors.CellError` before any port is bound), restores its saved session, starts viser
and the FastAPI service on the next free port, and returns a :class:`Workbench` with `.view_url`,
`.api_url`, `.token` and `.stop()`.

Binding: 127.0.0.1 by default. An access token is required on every address (generated when `--token`
is not given, and printed in the URLs); `no_token=True` (`--no-token`) is allowed on this machine's own
addresses only. viser listens on 127.0.0.1, on a port of its own that refuses every request without a
secret only the gateway (:func:`app.api.create_gateway`) knows; the gateway serves the view on the
requested address and port behind the Host, Origin and token checks of :class:`app.api.Guard`.
"""

from __future__ import annotations

import contextlib
import hmac
import io
import ipaddress
import logging
import re
import secrets
import socket
import threading
from http import HTTPStatus
from pathlib import Path
from typing import TYPE_CHECKING, Any

from app import cellio
from app.api import UPSTREAM_HEADER, BackgroundServer, Origins, create_app, create_gateway
from app.jobs import JobRunner
from app.scene import SceneView
from app.state import Session
from app.wizard import Wizard
from app.wizard._base import Context
from calib.cell import Cell, load_cell
from calib.errors import CalibrationError

if TYPE_CHECKING:
    import viser

log = logging.getLogger(__name__)

_TOKEN_CHARS = re.compile(r"[A-Za-z0-9._~-]{8,}")
_VISER_START = threading.Lock()


class ServeError(CalibrationError, ValueError):
    """The workbench cannot be served as asked (an option that is unsafe or malformed)."""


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


def guarded_viser(secret: str) -> viser.ViserServer:
    """viser on 127.0.0.1 (a free port) refusing, at the handshake, every request without `secret`.

    viser offers no hook for this: its websockets server is wrapped while viser starts it, and a viser
    that no longer starts it that way is refused rather than left open.
    """
    import viser
    import websockets.asyncio.server as ws_server

    original = ws_server.serve
    wrapped: list[bool] = []
    expected = secret.encode()

    def serve(*args: Any, **kwargs: Any) -> Any:
        inner = kwargs.get("process_request")

        def process_request(connection: Any, request: Any) -> Any:
            if not hmac.compare_digest(request.headers.get(UPSTREAM_HEADER, "").encode(), expected):
                return connection.respond(HTTPStatus.FORBIDDEN, "open the workbench's printed URL instead\n")
            return inner(connection, request) if inner is not None else None

        wrapped.append(True)
        return original(*args, **{**kwargs, "process_request": process_request})

    with _VISER_START:  # the wrapper is in place only while this viser binds its port
        ws_server.serve = serve  # type: ignore[assignment]
        try:
            with contextlib.redirect_stdout(io.StringIO()):  # viser's banner; the CLI prints the URLs itself
                server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        finally:
            ws_server.serve = original
    if not wrapped:
        server.stop()
        raise ServeError(f"viser {viser.__version__} starts its server in a way robocal cannot guard; install the "
                         "viser version pyproject.toml names")
    return server


class Workbench:
    """A running workbench (see the module docstring). Use as a context manager or call `stop()`."""

    def __init__(self, cell_dir: str | Path, *, host: str = "127.0.0.1", port: int = 8080, token: str | None = None,
                 no_token: bool = False, workspace: str | Path | None = None) -> None:
        if no_token and not is_loopback(host):
            raise ServeError(f"--no-token is allowed on 127.0.0.1 only, not on {host}: there anyone on the network "
                             "could drive the workbench; drop --no-token (the token is in the printed URL)")
        if no_token and token:
            raise ServeError("give either --token or --no-token, not both")
        if token is not None and not _TOKEN_CHARS.fullmatch(token):
            raise ServeError("an access token is at least 8 characters among letters, digits and . _ ~ - (it goes "
                             "into URLs); leave --token out to have one generated")
        load_cell(cell_dir)  # fail with the cell's own message before creating, copying or binding anything
        workspace = Path(workspace) if workspace is not None else cellio.workspace_dir()
        self.session = session = Session(cellio.working_copy(Path(cell_dir), workspace), workspace=workspace)
        self.host = host
        self.token = None if no_token else (token or secrets.token_urlsafe(18))
        if no_token:
            log.info("serving without an access token (127.0.0.1 only)")
        secret = secrets.token_urlsafe(24)
        self.viser = server = guarded_viser(secret)
        self._http: list[BackgroundServer] = []
        try:
            server.gui.configure_theme(show_share_button=False, control_width="large")
            server.gui.main_panel.dock_right()
            self.jobs = JobRunner(session)
            self.scene = SceneView(server, session)
            session.subscribe(self.scene.refresh)
            self.view_port = view_port = free_port(host, port)
            self.api_port = api_port = free_port(host, view_port + 1)
            origins = Origins.serving(host, (view_port, api_port))
            self._http.append(BackgroundServer(create_gateway(server.get_port(), secret, token=self.token,
                                                              origins=origins, port=view_port), host, view_port))
            self.ctx = Context(session=session, jobs=self.jobs, scene=self.scene, scene_html=server.scene.as_html)
            scene, ctx = self.scene, self.ctx

            def select_pose(row: int) -> None:  # the wizard sets ctx.select_pose once built: look it up now
                ctx.select_pose(row)

            app = create_app(session, self.jobs, token=self.token, origins=origins, port=api_port,
                             scene_html=server.scene.as_html, select_pose=select_pose,
                             current_pose=lambda: scene.current)
            self._http.append(BackgroundServer(app, host, api_port))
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
                    no_token: bool = False, workspace: str | Path | None = None) -> Workbench:
    """Load `cell_dir`, restore its session and serve the workbench; raise CellError or ServeError on bad input."""
    return Workbench(cell_dir, host=host, port=port, token=token, no_token=no_token, workspace=workspace)
