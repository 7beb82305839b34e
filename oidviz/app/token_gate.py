"""A token-checking reverse proxy in front of the app's servers, for ``--host`` off loopback.

viser 1.1's server and rerun-sdk 0.46's gRPC server and web viewer have no authentication.
When ``oidviz serve`` is asked to listen on an address other than loopback, those servers
stay on 127.0.0.1 (internal ports) and a :class:`TokenGate` listens on the public address
instead, forwarding only requests that carry the access token:

* the app's port forwards HTTP and the viser websocket to the viser server;
* the rerun web viewer's port forwards the viewer's static files to the bundled web viewer
  and, on the same port, the viewer's gRPC-web requests (paths ``/rerun.*``) to the gRPC
  server, so that the browser's data requests are same-origin and carry the token cookie.
  The gRPC server itself is not reachable from other machines (native HTTP/2 gRPC clients
  there are refused: the gate speaks HTTP/1.1 only).

The token is accepted from the query (``?token=…``, which also sets an ``oidviz_token``
cookie for the page's further requests and its websocket), the cookie, or an
``Authorization: Bearer …`` header; compared in constant time (:func:`hmac.compare_digest`).
Anything else gets ``403`` and a one-line text that says what is missing, never the token.
Built on tornado (its HTTP server, ``AsyncHTTPClient`` with streamed bodies, and websocket
client and server), which runs on its own thread and event loop.
"""

from __future__ import annotations

import asyncio
import hmac
import ipaddress
import secrets
import socket
import threading
import urllib.parse
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from tornado.httputil import HTTPServerRequest

__all__ = ["Route", "TokenGate", "is_loopback", "new_token"]

#: the cookie the gate sets from ``?token=`` and reads back
COOKIE = "oidviz_token"
#: hop-by-hop headers (RFC 9110 §7.6.1) plus those the proxy recomputes; not forwarded
_HOP = {
    "connection",
    "keep-alive",
    "proxy-authenticate",
    "proxy-authorization",
    "te",
    "trailer",
    "transfer-encoding",
    "upgrade",
    "host",
}
#: largest websocket message either way (viser's own server allows 50 MB)
_WS_MAX = 64 * 1024 * 1024
_REFUSED = (
    "oidviz: this server needs its access token: open the URL that `oidviz serve` printed "
    "(it ends in ?token=...), or send 'Authorization: Bearer <token>'.\n"
)


def new_token() -> str:
    """A fresh random access token (URL-safe, 144 bits from :mod:`secrets`).

    Returns
    -------
    str
        24 characters of ``[A-Za-z0-9_-]``.
    """
    return secrets.token_urlsafe(18)


def is_loopback(host: str) -> bool:
    """Whether ``host`` binds only the loopback interface (``127.0.0.0/8``, ``::1``, localhost).

    Parameters
    ----------
    host : str
        A bind address as given to ``--host`` (IP literal or host name).

    Returns
    -------
    bool
        True for loopback addresses and ``localhost``; False for ``0.0.0.0``, ``::``, any
        other address, and names that resolve to something else (or do not resolve).
    """
    if host.strip().lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        try:
            infos = socket.getaddrinfo(host, None)
        except OSError:
            return False
        return bool(infos) and all(ipaddress.ip_address(i[4][0]).is_loopback for i in infos)


@dataclass(frozen=True)
class Route:
    """One public port of the gate and where its requests go.

    Parameters
    ----------
    port : int
        Public port, on the gate's host.
    target : str
        ``host:port`` of the internal HTTP/websocket server (e.g. ``127.0.0.1:41234``).
    grpc_target : str or None
        ``host:port`` of an internal gRPC server that receives this port's ``/rerun.*``
        requests (gRPC-web from the rerun web viewer), or None.
    """

    port: int
    target: str
    grpc_target: str | None = None


def _token_from(request) -> tuple[str | None, bool]:
    """(token, came from the query) of a tornado request, from query, cookie or header."""
    q = urllib.parse.parse_qs(urllib.parse.urlsplit(request.uri).query).get("token")
    if q:
        return q[0], True
    auth = request.headers.get("Authorization", "")
    if auth.lower().startswith("bearer "):
        return auth[7:].strip(), False
    c = request.cookies.get(COOKIE)
    return (c.value if c is not None else None), False


