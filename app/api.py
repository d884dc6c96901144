"""The HTTP service beside the viser view (FastAPI), and the access-token gate.

Routes (all JSON errors are `{"detail": "<what is wrong and what to do>"}`):

- `GET /api/state`: the session (app.state.Session.snapshot) with every step's status light.
- `POST /api/upload?name=NAME`: a zipped cell as the request body (not a form), at most
  app.cellio.MAX_UPLOAD_BYTES; unpacked safely into the workspace and opened for every client.
- `GET /api/download/{report.html,report.pdf,calibrated.urdf,result.json,cell.zip}`.
- `GET /chart/per-pose`: step 6's clickable per-pose error chart, a small page (app.charts.PER_POSE_PAGE)
  that the Verify panel shows in an iframe; it loads `GET /static/plotly.min.js` (plotly's own copy).
- `GET /api/per-pose[?since=REVISION]`: that chart's figure, pose ids and selected pose
  (app.charts.PerPoseFeed.payload).
- `POST /api/select-pose` with `{"id": "<row id>"}`: show that row (any split) in the 3-D view of every
  browser, as the pose list does; 404 for an id the cell does not have.
- `POST /api/exclude-pose` with `{"ids": ["<row id>", ...], "weight": 0}`: exclude those calibration or
  verification rows (weight 0) or give them another weight, saved in measurements.csv; `POST /api/undo`
  (JSON, body `{}`) reverts the last such change (409 when there is none). Both answer the excluded ids,
  the non-1 weights, the next undo's label and whether the result is now stale (GET /api/state has the
  same under `exclusions`).
- `GET /api/cells`: the workspace's cells, the one changed last first, each with its state
  (app.cellio.CellEntry.as_dict: dir, title, rows, measured, identified, stale, reported, changed, open,
  problem, state in words).
- `POST /api/open-cell` with `{"dir": "<directory name>"}`: reopen a workspace cell with its saved session
  (step, result, selection), as after a restart. `POST /api/rename-cell` with `{"dir", "title"}` (409 for
  a title another cell has), `POST /api/duplicate-cell` with `{"dir"}` (a copy titled "<title> (copy)"),
  `POST /api/delete-cell` with `{"dir", "confirm": true}` (to the workspace's .trash/; 409 for the open
  cell). 404 for a name that is not a workspace cell.

Who may use it (Jupyter's model; :class:`Guard`, in front of this service and of the view):

- Host: a request's `Host` must name this machine as the server knows it (the address it listens on,
  localhost, 127.0.0.1, [::1]) with one of the workbench's ports; anything else (a DNS-rebinding page)
  gets 403.
- Origin: a state-changing request (any method but GET/HEAD/OPTIONS) and a websocket handshake that
  carry `Origin` must come from the workbench's own pages (the view or this service); 403 otherwise.
- Token: every request carries the access token: `?token=...` (the printed URL has it; the response
  then sets an HttpOnly cookie named after the port, so the page's own requests carry it from then on),
  an `Authorization: Bearer ...` header, or that cookie; 401 otherwise. `robocal serve --no-token`
  drops this on 127.0.0.1 only.
- Content type: POST /api/upload takes application/zip (or application/octet-stream), the other POST
  routes (select-pose, exclude-pose, undo and the workspace routes) application/json; 415 otherwise.

viser has no hook to refuse a websocket, so viser listens on 127.0.0.1 only, on a port of its own that
refuses every request without the gateway's secret (app.server), and :func:`create_gateway` serves
the view: the same guard, then the page and the websocket forwarded to viser byte for byte.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import gzip
import hmac
import ipaddress
import logging
import pkgutil
import socket
import threading
import time
import urllib.parse
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fastapi import FastAPI, HTTPException, Request, WebSocket
from fastapi.responses import HTMLResponse, JSONResponse, Response
from starlette.requests import HTTPConnection
from starlette.types import Message, Receive, Scope, Send

from app import cellio
from app.charts import PER_POSE_PAGE, PerPoseFeed, strict_json
from app.exports import DOWNLOADS, make_download
from app.jobs import JobBusy
from app.status import step_statuses
from app.steps import STEPS
from calib.errors import CalibrationError

if TYPE_CHECKING:
    import uvicorn

    from app.jobs import JobRunner
    from app.state import Session

log = logging.getLogger(__name__)

UPSTREAM_HEADER = "X-Robocal-Gateway"  # the gateway's secret, which viser's own port requires
_SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
UPLOAD_TYPES = ("application/zip", "application/octet-stream")  # POST /api/upload; any other type gets 415


def cookie_name(port: int | None) -> str:
    """The token cookie of the server on `port`: cookies ignore ports, so two workbenches on one machine
    (or the view and its API) would otherwise overwrite each other's."""
    return "robocal_token" if port is None else f"robocal_token_{port}"


