"""``cps-controller hub``: a python-can-remote server hosting one virtual CAN channel.

For cross-process work on machines without SocketCAN. Clients use ``--interface remote
--channel ws://127.0.0.1:PORT/``. Binds 127.0.0.1 unless ``--allow-non-loopback``; stops
cleanly (exit 0) on SIGTERM or SIGINT. Only our clients' WebSocket upgrade of ``/`` is admitted
(canio/hub_guard.py); refused requests are logged as one ``hub_refused`` line (totals by kind,
the last one's reason) per ``REPORT_S`` at most, and in ``hub_stopped``.
"""

from __future__ import annotations

import argparse
import threading
import time
from typing import Any

import structlog

from cps_controller.canio.hub_guard import (
    DEFAULT_HUB_CHANNEL,
    DEFAULT_HUB_HOST,
    DEFAULT_HUB_PORT,
    HUB_ORIGIN,
)
from cps_controller.cli.signals import stop_on_signals

#: How often the main thread looks at the stop flag (s); signals also wake it directly.
POLL_S = 0.2
#: At most one ``hub_refused`` line per this interval (s), and only when something was refused
#: or a client session failed since the last one: a page retrying in a loop cannot flood the log.
REPORT_S = 1.0


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "hub", help="serve a virtual CAN channel to remote clients on 127.0.0.1"
    )
    parser.add_argument("--host", default=DEFAULT_HUB_HOST, help="listen address (loopback)")
    parser.add_argument(
        "--port", type=int, default=DEFAULT_HUB_PORT, help="TCP port (0 picks a free one)"
    )
    parser.add_argument("--channel", default=DEFAULT_HUB_CHANNEL, help="virtual channel name")
    parser.add_argument(
        "--allow-non-loopback", action="store_true",
        help="permit a listen address outside 127.0.0.0/8 (exposes the bus to the network)",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from cps_controller.canio.hub import Hub

    log = structlog.get_logger("cps_controller.hub")
    hub = Hub(args.host, args.port, args.channel, allow_non_loopback=args.allow_non_loopback)
    stop = threading.Event()
    received: list[str] = []

    def on_stop(name: str) -> None:
        received.append(name)
        stop.set()

    with stop_on_signals(on_stop):
        _serve(hub, stop, log)
    log.info("hub_stopped", signal=received[0] if received else None, port=hub.port,
             **hub.tally.snapshot())
    return 0


def _serve(hub: Any, stop: threading.Event, log: Any) -> None:
    """Start the hub and report refused requests until ``stop``; the hub is stopped at the
    end, however it ends."""
    try:
        hub.start()
        log.info("hub_listening", host=hub.host, port=hub.port, channel=hub.channel, url=hub.url,
                 origin=HUB_ORIGIN)
        # Nothing reported yet: a request refused before this line (a client waiting for
        # hub_listening can be that quick) must still be logged.
        reported = (0, 0)
        next_report_s = time.monotonic()
        while not stop.wait(POLL_S):
            now_s = time.monotonic()
            if now_s < next_report_s:
                continue
            snapshot = hub.tally.snapshot()
            if _problems(snapshot) != reported:
                reported = _problems(snapshot)
                next_report_s = now_s + REPORT_S
                log.warning("hub_refused", **snapshot)
    finally:
        hub.stop()


def _problems(snapshot: dict[str, Any]) -> tuple[int, int]:
    """Refusals and failed client sessions so far: a change is worth a log line."""
    return sum(snapshot["refused"].values()), snapshot["client_errors"]
