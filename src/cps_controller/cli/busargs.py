"""Command-line options shared by the commands that open a live bus (``run``, ``plant``)."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from cps_controller.config import CpsConfig


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """--interface / --channel / --set, shared by run and plant."""
    parser.add_argument("--interface", help="python-can interface (overrides bus.interface)")
    parser.add_argument("--channel", help="bus channel (overrides bus.channel), "
                        "e.g. can0, vcan0, ws://127.0.0.1:54701/")
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
        help="override a config value by dotted path (repeatable)",
    )


def with_bus(cfg: CpsConfig, interface: str | None, channel: str | None) -> CpsConfig:
    """The config with the command line's bus choice applied (re-validated)."""
    update: dict[str, Any] = {}
    if interface:
        update["interface"] = interface
    if channel:
        update["channel"] = channel
    if not update:
        return cfg
    bus = type(cfg.bus).model_validate({**cfg.bus.model_dump(), **update})
    return cfg.model_copy(update={"bus": bus})

