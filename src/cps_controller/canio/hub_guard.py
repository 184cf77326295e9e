"""Which HTTP requests the bench hub admits: a WebSocket upgrade on the bus path, from our clients.

The hub (:mod:`cps_controller.canio.hub`) is a CAN bus reachable over loopback TCP. A web page
open in a browser on the bench PC can reach loopback too, so the hub must tell a page's request
from one of our own clients. This module is the rule, as a pure function of the request line and
headers; the hub applies it before the WebSocket handshake and sends the refusal it returns.

The rule, in the order it is checked:

1. Only ``GET`` of exactly :data:`BUS_PATH` (``/``, what ``ws://127.0.0.1:PORT/`` asks for)
   carrying ``Upgrade: websocket`` is a bus request. Every other request (another method, another
   path or query, ``../``, a plain ``GET /``) gets **404**: the hub serves no files.
2. The request must carry exactly one ``Origin`` header equal to :data:`HUB_ORIGIN`; a foreign,
   empty, ``null``, repeated or missing ``Origin`` gets **403** (RFC 6455 section 4.2.2).
3. A well-formed handshake: ``Connection`` names ``upgrade`` (else 400), ``Sec-WebSocket-Version``
   is 13 (else 426), ``Sec-WebSocket-Key`` is 16 bytes in base64 (else 400).

Why a fixed Origin that our clients send, rather than admitting a missing one:
a browser sets ``Origin`` on every WebSocket upgrade itself, to the page's own origin
(``http://host:port``, ``https://...``, or ``null`` for a file or sandboxed page), and a page
cannot change or remove it (it is a forbidden header name). Non-browser clients usually send
none, python-can-remote's included. Admitting a missing Origin would admit any non-browser tool
by accident; admitting only a value no web page can carry (the scheme ``cps-controller`` is not
one a browser loads pages from) keeps every page out, whatever its host, port or a DNS
rebinding, and lets our own client (:mod:`cps_controller.canio.hub_client`) in by sending it.
Comparing ``Origin`` with ``Host`` instead would not do: after DNS rebinding both name the
attacker's host. The value is public (it is in this file), so it is not a secret: it keeps
browsers out, not local programs. A program already running on the bench PC can reach the bus
by other means anyway; a shared secret would only add one more thing to hand to every client.
"""

from __future__ import annotations

import base64
import binascii
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Final

#: The bench hub's address defaults (here, in this import-light module, so that the command
#: line's options can show them without loading the CAN stack).
DEFAULT_HUB_HOST: Final = "127.0.0.1"
DEFAULT_HUB_PORT: Final = 54701
DEFAULT_HUB_CHANNEL: Final = "cps"

#: The one request path the hub answers (with a WebSocket upgrade); the channel is
#: ``ws://127.0.0.1:PORT/``, which python-can-remote's client requests as ``GET /``.
BUS_PATH: Final = "/"
#: The Origin our clients send and the only one the hub admits. No browser sends it: browsers
#: send the page's origin, whose scheme is http, https (or an extension's), or ``null``.
HUB_ORIGIN: Final = "cps-controller://bench-hub"
#: The WebSocket protocol version the hub speaks (RFC 6455).
WEBSOCKET_VERSION: Final = "13"
#: A ``Sec-WebSocket-Key`` is a base64-encoded 16-byte nonce (RFC 6455 section 4.1).
WEBSOCKET_KEY_BYTES: Final = 16


@dataclass(frozen=True)
class Refusal:
    """Why a request is not admitted: the HTTP status to answer and a one-line reason.

    ``status`` is 404 (not the bus), 403 (Origin), 400 (bad handshake) or 426 (version);
    ``kind`` is a short snake_case name for counting refusals by reason.
    """

    status: int
    kind: str
    reason: str


def _one(headers: Mapping[str, Sequence[str]], name: str) -> str | None:
    values = headers.get(name.lower(), ())
    return values[0].strip() if len(values) == 1 else None


def _tokens(headers: Mapping[str, Sequence[str]], name: str) -> set[str]:
    return {
        token.strip().lower()
        for value in headers.get(name.lower(), ())
        for token in value.split(",")
    }


def check_request(
    method: str, target: str, headers: Mapping[str, Sequence[str]]
) -> Refusal | None:
    """None if the request is a bus client's WebSocket upgrade, else the refusal to send.

    ``method`` and ``target`` are the request line's first two words, as received;
    ``headers`` maps lower-case header names to every value received under that name
    (a repeated header has several). Pure: no I/O, never raises.
    """
    if method != "GET" or target != BUS_PATH:
        return Refusal(404, "not_the_bus", f"{method} {target[:80]!r}: the hub serves no files")
    if _tokens(headers, "upgrade") != {"websocket"}:
        return Refusal(404, "not_the_bus", "GET / without Upgrade: websocket")
    origins = headers.get("origin", ())
    if not origins:
        return Refusal(403, "origin_missing", f"no Origin header (our clients send {HUB_ORIGIN})")
    if len(origins) != 1:
        return Refusal(403, "origin_foreign", f"{len(origins)} Origin headers")
    if origins[0].strip() != HUB_ORIGIN:
        return Refusal(403, "origin_foreign", f"foreign Origin {origins[0][:80]!r}")
    if "upgrade" not in _tokens(headers, "connection"):
        return Refusal(400, "bad_handshake", "Connection header does not name upgrade")
    if _one(headers, "sec-websocket-version") != WEBSOCKET_VERSION:
        return Refusal(426, "bad_handshake", f"Sec-WebSocket-Version is not {WEBSOCKET_VERSION}")
    key = _one(headers, "sec-websocket-key")
    try:
        nonce = base64.b64decode(key or "", validate=True)
    except (binascii.Error, ValueError):
        nonce = b""
    if len(nonce) != WEBSOCKET_KEY_BYTES:
        return Refusal(400, "bad_handshake", "Sec-WebSocket-Key is not 16 bytes in base64")
    return None
