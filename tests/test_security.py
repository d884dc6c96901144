"""Safe on the technician's own machine: the Host, Origin, token and content-type rules of app.api.Guard, on
the HTTP API (FastAPI's TestClient) and on the view's gateway and its websocket (real servers), viser's own
port refusing everyone but the gateway, and `robocal serve`'s token options."""

from __future__ import annotations

import base64
import contextlib
import gzip
import io
import os
import socket
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from app.api import UPSTREAM_HEADER, BackgroundServer, Origins, cookie_name, create_app, create_gateway
from app.jobs import JobRunner
from app.server import ServeError, guarded_viser, start_workbench
from app.state import STEPS, Session
from tests.workbench import copy_default_cell, free_port

TOKEN = "s3cret-token"
VIEW, API = 18080, 18081
ORIGINS = Origins.serving("127.0.0.1", (VIEW, API))


@pytest.fixture
def session(tmp_path: Path) -> Session:
    return Session(copy_default_cell(tmp_path), workspace=tmp_path / "ws")


@pytest.fixture
def shown() -> list[int]:
    return []


@pytest.fixture
def api(session: Session, shown: list[int]) -> TestClient:
    """The API as `robocal serve` builds it on 127.0.0.1:API, with a token."""
    app = create_app(session, JobRunner(session), token=TOKEN, origins=ORIGINS, port=API, select_pose=shown.append)
    return TestClient(app, base_url=f"http://127.0.0.1:{API}", headers={"Authorization": f"Bearer {TOKEN}"})


def _verification_id(session: Session) -> str:
    cell = session.cell
    return cell.ids[cell.indices("verification")[0]]


def test_host_and_origin_rules() -> None:
    ok = ["127.0.0.1:18080", "localhost:18081", "LOCALHOST:18080", "[::1]:18080"]
    bad = ["evil.example:18080", "127.0.0.1:9999", "127.0.0.1", "127.0.0.1:x", "", "192.168.1.20:18080",
           "localhost.evil.example:18080"]
    assert all(ORIGINS.host_ok(h) for h in ok), [h for h in ok if not ORIGINS.host_ok(h)]
    assert not any(ORIGINS.host_ok(h) for h in bad), [h for h in bad if ORIGINS.host_ok(h)]
    assert ORIGINS.origin_ok("http://127.0.0.1:18081") and ORIGINS.origin_ok("http://localhost:18080")
    for origin in ("null", "http://evil.example:18080", "https://127.0.0.1:18080", "http://127.0.0.1:18082",
                   "file://", "http://127.0.0.1"):
        assert not ORIGINS.origin_ok(origin), origin
    everywhere = Origins.serving("0.0.0.0", (VIEW, API))
    assert everywhere.host_ok("192.168.1.20:18080") and everywhere.host_ok(f"{socket.gethostname()}:18081")
    assert not everywhere.host_ok("evil.example:18080"), "a name is not an address of this machine"
    named = Origins.serving("192.168.1.20", (VIEW, API))
    assert named.host_ok("192.168.1.20:18080") and not named.host_ok("192.168.1.21:18080")


def test_api_refuses_foreign_host_names(api: TestClient) -> None:
    """DNS rebinding: a page served by evil.example whose name now points at 127.0.0.1."""
    r = api.get("/api/state", headers={"Host": f"evil.example:{API}"})
    assert r.status_code == 403 and "evil.example" in r.json()["detail"]
    assert api.get("/api/state", headers={"Host": f"localhost:{API}"}).status_code == 200
    assert api.get("/api/state", headers={"Host": f"[::1]:{API}"}).status_code == 200