def token_of(request_headers: Any, query: Any, cookies: Any, cookie: str) -> str | None:
    """The token a request carries (query, bearer header or cookie), or None."""
    if query.get("token"):
        return str(query["token"])
    auth = request_headers.get("authorization", "")
    if auth.lower().startswith("bearer "):
        return auth[7:].strip()
    return cookies.get(cookie)


def token_ok(given: str | None, token: str | None) -> bool:
    return token is None or (given is not None and hmac.compare_digest(given.encode(), token.encode()))


@dataclass(frozen=True)
class Origins:
    """The names and ports under which the browser reaches the workbench (the view and the API).

    Attributes:
        hosts: host names and IP literals (lower case, IPv6 without brackets) a `Host` or `Origin` may name.
        ports: the view's and the API's ports; a `Host` or `Origin` must name one of them.
        any_ip: the server listens on every address (0.0.0.0, ::): any IP literal is accepted too. A
            DNS-rebinding page reaches the server under a name its attacker controls, never under an IP
            literal, and an IP literal that reaches the server is one of this machine's addresses.
    """

    hosts: frozenset[str]
    ports: tuple[int, ...]
    any_ip: bool = False

    @classmethod
    def serving(cls, host: str, ports: tuple[int, ...]) -> Origins:
        """The origins of a workbench listening on `host` (as given to `robocal serve --host`) and `ports`."""
        names = {"localhost", "127.0.0.1", "::1", host.strip("[]").lower()}
        wildcard = host in ("", "0.0.0.0", "::")
        if wildcard:  # the printed URL names the machine (app.server.Workbench._url)
            names |= {socket.gethostname().lower(), socket.getfqdn().lower()}
        return cls(frozenset(names - {"", "0.0.0.0", "::"}), ports, any_ip=wildcard)

    def _ok(self, hostname: str | None, port: int | None) -> bool:
        if hostname is None or port not in self.ports:
            return False
        if hostname in self.hosts:
            return True
        if not self.any_ip:
            return False
        try:
            ipaddress.ip_address(hostname)
        except ValueError:
            return False
        return True

    def host_ok(self, host: str) -> bool:
        """A `Host` header ("127.0.0.1:8080", "[::1]:8080", "localhost") names this server."""
        try:
            parts = urllib.parse.urlsplit("//" + host)
            return self._ok(parts.hostname, parts.port or 80)
        except ValueError:  # a port that is not a number
            return False

    def origin_ok(self, origin: str) -> bool:
        """An `Origin` header ("http://127.0.0.1:8080") is one of the workbench's own pages ("null" is not)."""
        try:
            parts = urllib.parse.urlsplit(origin)
            return parts.scheme == "http" and self._ok(parts.hostname, parts.port or 80)
        except ValueError:
            return False


