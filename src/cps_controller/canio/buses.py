"""One bus factory for every backend, driven by ``BusConfig``.

- ``virtual``: in-process python-can virtual channel (simulation, tests, lockstep).
- ``socketcan``: ``can0`` on the industrial PC, ``vcan0`` on the bench. Hosts whose kernel has
  no AF_CAN get :class:`BusUnavailableError`. ``can_filters`` become kernel receive filters
  here (and only here: a software filter on the other backends would hide frames from the
  input port's counters). The socket takes CAN FD frames (``fd=True``) unless ``bus_cfg.kwargs``
  says otherwise: a classic socket never sees an FD frame, so it could not be counted.
- ``remote``: python-can-remote client of a ``cps-controller hub``; channel
  ``ws://127.0.0.1:PORT/``, sending the Origin the hub admits (``canio/hub_client.py``).
  Hosts outside loopback are refused unless ``allow_non_loopback`` is set. Its errors are
  not ``can.CanError``: they become BusError.
- any other python-can interface by name, with ``bus_cfg.kwargs``.
- ``udp_multicast`` is refused: it sends to multicast addresses these machines must not use.

Set-up only (raises); not real-time code.
"""

from __future__ import annotations

import errno
import http.client
import ipaddress
from collections.abc import Sequence
from typing import Any
from urllib.parse import urlparse

import can

from cps_controller.canio.hub_guard import DEFAULT_HUB_PORT
from cps_controller.config import BusConfig
from cps_controller.errors import BusError, BusUnavailableError

REFUSED_INTERFACES = frozenset({"udp_multicast"})
LOOPBACK_NAMES = frozenset({"localhost", "localhost.localdomain", "ip6-localhost"})