def test_api_token(session: Session) -> None:
    app = create_app(session, JobRunner(session), token=TOKEN, origins=ORIGINS, port=API)
    client = TestClient(app, base_url=f"http://127.0.0.1:{API}")
    r = client.get("/api/state")
    assert r.status_code == 401 and "?token=" in r.json()["detail"]
    assert client.get("/api/state", headers={"Authorization": "Bearer wrong-token"}).status_code == 401
    assert client.get("/api/state?token=wrong-token").status_code == 401
    assert client.get("/api/state", headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 200
    assert not client.cookies, "a bearer token set a cookie"
    r = client.get(f"/api/state?token={TOKEN}")
    assert r.status_code == 200 and client.cookies.get(cookie_name(API)) == TOKEN
    assert "httponly" in r.headers["set-cookie"].lower() and "samesite=strict" in r.headers["set-cookie"].lower()
    assert client.get("/api/state").status_code == 200, "the cookie set by ?token= was not accepted"
    other = TestClient(app, base_url=f"http://127.0.0.1:{API}", cookies={cookie_name(VIEW + 7): TOKEN})
    assert other.get("/api/state").status_code == 401, "another port's cookie was accepted"


def test_state_changes_need_the_workbench_origin(api: TestClient, session: Session, shown: list[int]) -> None:
    rid = _verification_id(session)
    for origin in ("http://evil.example", "null", f"http://localhost:{API + 5}"):
        r = api.post("/api/select-pose", json={"id": rid}, headers={"Origin": origin})
        assert r.status_code == 403 and "refused" in r.json()["detail"], origin
        r = api.post("/api/upload?name=x", content=b"PK", headers={"Origin": origin, "Content-Type": "application/zip"})
        assert r.status_code == 403, origin
    assert shown == [], "a foreign page moved the robot"
    # The chart page (served by the API) and the view's page (the next port down), and scripts (no Origin).
    for headers in ({"Origin": f"http://127.0.0.1:{API}"}, {"Origin": f"http://localhost:{VIEW}"}, {}):
        assert api.post("/api/select-pose", json={"id": rid}, headers=headers).status_code == 200, headers
    assert len(shown) == 3
    assert api.get("/api/state", headers={"Origin": "http://evil.example"}).status_code == 200, \
        "a GET changes nothing (and CORS keeps its answer from a foreign page)"


def test_the_issues_cross_origin_plain_text_post_is_refused(session: Session, shown: list[int]) -> None:
    """The attack of the issue, against a workbench served with --no-token: each rule alone refuses it."""
    rid = _verification_id(session)
    body, plain = f'{{"id": "{rid}"}}', {"Content-Type": "text/plain"}
    app = create_app(session, JobRunner(session), token=None, origins=ORIGINS, port=API, select_pose=shown.append)
    client = TestClient(app, base_url=f"http://127.0.0.1:{API}")
    assert client.post("/api/select-pose", content=body, headers={**plain, "Origin": "http://evil.example"}
                       ).status_code == 403
    assert client.post("/api/select-pose", content=body, headers=plain).status_code == 415
    assert client.post("/api/select-pose", content=body, headers={**plain, "Host": f"evil.example:{API}"}
                       ).status_code == 403
    assert shown == []
    assert client.post("/api/select-pose", content=body, headers={"Content-Type": "application/json"}
                       ).status_code == 200 and len(shown) == 1


def test_state_changing_routes_accept_only_their_content_type(api: TestClient, shown: list[int],
                                                              session: Session) -> None:
    rid = _verification_id(session)
    for kind in ("text/plain", "application/x-www-form-urlencoded", "multipart/form-data; boundary=x", None):
        headers = {"Content-Type": kind} if kind else {}
        r = api.post("/api/select-pose", content=f'{{"id": "{rid}"}}', headers=headers)
        assert r.status_code == 415 and "application/json" in r.json()["detail"], kind
        r = api.post("/api/upload?name=x", content=b"PK\x03\x04", headers=headers)
        assert r.status_code == 415 and "application/zip" in r.json()["detail"], kind
    assert shown == []
    assert api.post("/api/select-pose", json={"id": rid}, headers={"Content-Type": "application/json; charset=utf-8"}
                    ).status_code == 200
    for kind in ("application/zip", "application/octet-stream"):  # accepted: then refused as not a zip
        r = api.post("/api/upload?name=x", content=b"not a zip", headers={"Content-Type": kind})
        assert r.status_code == 400 and "not a zip" in r.json()["detail"], kind


def test_state_gives_each_steps_title(api: TestClient) -> None:
    steps = api.get("/api/state").json()["steps"]
    assert [steps[str(k)]["title"] for k in range(1, len(STEPS) + 1)] == list(STEPS)
    verify = steps[str(STEPS.index("Verify") + 1)]
    assert verify["title"] == "Verify" and {"level", "text", "can_run"} <= set(verify)


# ---------------------------------------------------------------------------------------------------
# The view: viser behind the gateway, real servers and real websockets.


@pytest.fixture(scope="module")
def gateway() -> Iterator[tuple[int, int]]:
    """(gateway port, viser port): viser guarded by a secret, the gateway in front of it with TOKEN."""
    secret = "gateway-secret"
    server = guarded_viser(secret)
    port = free_port()
    origins = Origins.serving("127.0.0.1", (port, port + 1))
    http = BackgroundServer(create_gateway(server.get_port(), secret, token=TOKEN, origins=origins, port=port),
                            "127.0.0.1", port)
    try:
        yield port, server.get_port()
    finally:
        http.stop()
        server.stop()


def _handshake(port: int, path: str = "/", **headers: str) -> tuple[int, str]:
    """A websocket opening handshake by hand (any Host, Origin and Cookie): the status and body."""
    import viser

    fields = {"Host": f"127.0.0.1:{port}", "Upgrade": "websocket", "Connection": "Upgrade",
              "Sec-WebSocket-Key": base64.b64encode(os.urandom(16)).decode(), "Sec-WebSocket-Version": "13",
              "Sec-WebSocket-Protocol": f"viser-v{viser.__version__}",
              **{k.replace("_", "-"): v for k, v in headers.items()}}
    request = f"GET {path} HTTP/1.1\r\n" + "".join(f"{k}: {v}\r\n" for k, v in fields.items()) + "\r\n"
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        s.sendall(request.encode())
        data = b""
        while b"\r\n\r\n" not in data:
            chunk = s.recv(4096)
            if not chunk:
                break
            data += chunk
        head, _, rest = data.partition(b"\r\n\r\n")
        status = int(head.split()[1])
        if status != 101:
            s.settimeout(1)
            with contextlib.suppress(OSError):
                while chunk := s.recv(4096):
                    rest += chunk
    return status, rest.decode(errors="replace")


def _get(url: str, **headers: str) -> tuple[int, bytes, str | None]:
    try:
        with urllib.request.urlopen(urllib.request.Request(url, headers=headers), timeout=10) as r:  # noqa: S310
            return r.status, r.read(), r.headers.get("set-cookie")
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read(), None


def test_gateway_page_needs_the_token_and_our_host(gateway: tuple[int, int]) -> None:
    port, _ = gateway
    status, body, _ = _get(f"http://127.0.0.1:{port}/")
    assert status == 401 and b"token" in body
    status, body, _ = _get(f"http://127.0.0.1:{port}/?token={TOKEN}", Host=f"evil.example:{port}")
    assert status == 403 and b"evil.example" in body
    status, body, cookie = _get(f"http://127.0.0.1:{port}/?token={TOKEN}", **{"Accept-Encoding": "gzip"})
    assert status == 200 and cookie is not None and cookie.startswith(f"{cookie_name(port)}={TOKEN};")
    assert b"<html" in gzip.decompress(body).lower(), "the gateway did not pass viser's gzipped page on"
    status, body, _ = _get(f"http://127.0.0.1:{port}/", Cookie=f"{cookie_name(port)}={TOKEN}")
    assert status == 200 and b"<html" in body.lower(), "the cookie alone did not open the page"


def test_gateway_websocket_handshake(gateway: tuple[int, int]) -> None:
    port, _ = gateway
    view = f"http://127.0.0.1:{port}"
    status, body = _handshake(port, Origin=view)
    assert status == 401 and "token" in body, (status, body)
    status, body = _handshake(port, f"/?token={TOKEN}", Origin="http://evil.example")
    assert status == 403 and "evil.example" in body, (status, body)
    status, body = _handshake(port, f"/?token={TOKEN}", Origin="null")
    assert status == 403, (status, body)
    status, body = _handshake(port, f"/?token={TOKEN}", Origin=view, Host=f"evil.example:{port}")
    assert status == 403, (status, body)
    assert _handshake(port, Origin=view, Cookie=f"{cookie_name(port)}={TOKEN}")[0] == 101
    assert _handshake(port, f"/?token={TOKEN}", Origin=f"http://localhost:{port}")[0] == 101

    import viser
    from websockets.sync.client import connect

    with connect(f"ws://127.0.0.1:{port}/?token={TOKEN}", origin=view,  # type: ignore[arg-type]
                 subprotocols=[f"viser-v{viser.__version__}"], open_timeout=10) as ws:  # type: ignore[list-item]
        assert len(ws.recv(timeout=10)) > 0, "viser sent nothing through the gateway"


def test_viser_refuses_everyone_but_the_gateway(gateway: tuple[int, int]) -> None:
    """A page that finds viser's own port (scanning 127.0.0.1) cannot use it: the page or the websocket."""
    _, upstream = gateway
    assert _handshake(upstream, Origin="http://evil.example")[0] == 403
    assert _handshake(upstream)[0] == 403
    assert _get(f"http://127.0.0.1:{upstream}/")[0] == 403
    assert _get(f"http://127.0.0.1:{upstream}/", **{UPSTREAM_HEADER: "wrong"})[0] == 403
    assert _get(f"http://127.0.0.1:{upstream}/", **{UPSTREAM_HEADER: "gateway-secret"})[0] == 200


# ---------------------------------------------------------------------------------------------------
# `robocal serve`: a token by default; --no-token on this machine only.


def test_no_token_is_refused_beyond_this_machine_and_bad_tokens(tmp_path: Path) -> None:
    cell = copy_default_cell(tmp_path)
    for host in ("0.0.0.0", "192.168.1.20", "::"):
        with pytest.raises(ServeError, match="127.0.0.1 only"):
            start_workbench(cell, host=host, no_token=True, workspace=tmp_path / "ws")
    for token in ("short", "has space in it", "semi;colon=x"):
        with pytest.raises(ServeError, match="at least 8 characters"):
            start_workbench(cell, token=token, workspace=tmp_path / "ws")
    from app.cli import main

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main(["serve", str(cell), "--host", "0.0.0.0", "--no-token"]) == 2
    assert "127.0.0.1 only" in err.getvalue() and "Traceback" not in err.getvalue()


def test_workbench_has_a_token_by_default_and_the_gateway_even_without(tmp_path: Path) -> None:
    cell = copy_default_cell(tmp_path)
    with start_workbench(cell, port=0, workspace=tmp_path / "ws") as wb:
        assert wb.token and wb.view_url.endswith(f"/?token={wb.token}") and wb.api_url.endswith(f"?token={wb.token}")
        assert _get(wb.view_url.partition("?")[0])[0] == 401
        assert _get(wb.api_url.partition("?")[0])[0] == 401
        assert _get(wb.view_url)[0] == 200 and _get(wb.api_url)[0] == 200
        assert _get(f"http://127.0.0.1:{wb.viser.get_port()}/")[0] == 403
    with start_workbench(cell, port=0, no_token=True, workspace=tmp_path / "ws") as wb:
        assert wb.token is None and "token" not in wb.view_url
        assert _get(wb.view_url)[0] == 200
        assert _get(wb.view_url, Host=f"evil.example:{wb.view_port}")[0] == 403
        assert _handshake(wb.view_port, Origin="http://evil.example")[0] == 403
        assert _handshake(wb.view_port, Origin=f"http://127.0.0.1:{wb.view_port}")[0] == 101