class Guard:
    """ASGI middleware: the Host, Origin and token rules of the module docstring, on HTTP and websockets.

    Args:
        app: the application to guard.
        token: the access token, or None (`--no-token`).
        origins: the workbench's names and ports, or None to skip the Host and Origin checks (an app
            served by no browser-facing address, as in unit tests of its routes).
        port: this server's port, which names its token cookie.
    """

    def __init__(self, app: Any, *, token: str | None, origins: Origins | None, port: int | None = None) -> None:
        self.app, self.token, self.origins, self.cookie = app, token, origins, cookie_name(port)

    def refusal(self, conn: HTTPConnection, method: str) -> tuple[int, str] | None:
        """(status, message) for a request the rules refuse, or None."""
        if self.origins is not None:
            host = conn.headers.get("host", "")
            if not self.origins.host_ok(host):
                return 403, (f"this workbench does not answer to the host name {host!r} (a web page may be trying to "
                             "reach it under a name of its own): open the URL that `robocal serve` printed")
            origin = conn.headers.get("origin")
            if origin is not None and method not in _SAFE_METHODS and not self.origins.origin_ok(origin):
                return 403, (f"requests from {origin!r} are refused: only the workbench's own pages may change "
                             "it; open the URL that `robocal serve` printed")
        if not token_ok(token_of(conn.headers, conn.query_params, conn.cookies, self.cookie), self.token):
            return 401, ("an access token is required: open the URL that `robocal serve` printed (it ends in "
                         "?token=...), or send Authorization: Bearer <token>")
        return None

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        kind = scope["type"]
        if kind not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        conn = HTTPConnection(scope)
        # A websocket handshake is a GET, but it opens a channel that changes state: Origin is checked.
        refused = self.refusal(conn, scope["method"] if kind == "http" else "WEBSOCKET")
        if refused is not None:
            status, detail = refused
            log.warning("refused %s %s: %s", kind, scope.get("path"), detail)
            response = JSONResponse({"detail": detail}, status_code=status)
            if kind == "http":
                await response(scope, receive, send)
            elif "websocket.http.response" in scope.get("extensions", {}):
                await WebSocket(scope, receive, send).send_denial_response(response)
            else:
                await WebSocket(scope, receive, send).close(code=1008, reason=detail[:120])
            return
        if kind == "http" and self.token is not None and conn.query_params.get("token"):
            cookie = f"{self.cookie}={self.token}; HttpOnly; SameSite=Strict; Path=/"

            async def send_with_cookie(message: Message) -> None:
                if message["type"] == "http.response.start":
                    message = {**message, "headers": [*message.get("headers", []),
                                                      (b"set-cookie", cookie.encode("latin-1"))]}
                await send(message)

            await self.app(scope, receive, send_with_cookie)
            return
        await self.app(scope, receive, send)


def media_type(request: Request) -> str:
    """The request's content type without its parameters, lower case ("" when absent)."""
    return request.headers.get("content-type", "").split(";")[0].strip().lower()


