"""The bench hub: one virtual CAN channel served to python-can-remote clients, on loopback.

Across processes on one machine without SocketCAN, the hub stands in for vcan: every client
(``interface = "remote"``, ``channel = ws://127.0.0.1:PORT/``) gets its own python-can virtual
bus on the hub's channel, so all clients see each other's frames. :class:`Hub` binds 127.0.0.1
unless told otherwise explicitly (python-can-remote's own default is 0.0.0.0).

Why not python-can-remote's ``RemoteServer`` as it is: no configuration makes it safe. Its
request handler answers every ``GET`` that is not a WebSocket upgrade with a file from its
``web/`` folder joined to the raw request path, so ``GET /../../../etc/hostname`` returned
that file; and it accepts a WebSocket upgrade from any Origin, so a web page open on the bench
PC could open the bus and inject frames. The server class takes no handler or option to change
either. So :class:`HubServer` is our own (small) threading HTTP server whose handler subclasses
python-can-remote's and admits a request only as ``hub_guard.check_request`` says: a WebSocket
upgrade of ``/`` with our Origin; everything else gets 404 (or 403 for the Origin, 400/426 for
a bad handshake) and the library's file serving is never reached. An admitted upgrade goes to
the library's own handshake and protocol code unchanged, so the wire format stays
python-can-remote's. Our client is ``hub_client.HubClientBus``.

``serve_forever`` blocks and must be shut down from another thread, so the hub serves on a
worker thread and :meth:`Hub.stop` shuts it down from the caller's thread. Set-up only.
"""

from __future__ import annotations

import socket
import sys
import threading
from collections import Counter
from dataclasses import dataclass
from http import HTTPStatus
from http.server import HTTPServer
from socketserver import ThreadingMixIn
from typing import Any

from cps_controller.canio.buses import is_loopback_host
from cps_controller.canio.hub_guard import (
    DEFAULT_HUB_CHANNEL,
    DEFAULT_HUB_HOST,
    DEFAULT_HUB_PORT,
    WEBSOCKET_VERSION,
    Refusal,
    check_request,
)
from cps_controller.errors import BusError, BusUnavailableError


@dataclass(frozen=True)
class RefusalRecord:
    """One refused request: the peer address and why."""

    peer: str
    refusal: Refusal


class HubTally:
    """Counts of refused requests (by kind) and failed client sessions, thread-safe.

    Request handlers run on their own threads; the CLI reads :meth:`snapshot` to log them.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._refused: Counter[str] = Counter()
        self._last: RefusalRecord | None = None
        self._admitted = 0
        self._client_errors = 0
        self._last_error = ""

    def refused(self, peer: str, refusal: Refusal) -> None:
        with self._lock:
            self._refused[refusal.kind] += 1
            self._last = RefusalRecord(peer, refusal)

    def admitted(self) -> None:
        with self._lock:
            self._admitted += 1

    def client_error(self, text: str) -> None:
        with self._lock:
            self._client_errors += 1
            self._last_error = text

    def snapshot(self) -> dict[str, Any]:
        """Totals so far: admitted, refused by kind, client_errors, and the last of each."""
        with self._lock:
            last = self._last
            return {
                "admitted": self._admitted,
                "refused": dict(sorted(self._refused.items())),
                "last_refused": None if last is None else {
                    "peer": last.peer, "status": last.refusal.status,
                    "reason": last.refusal.reason,
                },
                "client_errors": self._client_errors,
                "last_client_error": self._last_error or None,
            }


def _handler_class() -> type[Any]:
    """The guarded request handler (built on first use: python-can-remote is optional)."""
    from can_remote.server import ClientRequestHandler

    class GuardedRequestHandler(ClientRequestHandler):  # type: ignore[misc]  # untyped library
        """python-can-remote's handler behind :func:`check_request`; never serves a file."""

        server: HubServer

        def setup(self) -> None:
            # A connection that does not finish its request in time is dropped (its thread
            # would otherwise wait forever); an admitted session clears the time-out again.
            self.timeout = self.server.handshake_timeout_s
            super().setup()

        def do_GET(self) -> None:  # BaseHTTPRequestHandler's naming
            self._answer()

        def __getattr__(self, name: str) -> Any:
            # BaseHTTPRequestHandler dispatches method M to do_M and answers 501 when absent;
            # HEAD, POST, OPTIONS... and unknown methods all get the same 404 instead.
            if name.startswith("do_"):
                return self._answer
            raise AttributeError(name)

        def _answer(self) -> None:
            headers: dict[str, list[str]] = {}
            for name, value in self.headers.items():
                headers.setdefault(name.lower(), []).append(value)
            refusal = check_request(self.command, self.path, headers)
            if refusal is not None:
                self.server.tally.refused(self.address_string(), refusal)
                self._refuse(refusal)
                return
            self.server.tally.admitted()
            # The session blocks in select() between frames, as long as the bus is quiet; a
            # socket time-out would instead break a send to a client that stalled for a while.
            self.connection.settimeout(None)
            self.start_websocket()  # python-can-remote's handshake and protocol, as they are

        def _refuse(self, refusal: Refusal) -> None:
            # Plain text, closed after: nothing a browser would render or keep a connection for.
            status = HTTPStatus(refusal.status)
            body = f"{status.value} {status.phrase}: {refusal.reason}\n".encode()
            self.send_response(status.value)
            if status is HTTPStatus.UPGRADE_REQUIRED:
                self.send_header("Sec-WebSocket-Version", WEBSOCKET_VERSION)  # RFC 6455 4.4
            self.send_header("Content-Type", "text/plain; charset=utf-8")
            self.send_header("X-Content-Type-Options", "nosniff")
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Connection", "close")
            self.end_headers()
            if self.command != "HEAD":
                self.wfile.write(body)
            self.close_connection = True

    return GuardedRequestHandler


