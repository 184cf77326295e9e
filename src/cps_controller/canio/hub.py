"""A python-can-remote hub hosting one virtual CAN channel, on loopback.

Across processes on one machine without SocketCAN, the hub stands in for vcan: every client
(``interface = "remote"``, ``channel = ws://127.0.0.1:PORT/``) gets its own python-can virtual
bus on the hub's channel, so all clients see each other's frames. python-can-remote binds
0.0.0.0 by default; :class:`Hub` binds 127.0.0.1 unless told otherwise explicitly.

``RemoteServer.serve_forever`` blocks and must be shut down from another thread, so the hub
serves on a worker thread and :meth:`Hub.stop` shuts it down from the caller's thread.
"""

from __future__ import annotations

import threading
from typing import Any

from cps_controller.canio.buses import DEFAULT_HUB_PORT, is_loopback_host
from cps_controller.errors import BusError, BusUnavailableError

DEFAULT_HUB_HOST = "127.0.0.1"
DEFAULT_HUB_CHANNEL = "cps"


class Hub:
    """A running python-can-remote server; start with :meth:`start`, end with :meth:`stop`.

    ``port`` 0 picks a free port (read :attr:`port` after :meth:`start`).
    """

    def __init__(
        self,
        host: str = DEFAULT_HUB_HOST,
        port: int = DEFAULT_HUB_PORT,
        channel: str = DEFAULT_HUB_CHANNEL,
        *,
        allow_non_loopback: bool = False,
    ) -> None:
        if not is_loopback_host(host) and not allow_non_loopback:
            raise BusError(
                f"hub host {host!r} is outside loopback; bind 127.0.0.1 "
                f"(or pass --allow-non-loopback if you really mean to expose the bus)"
            )
        if not 0 <= port <= 65535:
            raise BusError(f"hub port {port} outside 0..65535")
        self.host = host
        self.requested_port = port
        self.channel = channel
        self._server: Any = None
        self._thread: threading.Thread | None = None

    @property
    def port(self) -> int:
        """The port listened on (the requested one until started)."""
        return int(self._server.server_port) if self._server is not None else self.requested_port

    @property
    def url(self) -> str:
        """The channel clients pass with ``interface = "remote"``."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}/"

    def start(self) -> None:
        """Bind and serve on a worker thread; BusError if the port cannot be bound."""
        try:
            from can_remote import RemoteServer
        except ImportError as err:
            raise BusUnavailableError(
                "the hub needs python-can-remote: install cps-controller[bench]"
            ) from err
        try:
            self._server = RemoteServer(
                self.host, self.requested_port, interface="virtual", channel=self.channel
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
        port = int(server.server_port)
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