def create_app(session: Session, jobs: JobRunner, *, token: str | None = None, origins: Origins | None = None,
               port: int | None = None, scene_html: Callable[[], str] | None = None,
               select_pose: Callable[[int], None] | None = None,
               current_pose: Callable[[], int | None] | None = None) -> FastAPI:
    """The FastAPI application of a workbench session.

    Args:
        session: the shared session.
        jobs: its job runner.
        token: the access token every request must carry, or None.
        origins: the workbench's names and ports (the Host and Origin checks), or None to skip them.
        port: the port this app is served on (it names the token cookie).
        scene_html: viser's offline export of the 3-D scene, for the report download.
        select_pose: shows a row (index into the cell) in the 3-D view of every browser; None: the
            select-pose route answers 503. It is called from the service's thread pool, as viser calls
            its GUI callbacks from its own.
        current_pose: the row the 3-D view shows, or None.
    """
    app = FastAPI(title="robocal workbench", docs_url=None, redoc_url=None, openapi_url=None)
    app.add_middleware(Guard, token=token, origins=origins, port=port)
    feed = PerPoseFeed(session)

    @app.get("/api/state")
    def state() -> dict[str, Any]:
        snap = session.snapshot()
        snap["steps"] = {str(k): {"title": STEPS[k - 1], **s.as_dict()} for k, s in step_statuses(session).items()}
        snap["job"]["busy"] = jobs.busy
        snap["exclusions"] = session.exclusions()
        return snap

    async def run_job(name: str, work: Callable[[Any], Any], on_done: Callable[[Any], str], label: str,
                      again: str) -> None:
        """Run a step-1 job (every cell switch is the one job: no running job can finish into the new cell)
        and wait for it; its failure is this caller's alone (no browser keeps it on every step nor as the
        job line)."""
        try:
            ctx = jobs.start(name, work, step=1, on_done=on_done, label=label, report_failure=False)
        except JobBusy:
            raise HTTPException(409, f"a job is running; wait for it to finish, then {again}") from None
        await asyncio.to_thread(jobs.wait)
        outcome = ctx.outcome
        assert outcome is not None, "jobs.wait() returns once the job has ended"
        if outcome.state != "done":
            raise HTTPException(400, outcome.message)

    @app.post("/api/upload")
    async def upload(request: Request) -> dict[str, Any]:
        data, name = await _read_upload(request)
        await run_job("open", lambda ctx: cellio.unpack_cell_zip(data, session.workspace, name),
                      cellio.opener(session), f"uploading {name}", "upload again")
        return {"opened": str(session.cell_dir), "cell": session.cell.name}

    @app.get("/api/download/{name}")
    async def download(name: str) -> Response:
        if name not in DOWNLOADS:
            raise HTTPException(404, f"unknown download {name!r}; choose one of {', '.join(DOWNLOADS)}")
        try:
            d = await asyncio.to_thread(make_download, session, name, scene_html=scene_html)
        except CalibrationError as exc:
            raise HTTPException(409, str(exc)) from None
        return Response(d.content, media_type=d.media_type,
                        headers={"Content-Disposition": f'attachment; filename="{d.filename}"'})

    @app.get("/chart/per-pose")
    def per_pose_page() -> HTMLResponse:
        return HTMLResponse(PER_POSE_PAGE.replace("__PLOTLY_VERSION__", _plotly_version()),
                            headers={"Cache-Control": "no-store"})

    @app.get("/static/plotly.min.js")
    def plotly_js(request: Request) -> Response:
        # The URL carries plotly's version (?v=), so a long cache life is safe across upgrades.
        headers = {"Cache-Control": "private, max-age=31536000, immutable", "Vary": "Accept-Encoding"}
        if "gzip" in request.headers.get("accept-encoding", ""):
            return Response(_plotly_js_gzip(), media_type="text/javascript",
                            headers={**headers, "Content-Encoding": "gzip"})
        return Response(_plotly_js(), media_type="text/javascript", headers=headers)

    @app.get("/api/per-pose")
    def per_pose(since: str | None = None) -> Response:
        row = current_pose() if current_pose is not None else None
        return Response(strict_json(feed.payload(row, since=since)), media_type="application/json",
                        headers={"Cache-Control": "no-store"})

    @app.post("/api/select-pose")
    async def select_pose_route(request: Request) -> dict[str, Any]:
        if media_type(request) != "application/json":
            raise HTTPException(415, 'send JSON {"id": "<row id>"} with Content-Type: application/json')
        try:
            body = await request.json()
        except ValueError:
            body = None
        rid = body.get("id") if isinstance(body, dict) else None
        if not isinstance(rid, str) or not rid:
            raise HTTPException(400, 'send JSON {"id": "<row id>"}, the id of a row of the cell')
        cell = session.cell
        if rid not in cell.ids:
            raise HTTPException(404, f"the cell {cell.name!r} has no row {rid!r}; GET /api/per-pose lists the "
                                     "verification poses")
        if select_pose is None:
            raise HTTPException(503, "this service has no 3-D view to show the pose in")
        row = cell.ids.index(rid)
        await asyncio.to_thread(select_pose, row)
        return {"selected": rid, "row": row}

    # Excluding and reweighting rows, and undo (app.exclusions; Session.set_weights and Session.undo).

    @app.post("/api/exclude-pose")
    async def exclude_pose(request: Request) -> dict[str, Any]:
        usage = 'send JSON {"ids": ["<row id>", ...], "weight": 0} (0 excludes the rows, 1 includes them again)'
        if media_type(request) != "application/json":
            raise HTTPException(415, f"{usage} with Content-Type: application/json")
        try:
            body = await request.json()
        except ValueError:
            body = None
        ids = body.get("ids") if isinstance(body, dict) else None
        weight = body.get("weight", 0) if isinstance(body, dict) else None
        if not isinstance(ids, list) or not ids or not all(isinstance(i, str) and i for i in ids) \
                or isinstance(weight, bool) or not isinstance(weight, int | float):
            raise HTTPException(400, usage)
        cell = session.cell
        unknown = [i for i in ids if i not in cell.row_of]
        if unknown:
            raise HTTPException(404, f"the cell {cell.name!r} has no row {unknown[0]!r}; GET /api/per-pose lists the "
                                     "verification poses")
        try:
            await asyncio.to_thread(session.set_weights, ids, float(weight))
        except CalibrationError as exc:
            raise HTTPException(400, str(exc)) from None
        return {**session.exclusions(), "stale": session.result_stale}

    @app.post("/api/undo")
    async def undo(request: Request) -> dict[str, Any]:
        if media_type(request) != "application/json":
            raise HTTPException(415, "send POST /api/undo with Content-Type: application/json (the body may be {})")
        try:
            undone = await asyncio.to_thread(session.undo)
        except CalibrationError as exc:
            raise HTTPException(409, str(exc)) from None
        return {"undone": undone, **session.exclusions(), "stale": session.result_stale}

    # ------------------------------------------------------------------------------------------
    # The workspace's cells (app.cellio): list, reopen, rename, duplicate, delete.

    @app.get("/api/cells")
    def cells() -> dict[str, Any]:
        entries = cellio.list_cells(session.workspace, open_dir=session.cell_dir)
        return {"workspace": str(session.workspace), "cells": [e.as_dict() for e in entries]}

    @app.post("/api/open-cell")
    async def open_cell(request: Request) -> dict[str, Any]:
        path = _workspace_cell(session, await _json_body(request, ("dir",)))
        await run_job("open", lambda ctx: path, cellio.opener(session, at_step_1=False), f"opening {path.name}",
                      "open the cell again")
        return {"opened": str(session.cell_dir), "cell": session.cell.name, "step": session.step}

    @app.post("/api/rename-cell")
    async def rename_cell(request: Request) -> dict[str, Any]:
        body = await _json_body(request, ("dir", "title"))
        with _workspace_errors():
            title = await asyncio.to_thread(cellio.rename, session, body["dir"], body["title"])
        return {"dir": body["dir"], "title": title}

    @app.post("/api/duplicate-cell")
    async def duplicate_cell(request: Request) -> dict[str, Any]:
        source = _workspace_cell(session, await _json_body(request, ("dir",)))
        made: list[Path] = []

        def done(path: Path) -> str:
            made.append(path)
            session.workspace_changed()
            return f"copied {source.name} to {path.name}"

        await run_job("duplicate", lambda ctx: cellio.duplicate_cell(source, session.workspace), done,
                      f"copying {source.name}", "duplicate the cell again")
        return {"dir": made[0].name, "title": cellio.title_of(made[0])}

    @app.post("/api/delete-cell")
    async def delete_cell(request: Request) -> dict[str, Any]:
        body = await _json_body(request, ("dir",))
        if body.get("confirm") is not True:
            raise HTTPException(400, 'deleting a cell needs confirmation: send {"dir": "<directory>", "confirm": true}')
        if jobs.busy:  # it may be copying or opening this very cell
            raise HTTPException(409, "a job is running; wait for it to finish, then delete the cell")
        with _workspace_errors():
            trash = await asyncio.to_thread(cellio.delete, session, body["dir"])
        return {"deleted": body["dir"], "trash": str(trash)}

    return app


