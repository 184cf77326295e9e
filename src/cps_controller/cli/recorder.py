"""The bench's bus recorder: every frame on a live bus into a BLF file, in its own process.

``python -m cps_controller.cli.recorder --interface I --channel C --out FILE.blf``

Why not ``python -m can.logger``: the hub admits only our client (canio/hub_guard.py), which
``can.logger`` cannot open, and can.logger leaves a BLF unfinished on SIGTERM. This one opens
the bus like ``run`` and ``plant`` do (:func:`cps_controller.canio.buses.open_bus`), logs
``recorder_ready`` once the bus is open, and on SIGTERM or SIGINT closes the file properly and
logs ``recorder_stopped`` with the frame count. A separate process, so the writing never holds
the controller's GIL (docs/deployment.md, "Recording the bus").
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import structlog

from cps_controller.cli.logsetup import configure_logging
from cps_controller.cli.signals import stop_on_signals
from cps_controller.errors import CpsError

log = structlog.get_logger("cps_controller.recorder")

#: How long one ``recv`` waits (s): the stop flag is looked at this often on a quiet bus.
RECV_TIMEOUT_S = 0.2


def record(interface: str, channel: str, out: Path) -> int:
    """Record until SIGTERM/SIGINT; returns the number of frames written. Raises CpsError."""
    import can

    from cps_controller.canio.buses import open_bus
    from cps_controller.config import BusConfig
    from cps_controller.files import atomic_path

    stop: list[str] = []

    bus = open_bus(BusConfig(interface=interface, channel=channel))
    frames = 0
    with stop_on_signals(stop.append):
        try:
            with atomic_path(out) as temporary, can.BLFWriter(temporary) as writer:
                log.info("recorder_ready", interface=interface, channel=channel, out=str(out))
                while not stop:
                    msg = bus.recv(RECV_TIMEOUT_S)
                    if msg is not None:
                        writer.on_message_received(msg)
                        frames += 1
        finally:
            bus.shutdown()
    log.info("recorder_stopped", frames=frames, out=str(out),
             signal=stop[0] if stop else None)
    return frames


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m cps_controller.cli.recorder",
        description="Record every frame of a live bus into a BLF file until SIGTERM/SIGINT.")
    parser.add_argument("--interface", required=True, help="python-can interface")
    parser.add_argument("--channel", required=True, help="channel, e.g. vcan0 or ws://...")
    parser.add_argument("--out", type=Path, required=True, help="BLF file to write")
    parser.add_argument("--log-format", default="json", choices=["auto", "console", "json"])
    args = parser.parse_args(argv)
    configure_logging("info", args.log_format)
    try:
        record(args.interface, args.channel, args.out)
    except CpsError as err:
        print(f"recorder: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":  # pragma: no cover - run as a process by ``bench``
    sys.exit(main())
