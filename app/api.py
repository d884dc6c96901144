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

Access token: when the workbench listens beyond this machine (or `--token` is given), every request
must carry the token: `?token=...` (the printed URL has it; the response then sets the
`robocal_token` cookie, so links and the page's own requests carry it from then on), an
`Authorization: Bearer ...` header, or that cookie. viser itself has no hook to refuse a websocket,
so in that mode viser listens on 127.0.0.1 only and :func:`create_gateway` serves it on the public
address: the gateway checks the token on the page and on the websocket handshake and forwards both to
viser, byte for byte.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import gzip
import hmac
import logging
import pkgutil
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from fastapi import FastAPI, HTTPException, Request, WebSocket
from fastapi.responses import HTMLResponse, JSONResponse, Response
from starlette.middleware.base import BaseHTTPMiddleware, RequestResponseEndpoint

from app import cellio
from app.charts import PER_POSE_PAGE, PerPoseFeed, strict_json
from app.exports import DOWNLOADS, make_download
from app.jobs import JobBusy
from app.status import step_statuses
from calib.errors import CalibrationError

if TYPE_CHECKING:
    import uvicorn

    from app.jobs import JobRunner
    from app.state import Session

log = logging.getLogger(__name__)

COOKIE = "robocal_token"


def token_of(request_headers: Any, query: Any, cookies: Any) -> str | None:
    """The token a request carries (query, bearer header or cookie), or None."""
    if query.get("token"):
        return str(query["token"])
    auth = request_headers.get("authorization", "")
    if auth.lower().startswith("bearer "):
        return auth[7:].strip()
    return cookies.get(COOKIE)


def token_ok(given: str | None, token: str | None) -> bool:
    return token is None or (given is not None and hmac.compare_digest(given.encode(), token.encode()))


class _TokenMiddleware(BaseHTTPMiddleware):
    """Refuse HTTP requests without the token; remember a token given in the URL in a cookie."""

    def __init__(self, app: Any, token: str | None) -> None:
        super().__init__(app)
        self._token = token

    async def dispatch(self, request: Request, call_next: RequestResponseEndpoint) -> Any:
        if self._token is None:
            return await call_next(request)
        given = token_of(request.headers, request.query_params, request.cookies)
        if not token_ok(given, self._token):
            return JSONResponse({"detail": "an access token is required: open the URL that `robocal serve` printed "
                                           "(it ends in ?token=...), or send Authorization: Bearer <token>"},
                                status_code=401)
        response = await call_next(request)
        if request.query_params.get("token"):
            response.set_cookie(COOKIE, self._token, httponly=True, samesite="strict")
        return response


def create_app(session: Session, jobs: JobRunner, *, token: str | None = None,
               scene_html: Callable[[], str] | None = None, select_pose: Callable[[int], None] | None = None,
               current_pose: Callable[[], int | None] | None = None) -> FastAPI:
    """The FastAPI application of a workbench session.

    Args:
        session: the shared session.
        jobs: its job runner.
        token: the access token every request must carry, or None.
        scene_html: viser's offline export of the 3-D scene, for the report download.
        select_pose: shows a row (index into the cell) in the 3-D view of every browser; None: the
            select-pose route answers 503. It is called from the service's thread pool, as viser calls
            its GUI callbacks from its own.
        current_pose: the row the 3-D view shows, or None.
    """
    app = FastAPI(title="robocal workbench", docs_url=None, redoc_url=None, openapi_url=None)
    app.add_middleware(_TokenMiddleware, token=token)
    feed = PerPoseFeed(session)

    @app.get("/api/state")
    def state() -> dict[str, Any]:
        snap = session.snapshot()
        snap["steps"] = {str(k): s.as_dict() for k, s in step_statuses(session).items()}
        snap["job"]["busy"] = jobs.busy
        return snap

    @app.post("/api/upload")
    async def upload(request: Request) -> dict[str, Any]:
        data, name = await _read_upload(request)
        try:  # as the one job, like every cell switch: no running job can finish into the new cell
            jobs.start("open", lambda ctx: cellio.unpack_cell_zip(data, session.workspace, name), step=1,
                       on_done=cellio.opener(session), label=f"uploading {name}")
        except JobBusy:
            raise HTTPException(409, "a job is running; wait for it to finish, then upload again") from None
        await asyncio.to_thread(jobs.wait)
        job = session.job
        if job.state != "done":
            raise HTTPException(400, job.message)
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

    return app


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
    if request.headers.get("content-type", "").startswith("multipart/"):
        raise HTTPException(415, "send the zip itself as the request body (curl --data-binary @cell.zip "
                                 "-H 'Content-Type: application/zip' .../api/upload?name=mycell), not a form")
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
# The token gate in front of viser.


def create_gateway(upstream_port: int, token: str) -> FastAPI:
    """Serve the viser page and websocket at 127.0.0.1:`upstream_port` to callers holding the token."""
    import urllib.error
    import urllib.request

    import websockets.asyncio.client

    app = FastAPI(docs_url=None, redoc_url=None, openapi_url=None)
    upstream = f"127.0.0.1:{upstream_port}"

    @app.websocket("/{path:path}")
    async def proxy_ws(ws: WebSocket, path: str) -> None:
        if not token_ok(token_of(ws.headers, ws.query_params, ws.cookies), token):
            await ws.close(code=1008, reason="access token required")
            return
        protocols = [p.strip() for p in ws.headers.get("sec-websocket-protocol", "").split(",") if p.strip()]
        try:
            remote = await websockets.asyncio.client.connect(
                f"ws://{upstream}/{path}", subprotocols=protocols or None,  # type: ignore[arg-type]
                max_size=None, compression=None)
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
        if not token_ok(token_of(request.headers, request.query_params, request.cookies), token):
            return JSONResponse({"detail": "an access token is required: open the URL that `robocal serve` printed "
                                           "(it ends in ?token=...)"}, status_code=401)
        def fetch() -> tuple[int, bytes, str]:
            try:  # the upstream is viser on 127.0.0.1, serving its client files (no gzip asked for)
                with urllib.request.urlopen(f"http://{upstream}/{path}", timeout=10) as r:  # noqa: S310
                    return r.status, r.read(), r.headers.get("content-type", "application/octet-stream")
            except urllib.error.HTTPError as exc:
                return exc.code, exc.read(), exc.headers.get("content-type", "text/plain")

        status, body, media_type = await asyncio.to_thread(fetch)
        response = Response(body, status_code=status, media_type=media_type)
        if request.query_params.get("token"):
            response.set_cookie(COOKIE, token, httponly=True, samesite="strict")
        return response

    return app


# ----------------------------------------------------------------------------------------------
# Serving in a thread.


class BackgroundServer:
    """uvicorn serving an app from a daemon thread; `stop()` ends it."""

    def __init__(self, app: FastAPI, host: str, port: int) -> None:
        import uvicorn

        config = uvicorn.Config(app, host=host, port=port, log_level="warning", lifespan="off", access_log=False,
                                ws="websockets-sansio")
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