async def _json_body(request: Request, keys: tuple[str, ...]) -> dict[str, Any]:
    """The JSON object a workspace route takes, with text values for `keys` (415 for another content type,
    400 for another body)."""
    shape = "{" + ", ".join(f'"{k}": "..."' for k in keys) + "}"
    if media_type(request) != "application/json":
        raise HTTPException(415, f"send JSON {shape} with Content-Type: application/json")
    try:
        body = await request.json()
    except ValueError:
        body = None
    if not isinstance(body, dict) or not all(isinstance(body.get(k), str) and body[k] for k in keys):
        raise HTTPException(400, f"send JSON {shape}; GET /api/cells lists the cells' directory names (dir)")
    return body


@contextlib.contextmanager
def _workspace_errors() -> Iterator[None]:
    """A refused workspace operation as its HTTP answer: 404 for an unknown cell, 400 for a title that cannot be
    one, 409 otherwise (a title in use, the open cell)."""
    try:
        yield
    except cellio.UnknownCellError as exc:
        raise HTTPException(404, str(exc)) from None
    except cellio.TitleError as exc:
        raise HTTPException(400, str(exc)) from None
    except CalibrationError as exc:
        raise HTTPException(409, str(exc)) from None


def _workspace_cell(session: Session, body: dict[str, Any]) -> Path:
    with _workspace_errors():
        return cellio.workspace_cell(session.workspace, body["dir"])