class TokenGate:
    """Token-checking HTTP + websocket + gRPC-web proxy on its own thread (module doc).

    Parameters
    ----------
    host : str
        Public bind address (e.g. ``0.0.0.0``).
    token : str
        The access token requests must carry.
    routes : list of Route
        The public ports and their internal targets. Every port is bound in the
        constructor, so a taken port raises here.

    Raises
    ------
    OSError
        A public port cannot be bound (the message names it).
    ValueError
        An empty token.
    """

    def __init__(self, host: str, token: str, routes: list[Route]):
        if not token:
            raise ValueError("token: must not be empty")
        import tornado.netutil

        self.host, self.token, self.routes = host, token, list(routes)
        self.refused = 0  #: requests refused for a missing or wrong token
        self._sockets = []
        try:
            for r in self.routes:
                try:
                    self._sockets.append(tornado.netutil.bind_sockets(r.port, address=host))
                except OSError as exc:
                    raise OSError(f"cannot listen on {host}:{r.port} ({exc.strerror})") from None
        except OSError:
            for group in self._sockets:
                for s in group:
                    s.close()
            raise
        self._loop = asyncio.new_event_loop()
        self._servers: list = []
        self._started = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="oidviz-token-gate", daemon=True)
        self._thread.start()
        self._started.wait(10)
        if self._error is not None:
            raise self._error

    def allowed(self, request: HTTPServerRequest) -> tuple[bool, bool]:
        """Whether a tornado request carries the token, and whether it came in the query.

        Parameters
        ----------
        request : tornado.httputil.HTTPServerRequest
            The incoming request.

        Returns
        -------
        tuple of (bool, bool)
            (token present and equal, it was given as ``?token=``).
        """
        got, from_query = _token_from(request)
        ok = got is not None and hmac.compare_digest(got.encode(), self.token.encode())
        if not ok:
            self.refused += 1
        return ok, ok and from_query

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        try:
            self._loop.run_until_complete(self._start())
        except BaseException as exc:  # reported to the constructor
            self._error = exc
            self._started.set()
            return
        self._started.set()
        self._loop.run_forever()

    async def _start(self) -> None:
        import tornado.httpserver
        import tornado.web
        from tornado.routing import AnyMatches, Rule
        from tornado.simple_httpclient import SimpleAsyncHTTPClient

        client = SimpleAsyncHTTPClient(
            force_instance=True, max_clients=256, max_body_size=2**62, max_buffer_size=2**27
        )
        handlers = _handler_classes()
        for r, socks in zip(self.routes, self._sockets, strict=True):
            kw = {"gate": self, "route": r, "client": client}
            app = tornado.web.Application(
                [
                    Rule(handlers["upgrade"](), handlers["ws"], kw),
                    Rule(AnyMatches(), handlers["http"], kw),
                ],
                websocket_max_message_size=_WS_MAX,
            )
            server = tornado.httpserver.HTTPServer(app, xheaders=False, idle_connection_timeout=600)
            server.add_sockets(socks)
            self._servers.append(server)

    def close(self) -> None:
        """Stop listening and end the gate's thread (open connections are dropped)."""

        def stop():
            for s in self._servers:
                s.stop()
            self._loop.stop()

        if self._thread.is_alive():
            self._loop.call_soon_threadsafe(stop)
            self._thread.join(5)


_CLASSES: dict = {}


