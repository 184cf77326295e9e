"""Our client of the bench hub: python-can-remote's ``RemoteBus`` that sends the hub's Origin.

The hub admits a WebSocket upgrade only with ``Origin: cps-controller://bench-hub``
(:mod:`cps_controller.canio.hub_guard` says why). python-can-remote's client sends no Origin
and has no option to add a header: ``RemoteBus.__init__`` builds its ``WebSocket`` itself. So
:class:`HubClientBus` repeats those few lines with the header added and keeps everything else
of ``RemoteBus`` (recv, send, periodic tasks, shutdown) as it is. Wire format, sub-protocols and
server are unchanged, so this client also talks to a stock python-can-remote server.

Set-up only (raises); python-can-remote must be installed (the ``bench`` extra).
"""

from __future__ import annotations

from typing import Any

import can
from can_remote.client import DEFAULT_SSL_CONTEXT, RemoteBus, RemoteClientProtocol
from can_remote.websocket import WebSocket

from cps_controller.canio.hub_guard import HUB_ORIGIN

#: The sub-protocols python-can-remote's client offers, binary first (as ``RemoteBus`` does).
SUBPROTOCOLS = ("can.binary+json.v1", "can.json.v1")


class HubClientBus(RemoteBus):  # type: ignore[misc]  # can_remote ships no type hints
    """A remote CAN bus on a hub at ``channel`` (``ws://127.0.0.1:PORT/``), sending our Origin.

    ``config`` (``receive_own_messages``, ``can_filters``...) is sent to the hub, which opens
    the client's virtual bus with it, exactly as ``can.Bus(interface="remote", ...)`` does.
    Raises what python-can-remote raises on a refused or failed handshake (AssertionError,
    ``RemoteError``, ``OSError``, ``http.client.HTTPException``): callers translate.
    """

    def __init__(self, channel: str, ssl_context: Any = None, **config: Any) -> None:
        url = channel if "://" in channel else "ws://" + channel
        websocket = WebSocket(
            url, list(SUBPROTOCOLS), headers={"Origin": HUB_ORIGIN},
            ssl_context=DEFAULT_SSL_CONTEXT if ssl_context is None else ssl_context,
        )
        try:
            self.remote_protocol = RemoteClientProtocol(config, websocket)
        except BaseException:
            websocket.socket.close()  # RemoteBus leaks the socket here; we do not
            raise
        self.socket = websocket.socket
        self.channel_info = self.remote_protocol.channel_info
        self.channel = channel
        can.BusABC.__init__(self, channel)