def _plotly_version() -> str:
    import plotly

    return str(plotly.__version__)


@functools.cache
def _plotly_js() -> bytes:
    """plotly.js as the installed plotly package ships it (what calib.report embeds, offline)."""
    data = pkgutil.get_data("plotly", "package_data/plotly.min.js")
    if data is None:
        raise HTTPException(500, "the installed plotly package has no plotly.min.js; reinstall plotly")
    return data


@functools.cache
def _plotly_js_gzip() -> bytes:
    return gzip.compress(_plotly_js(), compresslevel=6, mtime=0)


async def _read_upload(request: Request) -> tuple[bytes, str]:
    """The uploaded bytes (the raw request body) and a name (?name=), refusing more than the limit."""
    if media_type(request) not in UPLOAD_TYPES:
        raise HTTPException(415, "send the zip itself as the request body, with Content-Type: application/zip "
                                 "(curl --data-binary @cell.zip -H 'Content-Type: application/zip' "
                                 ".../api/upload?name=mycell), not a form")
    limit = cellio.MAX_UPLOAD_BYTES
    declared = request.headers.get("content-length")
    if declared and declared.isdigit() and int(declared) > limit:
        raise HTTPException(413, f"the upload is larger than {limit / 1e6:.0f} MB")
    body = bytearray()
    async for chunk in request.stream():  # the length header may be absent or lie
        body += chunk
        if len(body) > limit:
            raise HTTPException(413, f"the upload is larger than {limit / 1e6:.0f} MB")
    name = request.query_params.get("name") or "upload"
    return bytes(body), name


# ----------------------------------------------------------------------------------------------
# The gateway in front of viser.


