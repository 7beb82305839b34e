"""``oidviz serve --host 0.0.0.0``: nothing is served without the token, everything with it.

The server is started as a user would start it off loopback. Without the token every public
endpoint refuses: the app's page and websocket, the rerun web viewer's files, its gRPC-web
data path, and a native HTTP/2 gRPC client; the internal servers are not reachable on a
non-loopback address. With the token (the URLs ``oidviz serve`` prints) the app works in
real Chromium and the rerun viewer, reached through the gate, shows the picked trial.
"""

from __future__ import annotations

import http.client
import re
import socket
import urllib.parse

import pytest

from ..app_rrd import ServeProcess, blueprint_tabs
from .test_browser import open_app, pick_trial
from .test_viewer import ALL_TABS, active_blueprint, open_viewer

pytestmark = [pytest.mark.browser, pytest.mark.slow]

TOKEN = "gate-test-token-0123456789"


def _non_loopback_address() -> str | None:
    """This machine's address on its default route (None when it has no network)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("192.0.2.1", 9))  # no packet is sent for a UDP connect
            ip = s.getsockname()[0]
        except OSError:
            return None
    return None if ip.startswith("127.") else ip


def _status(port: int, path: str = "/", method: str = "GET", headers=None, body=None) -> int:
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=20)
    c.request(method, path, body=body, headers=headers or {})
    r = c.getresponse()
    r.read(1000)
    return r.status


@pytest.fixture(scope="module")
def gated(small_dataset, tmp_path_factory):
    srv = ServeProcess(
        small_dataset,
        tmp_path_factory.mktemp("sessions"),
        timeout=180,
        extra=["--host", "0.0.0.0", "--token", TOKEN],
    )
    yield srv
    srv.stop()


def _port(url: str) -> int:
    return urllib.parse.urlsplit(url).port


def test_warning_and_token_urls_are_printed(gated):
    out = "".join(gated.lines)
    assert "--host 0.0.0.0 is not loopback" in out
    assert f"?token={TOKEN}" in gated.info["app"]
    assert gated.info["rerun"].endswith(f"&token={TOKEN}")
    assert "this machine only" in gated.info["grpc"]


def test_without_the_token_every_endpoint_refuses(gated):
    app, web = _port(gated.info["app"]), _port(gated.info["rerun"].split("?")[0])
    grpc_path = "/rerun.sdk_comms.v1alpha1.MessageProxyService/ReadMessages"
    assert _status(app) == 403
    assert _status(app, "/", headers={"Upgrade": "websocket", "Connection": "Upgrade",
                                      "Sec-WebSocket-Key": "dGhlIHNhbXBsZSBub25jZQ==",
                                      "Sec-WebSocket-Version": "13"}) == 403  # fmt: skip
    assert _status(web) == 403
    assert _status(web, "/?token=nope") == 403
    grpc_web = {"Content-Type": "application/grpc-web+proto", "X-Grpc-Web": "1"}
    assert _status(web, grpc_path, "POST", grpc_web, b"\x00\x00\x00\x00\x00") == 403
    # a native gRPC (HTTP/2) client on the public port: no HTTP/2 answer
    with socket.create_connection(("127.0.0.1", web), timeout=10) as s:
        s.sendall(b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n\x00\x00\x00\x04\x00\x00\x00\x00\x00")
        got = b""
        try:
            while chunk := s.recv(4096):
                got += chunk
        except TimeoutError:
            pass
    assert got == b"" or got.startswith(b"HTTP/1.1 4")
    # the real gRPC server listens on loopback only
    inner = int(re.search(r"127\.0\.0\.1:(\d+)/proxy", gated.info["grpc"]).group(1))
    ip = _non_loopback_address()
    if ip is not None:
        with pytest.raises(OSError):
            socket.create_connection((ip, inner), timeout=3).close()
    # with the token the same requests are answered
    assert _status(app, f"/?token={TOKEN}") == 200
    assert _status(web, "/", headers={"Authorization": f"Bearer {TOKEN}"}) == 200


def test_with_the_token_the_app_and_the_viewer_work(
    gated, browser, small_dataset, tmp_path, artifacts
):
    from oidviz.io import read_summary

    tid = read_summary(small_dataset)[1]["trial_id"]
    # the printed URLs name this machine; the browser reaches the gate on loopback
    name = urllib.parse.urlsplit(gated.info["app"]).hostname
    app_url = gated.info["app"].replace(f"//{name}:", "//127.0.0.1:", 1)
    ctx, page = open_app(browser, app_url)
    try:
        pick_trial(page, tid)
        page.screenshot(path=str(artifacts / "token-gate-app.png"))
        viewer_url = gated.info["rerun"].replace(name, "127.0.0.1")
        viewer = open_viewer(ctx, viewer_url, tmp_path)
        bp = active_blueprint(viewer, tmp_path)
        assert [n for n, _ in blueprint_tabs(bp)] == ALL_TABS
        viewer.screenshot(path=str(artifacts / "token-gate-viewer.png"))
    finally:
        ctx.close()
