"""The ``cps-controller`` command: the composition root.

Parses the command line, configures logging (the only place that does), and dispatches to the
subcommand modules in :mod:`cps_controller.cli.commands`. Exit status: 0 success, 1 a check failed
(for example ``replay --compare`` found a difference), 2 bad input (config, file, arguments).
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Sequence

from cps_controller import __version__
from cps_controller.cli import commands
from cps_controller.cli.buildinfo import version_text
from cps_controller.cli.logsetup import configure_logging
from cps_controller.errors import CpsError

EXIT_OK = 0
EXIT_BAD_INPUT = 2  # 1 (a check failed) is the commands' own status


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cps-controller",
        description=(
            "Cybernetic Proportional System: independent-metering control of a hydraulic "
            "differential cylinder with four proportional seat-type valves over CAN."
        ),
    )
    parser.add_argument("--version", action="version", version=version_text(__version__))
    parser.add_argument(
        "--log-level", default=None, choices=["debug", "info", "warning", "error"],
        help="default info; run and plant take the config's [logging] level when not given",
    )
    parser.add_argument(
        "--log-format", default=None, choices=["auto", "console", "json"],
        help="auto (default): console on a terminal, JSON lines otherwise; run and plant take "
        "the config's [logging] format when not given",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"{commands.__name__}.{info.name}")
        module.register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status (also used by tests)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    configure_logging(args.log_level or "info", args.log_format or "auto")
    try:
        status: int = args.func(args)
    except CpsError as err:
        print(f"cps-controller {args.command}: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        return 130
    return status


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