def create_gateway(upstream_port: int, upstream_secret: str, *, token: str | None, origins: Origins | None,
                   port: int | None = None) -> FastAPI:
    """Serve viser's page and websocket (viser at 127.0.0.1:`upstream_port`) behind :class:`Guard`.

    Args:
        upstream_port: viser's own port on 127.0.0.1.
        upstream_secret: the value of the UPSTREAM_HEADER that viser's port requires (app.server).
        token, origins, port: as for :func:`create_app`; `port` is the gateway's (the view's) port.
    """
    import urllib.error
    import urllib.request

    import websockets.asyncio.client

    app = FastAPI(docs_url=None, redoc_url=None, openapi_url=None)
    app.add_middleware(Guard, token=token, origins=origins, port=port)
    upstream = f"127.0.0.1:{upstream_port}"
    secret = {UPSTREAM_HEADER: upstream_secret}

    @app.websocket("/{path:path}")
    async def proxy_ws(ws: WebSocket, path: str) -> None:
        protocols = [p.strip() for p in ws.headers.get("sec-websocket-protocol", "").split(",") if p.strip()]
        try:
            remote = await websockets.asyncio.client.connect(
                f"ws://{upstream}/{path}", subprotocols=protocols or None,  # type: ignore[arg-type]
                additional_headers=secret, max_size=None, compression=None)
        except OSError:
            await ws.close(code=1011, reason="the workbench is not reachable")
            return
        await ws.accept(subprotocol=remote.subprotocol)

        async def client_to_remote() -> None:
            while True:
                msg = await ws.receive()
                if msg["type"] == "websocket.disconnect":
                    return
                data = msg.get("bytes")
                await remote.send(data if data is not None else msg.get("text", ""))

        async def remote_to_client() -> None:
            async for data in remote:
                if isinstance(data, bytes):
                    await ws.send_bytes(data)
                else:
                    await ws.send_text(data)

        tasks = [asyncio.create_task(client_to_remote()), asyncio.create_task(remote_to_client())]
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for t in tasks:
                t.cancel()
            await remote.close()
            with contextlib.suppress(Exception):
                await ws.close()

    @app.get("/{path:path}")
    async def proxy_http(request: Request, path: str) -> Response:
        # viser gzips its (one, 0.8 MB) page when asked: ask for what the browser accepts, pass it on as is.
        headers = {**secret, "Accept-Encoding": request.headers.get("accept-encoding", "identity")}

        def fetch() -> tuple[int, bytes, Any]:
            req = urllib.request.Request(f"http://{upstream}/{path}", headers=headers)
            try:
                with urllib.request.urlopen(req, timeout=10) as r:  # noqa: S310 (viser on 127.0.0.1)
                    return r.status, r.read(), r.headers
            except urllib.error.HTTPError as exc:
                return exc.code, exc.read(), exc.headers

        status, body, got = await asyncio.to_thread(fetch)
        encoding = got.get("content-encoding")
        return Response(body, status_code=status, headers={"Content-Encoding": encoding} if encoding else None,
                        media_type=got.get("content-type", "application/octet-stream"))

    return app


# ----------------------------------------------------------------------------------------------
# Serving in a thread.


class BackgroundServer:
    """uvicorn serving an app from a daemon thread; `stop()` ends it."""

    def __init__(self, app: FastAPI, host: str, port: int) -> None:
        import uvicorn

        # No per-message deflate: compressing the scene's mesh messages in Python would slow the gateway's
        # relay of viser's websocket (viser turns compression off for the same reason).
        config = uvicorn.Config(app, host=host, port=port, log_level="warning", lifespan="off", access_log=False,
                                ws="websockets-sansio", ws_per_message_deflate=False)
        self._server: uvicorn.Server = uvicorn.Server(config)
        self._thread = threading.Thread(target=self._server.run, name=f"robocal-http-{port}", daemon=True)
        self.host, self.port = host, port
        self._thread.start()
        deadline = time.monotonic() + 10
        while not self._server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                raise OSError(f"the HTTP service could not listen on {host}:{port}")
            time.sleep(0.01)

    def stop(self) -> None:
        self._server.should_exit = True
        self._thread.join(timeout=5)