class HubServer(ThreadingMixIn, HTTPServer):
    """A threading HTTP server with the attributes python-can-remote's handler expects.

    ``config`` is the bus configuration every client's virtual bus is opened with (it overrides
    what a client asks for), ``clients`` the live sessions (the library's handler keeps it).
    """

    daemon_threads = True  # a client that never closes must not keep the process alive

    def __init__(
        self, host: str, port: int, config: dict[str, Any], tally: HubTally,
        handshake_timeout_s: float = 10.0,
    ) -> None:
        self.config = config
        self.clients: list[Any] = []
        self.tally = tally
        self.handshake_timeout_s = handshake_timeout_s
        self.address_family = socket.AF_INET6 if ":" in host else socket.AF_INET
        super().__init__((host, port), _handler_class())

    def server_bind(self) -> None:
        # HTTPServer.server_bind resolves the host's FQDN, which can wait on DNS; the name is
        # only used in CGI environments, so skip it.
        super(HTTPServer, self).server_bind()
        self.server_name = str(self.server_address[0])
        self.server_port = int(self.server_address[1])

    def handle_error(self, request: Any, client_address: Any) -> None:
        # A client session that failed (bad first message, broken socket) ends that session
        # only; count it instead of printing a traceback to stderr.
        err = sys.exc_info()[1]
        self.tally.client_error(f"{client_address[0]}: {err!r}"[:200])


class Hub:
    """A running hub; start with :meth:`start`, end with :meth:`stop`.

    ``port`` 0 picks a free port (read :attr:`port` after :meth:`start`). ``tally`` counts the
    requests admitted and refused and the client sessions that failed. A connection that has
    not sent a complete request within ``handshake_timeout_s`` (s, > 0) is closed.
    """

    def __init__(
        self,
        host: str = DEFAULT_HUB_HOST,
        port: int = DEFAULT_HUB_PORT,
        channel: str = DEFAULT_HUB_CHANNEL,
        *,
        allow_non_loopback: bool = False,
        handshake_timeout_s: float = 10.0,
    ) -> None:
        if not is_loopback_host(host) and not allow_non_loopback:
            raise BusError(
                f"hub host {host!r} is outside loopback; bind 127.0.0.1 "
                f"(or pass --allow-non-loopback if you really mean to expose the bus)"
            )
        if not 0 <= port <= 65535:
            raise BusError(f"hub port {port} outside 0..65535")
        if not handshake_timeout_s > 0:
            raise BusError(f"hub handshake time-out {handshake_timeout_s} s must be > 0")
        self.handshake_timeout_s = handshake_timeout_s
        self.host = host
        self.requested_port = port
        self.channel = channel
        self.tally = HubTally()
        self._server: HubServer | None = None
        self._thread: threading.Thread | None = None

    @property
    def port(self) -> int:
        """The port listened on (the requested one until started)."""
        return self._server.server_port if self._server is not None else self.requested_port

    @property
    def url(self) -> str:
        """The channel clients pass with ``interface = "remote"``."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}/"

    def start(self) -> None:
        """Bind and serve on a worker thread; BusError if the port cannot be bound."""
        try:
            import can_remote  # noqa: F401 - only to fail early with the extra's name
        except ImportError as err:
            raise BusUnavailableError(
                "the hub needs python-can-remote: install cps-controller[bench]"
            ) from err
        try:
            self._server = HubServer(
                self.host, self.requested_port,
                {"interface": "virtual", "channel": self.channel}, self.tally,
                self.handshake_timeout_s,
            )
        except OSError as err:
            raise BusError(
                f"hub cannot listen on {self.host}:{self.requested_port}: "
                f"{err.strerror or err} (another hub running? try --port)"
            ) from err
        self._thread = threading.Thread(
            target=self._server.serve_forever, kwargs={"poll_interval": 0.1},
            name="cps-hub", daemon=True,
        )
        self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop serving and close the listening socket (idempotent)."""
        server, self._server = self._server, None
        if server is None:
            return
        port = server.server_port
        server.shutdown()
        server.server_close()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None
        self.requested_port = port

    def __enter__(self) -> Hub:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
