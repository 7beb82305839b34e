"""The token gate (``oidviz.app.token_gate``) in front of small real backends.

A threaded ``http.server`` stands in for viser's static files and the rerun web viewer (it
streams its answer in chunks, echoes request bodies and says which backend answered), and a
``websockets`` echo server for viser's websocket. Every assertion is about what a client on
the public port gets: refused without the token (and never shown it), forwarded unchanged
with it.
"""

from __future__ import annotations

import http.client
import http.server
import socket
import threading
import time

import pytest

pytest.importorskip("tornado")
websockets_sync = pytest.importorskip("websockets.sync.client")

from oidviz.app.launch import free_port  # noqa: E402
from oidviz.app.token_gate import COOKIE, Route, TokenGate, is_loopback  # noqa: E402

TOKEN = "s3cret-Token_for-tests"


class _Backend(http.server.BaseHTTPRequestHandler):
    name = "web"

    def log_message(self, *a):
        pass

    def do_GET(self):  # noqa: N802 - http.server's name
        if self.path.startswith("/stream"):
            self.send_response(200)
            self.send_header("Content-Type", "text/plain")
            self.send_header("Transfer-Encoding", "chunked")
            self.end_headers()
            for i in range(3):
                part = f"chunk{i};".encode()
                self.wfile.write(b"%x\r\n%s\r\n" % (len(part), part))
                self.wfile.flush()
                time.sleep(0.05)
            self.wfile.write(b"0\r\n\r\n")
            return
        body = f"{self.name} {self.path}".encode()
        self.send_response(200)
        self.send_header("Content-Type", "text/plain")
        self.send_header("X-Backend", self.name)
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def do_POST(self):  # noqa: N802
        n = int(self.headers.get("Content-Length", 0))
        data = self.rfile.read(n)
        body = f"{self.name} got ".encode() + data
        self.send_response(200)
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)


class _Grpc(_Backend):
    name = "grpc"


def _serve(handler) -> tuple[int, http.server.ThreadingHTTPServer]:
    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    return srv.server_address[1], srv


@pytest.fixture(scope="module")
def gate():
    from websockets.sync.server import serve

    web_port, web = _serve(_Backend)
    grpc_port, grpc = _serve(_Grpc)

    def echo(ws):
        for msg in ws:
            ws.send(msg)

    ws_srv = serve(echo, "127.0.0.1", 0, subprotocols=["viser-v1.1.1"])
    threading.Thread(target=ws_srv.serve_forever, daemon=True).start()
    ws_port = ws_srv.socket.getsockname()[1]
    public = [free_port(), free_port(), free_port()]
    g = TokenGate(
        "127.0.0.1",
        TOKEN,
        [
            Route(public[0], f"127.0.0.1:{web_port}", grpc_target=f"127.0.0.1:{grpc_port}"),
            Route(public[1], f"127.0.0.1:{ws_port}"),
            Route(public[2], f"127.0.0.1:{free_port()}"),  # nothing listens there
        ],
    )
    yield g, public
    g.close()
    web.shutdown()
    grpc.shutdown()
    ws_srv.shutdown()


def _get(port, path, headers=None, method="GET", body=None):
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    c.request(method, path, body=body, headers=headers or {})
    r = c.getresponse()
    return r.status, dict(r.getheaders()), r.read()


def test_no_or_wrong_token_is_refused_without_showing_the_token(gate):
    g, (web, ws, _) = gate
    before = g.refused
    for port in (web, ws):
        for path, hdr in [
            ("/", {}),
            ("/?token=wrong", {}),
            ("/", {"Authorization": "Bearer wrong"}),
            ("/", {"Cookie": f"{COOKIE}=wrong"}),
            (f"/?tok={TOKEN}", {}),
        ]:
            status, _, body = _get(port, path, hdr)
            assert status == 403, (port, path, hdr)
            assert b"access token" in body and TOKEN.encode() not in body
    assert g.refused - before == 10