def is_loopback_host(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and the name localhost."""
    host = host.strip("[]").lower()
    if host in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def remote_url(channel: str) -> tuple[str, str, int]:
    """Normalise a remote channel to ``(url, host, port)``; BusError if it cannot be parsed."""
    url = channel if "://" in channel else f"ws://{channel}"
    try:
        parsed = urlparse(url)
        port = parsed.port or DEFAULT_HUB_PORT
    except ValueError as err:
        raise BusError(f"remote channel {channel!r}: not a ws://HOST:PORT/ URL ({err})") from err
    if parsed.scheme not in ("ws", "wss") or not parsed.hostname:
        raise BusError(f"remote channel {channel!r}: expected ws://127.0.0.1:PORT/")
    return url, parsed.hostname, port


def open_bus(
    bus_cfg: BusConfig,
    *,
    receive_own_messages: bool = False,
    can_filters: Sequence[dict[str, int | bool]] | None = None,
) -> can.BusABC:
    """Open the configured bus; BusError (or BusUnavailableError) saying what to do.

    ``can_filters`` (python-can's ``can_id``/``can_mask`` dicts) are set as kernel filters on
    socketcan, unless ``bus_cfg.kwargs`` names its own; every other backend ignores them.
    """
    interface = bus_cfg.interface.strip().lower()
    if interface in REFUSED_INTERFACES:
        raise BusError(
            f"interface {bus_cfg.interface!r} is refused: it sends to multicast addresses. "
            f"Use 'virtual' in one process, or 'remote' with `cps-controller hub` across processes"
        )
    kwargs: dict[str, Any] = dict(bus_cfg.kwargs)
    if interface == "virtual":
        return _open(interface, bus_cfg.channel, receive_own_messages, kwargs)
    if interface == "socketcan":
        if can_filters is not None:
            kwargs.setdefault("can_filters", [dict(item) for item in can_filters])
        return _open_socketcan(bus_cfg.channel, receive_own_messages, kwargs)
    if interface == "remote":
        return _open_remote(bus_cfg, receive_own_messages, kwargs)
    kwargs.setdefault("bitrate", bus_cfg.bitrate)
    return _open(interface, bus_cfg.channel, receive_own_messages, kwargs)


def _open(
    interface: str, channel: str, receive_own_messages: bool, kwargs: dict[str, Any]
) -> can.BusABC:
    try:
        bus: can.BusABC = can.Bus(
            interface=interface,
            channel=channel,
            receive_own_messages=receive_own_messages,
            **kwargs,
        )
    except can.CanInterfaceNotImplementedError as err:
        raise BusUnavailableError(
            f"CAN interface {interface!r} (channel {channel!r}) is not available here: {err}"
        ) from err
    except (can.CanError, OSError, ValueError, TypeError, ImportError) as err:
        raise BusError(
            f"cannot open CAN interface {interface!r} channel {channel!r}: {err}"
        ) from err
    return bus


def _open_socketcan(
    channel: str, receive_own_messages: bool, kwargs: dict[str, Any]
) -> can.BusABC:
    # CAN_RAW_FD_FRAMES: FD frames reach the port (which counts and rejects them) instead of
    # being dropped by the kernel unseen; classic frames are sent as classic frames either way.
    kwargs.setdefault("fd", True)
    try:
        bus: can.BusABC = can.Bus(
            interface="socketcan",
            channel=channel,
            receive_own_messages=receive_own_messages,
            **kwargs,
        )
    except (OSError, can.CanError) as err:
        code = getattr(err, "errno", None)
        if code in (errno.EAFNOSUPPORT, errno.EPROTONOSUPPORT) or isinstance(
            err, can.CanInterfaceNotImplementedError
        ):
            raise BusUnavailableError(
                f"socketcan {channel!r}: there is no SocketCAN on this host (AF_CAN unsupported: "
                f"{err}). Use interface 'virtual' in one process, or run `cps-controller hub` and "
                f"interface 'remote' with channel ws://127.0.0.1:{DEFAULT_HUB_PORT}/"
            ) from err
        if code in (errno.ENODEV, errno.ENXIO):
            raise BusError(
                f"socketcan {channel!r}: no such interface; create it (vcan: `ip link add dev "
                f"{channel} type vcan && ip link set up {channel}`) or fix bus.channel"
            ) from err
        raise BusError(f"socketcan {channel!r}: cannot open: {err}") from err
    return bus


def _open_remote(
    bus_cfg: BusConfig, receive_own_messages: bool, kwargs: dict[str, Any]
) -> can.BusABC:
    url, host, port = remote_url(bus_cfg.channel)
    hint = f"start `cps-controller hub --port {port}` first"
    if not is_loopback_host(host) and not bus_cfg.allow_non_loopback:
        raise BusError(
            f"remote channel {url}: host {host!r} is outside loopback; the hub belongs on "
            f"127.0.0.1 (set bus.allow_non_loopback = true to permit it)"
        )
    try:
        from can_remote import RemoteError
        from can_remote.websocket import WebsocketClosed

        from cps_controller.canio.hub_client import HubClientBus
    except ImportError as err:
        raise BusUnavailableError(
            "interface 'remote' needs python-can-remote: install cps-controller[bench]"
        ) from err
    try:
        # The hub admits only clients sending its Origin (canio/hub_guard.py); the stock
        # can.Bus(interface="remote") client sends none.
        bus: can.BusABC = HubClientBus(
            url, receive_own_messages=receive_own_messages, **kwargs
        )
    except ConnectionRefusedError as err:
        raise BusError(f"remote {url}: connection refused; {hint}") from err
    except (RemoteError, WebsocketClosed, AssertionError, http.client.HTTPException) as err:
        # python-can-remote asserts on a bad handshake: not a WebSocket hub at that address.
        raise BusError(
            f"remote {url}: the hub did not accept the client ({err!r}); {hint}"
        ) from err
    except (OSError, can.CanError, ValueError) as err:
        raise BusError(f"remote {url}: cannot connect ({err}); {hint}") from err
    return bus
