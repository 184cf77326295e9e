"""``cps-controller dbc``: inspect the CAN contract.

``dbc busload [--bitrate N] [--config FILE | --dbc FILE]`` prints the worst-case bus load per
message and in total, and warns above 50 %. ``dbc check [--config FILE | --dbc FILE]`` resolves
the signal roles and prints where each lives. ``dbc suggest DBC`` proposes a ``[can.roles]``
mapping from signal names, units, widths and cycle times (:mod:`cps_controller.canio.suggest`).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import structlog

DEFAULT_BITRATE = 1_000_000


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser("dbc", help="inspect the CAN contract (bus load, roles)")
    actions = parser.add_subparsers(dest="dbc_command", metavar="ACTION", required=True)

    busload = actions.add_parser(
        "busload", help="worst-case bus load of the contract at its periods"
    )
    busload.add_argument(
        "--bitrate", type=int, default=None,
        help=f"bit/s (default: the config's bus.bitrate, else {DEFAULT_BITRATE})",
    )
    _add_source(busload)
    busload.set_defaults(func=run_busload)

    check = actions.add_parser("check", help="resolve the signal roles and print the mapping")
    _add_source(check)
    check.set_defaults(func=run_check)

    suggest = actions.add_parser(
        "suggest", help="propose a [can.roles] mapping for DBC (a commented starting config)")
    suggest.add_argument("dbc", type=Path)
    suggest.set_defaults(func=run_suggest)


def _add_source(parser: argparse.ArgumentParser) -> None:
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--config", type=Path, help="parameter file (its DBC and roles)")
    source.add_argument("--dbc", type=Path, help="DBC file (default: the shipped dbc/cps.dbc)")


def run_busload(args: argparse.Namespace) -> int:
    from cps_controller.canio.busload import WARN_LOAD, contract_bus_load
    from cps_controller.canio.contract import default_dbc_path, load_database
    from cps_controller.config import load_config

    bitrate = args.bitrate
    if args.config is not None:
        cfg = load_config(args.config)
        dbc_path = cfg.dbc_path
        if bitrate is None:
            bitrate = cfg.bus.bitrate
    else:
        dbc_path = args.dbc or default_dbc_path()
    bitrate = bitrate or DEFAULT_BITRATE
    if bitrate <= 0:
        print(f"cps-controller dbc busload: error: --bitrate must be positive, not {bitrate}")
        return 2
    load = contract_bus_load(load_database(dbc_path), bitrate)
    print(f"dbc: {dbc_path}")
    print(load.table())
    log = structlog.get_logger("cps_controller.dbc")
    if load.over_limit:
        log.warning(
            "bus_load_high", dbc=str(dbc_path), bitrate=bitrate,
            load_percent=round(load.total * 100, 2), limit_percent=WARN_LOAD * 100,
        )
    else:
        log.info("bus_load", dbc=str(dbc_path), bitrate=bitrate,
                 load_percent=round(load.total * 100, 2))
    return 0


def run_check(args: argparse.Namespace) -> int:
    from cps_controller.canio.contract import Contract, default_dbc_path
    from cps_controller.canio.ids import describe_key
    from cps_controller.config import load_config

    if args.config is not None:
        contract = Contract.from_config(load_config(args.config))
    else:
        contract = Contract.from_dbc_path(args.dbc or default_dbc_path())
    print(f"dbc: {contract.dbc_path}")
    print(f"{'role':<12} {'group':<9} {'message.signal':<34} {'unit':<6} {'range':<20} e2e")
    for binding in contract.bindings():
        codec = next(c for c in contract.messages_of(binding.group) if c.name == binding.message)
        sig = binding.signal
        target = f"{binding.message}.{sig.name}"
        span = f"[{sig.low:g}, {sig.high:g}]"
        print(f"{binding.role:<12} {binding.group:<9} {target:<34} {sig.unit:<6} {span:<20} "
              f"{codec.e2e_kind}")
    for key, (group, codec) in contract.messages_by_key().items():
        period = "event" if codec.cycle_time_s is None else f"{codec.cycle_time_s * 1e3:g} ms"
        print(f"group {group:<9} {codec.name} id {describe_key(key)} period {period} "
              f"timeout {contract.message_timeout_s(codec.name) * 1e3:g} ms "
              f"e2e {codec.e2e_kind}")
    return 0


def run_suggest(args: argparse.Namespace) -> int:
    from cps_controller.canio.contract import load_database
    from cps_controller.canio.suggest import suggestion_text

    print(suggestion_text(load_database(args.dbc), str(args.dbc)), end="")
    return 0