def test_query_token_sets_a_cookie_that_later_requests_use(gate):
    _, (web, _, _) = gate
    status, headers, body = _get(web, f"/page?token={TOKEN}")
    assert status == 200 and body.startswith(b"web /page?token=")
    cookie = headers["Set-Cookie"]
    assert cookie.startswith(f"{COOKIE}={TOKEN}") and "HttpOnly" in cookie
    assert "SameSite=Strict" in cookie
    status, headers, body = _get(web, "/asset.js", {"Cookie": f"{COOKIE}={TOKEN}"})
    assert (status, body, headers["X-Backend"]) == (200, b"web /asset.js", "web")
    assert "Set-Cookie" not in headers  # only the query sets it
    status, _, body = _get(web, "/x", {"Authorization": f"Bearer {TOKEN}"})
    assert (status, body) == (200, b"web /x")


def test_grpc_paths_go_to_the_grpc_server_bodies_forwarded(gate):
    _, (web, _, _) = gate
    auth = {"Authorization": f"Bearer {TOKEN}", "Content-Type": "application/grpc-web+proto"}
    payload = bytes(range(256)) * 40
    status, _, body = _get(
        web, "/rerun.sdk_comms.v1alpha1.MessageProxyService/ReadMessages", auth, "POST", payload
    )
    assert status == 200 and body == b"grpc got " + payload
    status, _, body = _get(web, "/other", auth, "POST", b"abc")
    assert body == b"web got abc"


def test_streamed_answers_arrive_whole_and_in_order(gate):
    _, (web, _, _) = gate
    status, _, body = _get(web, "/stream", {"Authorization": f"Bearer {TOKEN}"})
    assert status == 200 and body == b"chunk0;chunk1;chunk2;"


def test_websocket_needs_the_token_and_then_echoes(gate):
    from websockets.exceptions import InvalidStatus

    _, (_, ws, _) = gate
    with pytest.raises(InvalidStatus) as exc:
        websockets_sync.connect(f"ws://127.0.0.1:{ws}/", subprotocols=["viser-v1.1.1"])
    assert exc.value.response.status_code == 403
    with websockets_sync.connect(
        f"ws://127.0.0.1:{ws}/",
        subprotocols=["viser-v1.1.1"],
        additional_headers={"Cookie": f"{COOKIE}={TOKEN}"},
    ) as c:
        assert c.subprotocol == "viser-v1.1.1"
        c.send(b"\x00\x01binary")
        assert c.recv(timeout=10) == b"\x00\x01binary"
        c.send("text")
        assert c.recv(timeout=10) == "text"


def test_a_backend_that_is_gone_gives_502_and_the_gate_stays_up(gate):
    _, (web, _, dead) = gate
    status, _, body = _get(dead, "/", {"Authorization": f"Bearer {TOKEN}"})
    assert status == 502 and b"not answering" in body
    assert _get(web, "/", {"Authorization": f"Bearer {TOKEN}"})[0] == 200


def test_http2_clients_get_no_http2_answer(gate):
    # a native gRPC client opens with the HTTP/2 preface; the gate speaks HTTP/1.1 only
    _, (web, _, _) = gate
    with socket.create_connection(("127.0.0.1", web), timeout=10) as s:
        s.sendall(b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00")
        got = b""
        try:
            while chunk := s.recv(4096):
                got += chunk
        except TimeoutError:
            pass
    # an HTTP/2 server answers with a SETTINGS frame (type 0x4 at byte 3); this one refuses
    assert got == b"" or got.startswith(b"HTTP/1.1 4")


def test_a_taken_public_port_is_an_error_naming_it():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(OSError, match=f"127.0.0.1:{port}"):
            TokenGate("127.0.0.1", TOKEN, [Route(port, "127.0.0.1:1")])
    with pytest.raises(ValueError, match="token"):
        TokenGate("127.0.0.1", "", [])


@pytest.mark.parametrize(
    ("host", "loop"),
    [
        ("127.0.0.1", True),
        ("127.0.0.2", True),
        ("::1", True),
        ("[::1]", True),
        ("localhost", True),
        ("0.0.0.0", False),
        ("::", False),
        ("192.0.2.10", False),
        ("no-such-host.invalid", False),
    ],
)
def test_is_loopback(host, loop):
    assert is_loopback(host) is loop