def _handler_classes() -> dict:
    """The tornado handler classes (made on first use, so importing this module is cheap)."""
    if _CLASSES:
        return _CLASSES
    import tornado.web
    import tornado.websocket
    from tornado.httpclient import HTTPRequest
    from tornado.routing import Matcher

    class IsUpgrade(Matcher):
        """Matches websocket upgrade requests."""

        def match(self, request):
            if request.headers.get("Upgrade", "").lower() == "websocket":
                return {}
            return None

    class _Base(tornado.web.RequestHandler):
        def initialize(self, gate, route, client):
            self.gate, self.route, self.client = gate, route, client

        def check_xsrf_cookie(self):
            pass

        def _check(self) -> bool:
            ok, from_query = self.gate.allowed(self.request)
            if not ok:
                self.set_status(403)
                self.set_header("Content-Type", "text/plain; charset=utf-8")
                self.finish(_REFUSED)
                return False
            if from_query:
                self.set_cookie(COOKIE, self.gate.token, httponly=True, samesite="Strict")
            return True

    class HttpProxy(_Base):
        SUPPORTED_METHODS = ("GET", "HEAD", "POST", "PUT", "DELETE", "PATCH", "OPTIONS")

        async def _proxy(self, *args):  # noqa: ARG002
            if not self._check():
                return
            path = urllib.parse.urlsplit(self.request.uri).path
            target = self.route.target
            if self.route.grpc_target and path.startswith("/rerun."):
                target = self.route.grpc_target
            headers = {
                k: v
                for k, v in self.request.headers.get_all()
                if k.lower() not in _HOP and k.lower() != "cookie"
            }
            state = {"status": None}

            def on_header(line: str) -> None:
                import tornado.httputil

                if state["status"] is None:
                    start = tornado.httputil.parse_response_start_line(line.strip())
                    state["status"] = start.code
                    self.set_status(start.code, start.reason)
                    self.clear_header("Content-Type")
                    self.clear_header("Server")
                    return
                if line.strip() and ":" in line:
                    k, v = line.split(":", 1)
                    if k.strip().lower() not in _HOP and k.strip().lower() != "content-length":
                        self.add_header(k.strip(), v.strip())

            def on_chunk(chunk: bytes) -> None:
                self.write(chunk)
                self.flush()

            req = HTTPRequest(
                f"http://{target}{self.request.uri}",
                method=self.request.method,
                headers=headers,
                body=self.request.body if self.request.method in ("POST", "PUT", "PATCH") else None,
                allow_nonstandard_methods=True,
                follow_redirects=False,
                decompress_response=False,
                connect_timeout=10,
                request_timeout=0,  # streamed gRPC responses last as long as the viewer
                header_callback=on_header,
                streaming_callback=on_chunk,
            )
            try:
                await self.client.fetch(req, raise_error=False)
            except Exception as exc:  # noqa: BLE001 - the backend is gone: say so, stay up
                if not self._finished and state["status"] is None:
                    self.set_status(502)
                    self.set_header("Content-Type", "text/plain; charset=utf-8")
                    self.write(
                        f"oidviz: the internal server is not answering ({type(exc).__name__})\n"
                    )
            if not self._finished:
                self.finish()

        get = head = post = put = delete = patch = options = _proxy

    class WsProxy(tornado.websocket.WebSocketHandler):
        def initialize(self, gate, route, client):  # noqa: ARG002
            self.gate, self.route = gate, route
            self.up = None
            self._sub: list[str] = []

        async def get(self, *args, **kwargs):
            ok, _ = self.gate.allowed(self.request)
            if not ok:
                self.set_status(403)
                self.finish(_REFUSED)
                return
            await super().get(*args, **kwargs)

        def check_origin(self, origin):  # noqa: ARG002 - the token is the check
            return True

        def select_subprotocol(self, subprotocols):
            self._sub = list(subprotocols)
            return self._sub[0] if self._sub else None

        async def open(self, *args, **kwargs):  # noqa: ARG002
            import tornado.websocket as tws

            url = f"ws://{self.route.target}{self.request.uri}"
            try:
                self.up = await tws.websocket_connect(
                    HTTPRequest(url, connect_timeout=10),
                    subprotocols=self._sub or None,
                    max_message_size=_WS_MAX,
                )
            except Exception:  # noqa: BLE001 - backend gone: close this side too
                self.close(1011, "internal server not answering")
                return
            asyncio.ensure_future(self._pump())

        async def _pump(self):
            while True:
                msg = await self.up.read_message()
                if msg is None:
                    self.close()
                    return
                try:
                    await self.write_message(msg, binary=isinstance(msg, bytes))
                except tornado.websocket.WebSocketClosedError:
                    self.up.close()
                    return

        async def on_message(self, message):
            if self.up is not None:
                await self.up.write_message(message, binary=isinstance(message, bytes))

        def on_close(self):
            if self.up is not None:
                self.up.close()

    _CLASSES.update(http=HttpProxy, ws=WsProxy, upgrade=IsUpgrade)
    return _CLASSES
