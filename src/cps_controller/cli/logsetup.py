"""structlog configuration. Called once, by the CLI only; library code never configures logging.

On a terminal: readable console lines. Otherwise (a service, CI, a pipe): JSON lines, one event
per line, so journald and log shippers get key=value facts.
"""

from __future__ import annotations

import logging
import sys
from typing import Literal

import structlog


class _CurrentStderr:
    """Writes to whatever ``sys.stderr`` is at the moment of writing.

    structlog caches its loggers; a logger bound to the stream that was stderr at start-up
    would keep writing to it after a test harness (or a daemon wrapper) replaced and closed it.
    """

    def write(self, text: str) -> int:
        return sys.stderr.write(text)

    def flush(self) -> None:
        sys.stderr.flush()


LEVELS = {"debug": logging.DEBUG, "info": logging.INFO, "warning": logging.WARNING,
          "error": logging.ERROR}


def configure_logging(
    level: str = "info", fmt: Literal["auto", "console", "json"] = "auto"
) -> None:
    """Configure structlog for the process: level name, and console/json/auto rendering."""
    use_console = sys.stderr.isatty() if fmt == "auto" else fmt == "console"
    renderer: structlog.typing.Processor = (
        structlog.dev.ConsoleRenderer(colors=sys.stderr.isatty())
        if use_console
        else structlog.processors.JSONRenderer()
    )
    structlog.configure(
        processors=[
            structlog.contextvars.merge_contextvars,
            structlog.processors.add_log_level,
            structlog.processors.TimeStamper(fmt="iso", utc=True),
            renderer,
        ],
        wrapper_class=structlog.make_filtering_bound_logger(LEVELS.get(level, logging.INFO)),
        logger_factory=structlog.PrintLoggerFactory(file=_CurrentStderr()),  # type: ignore[arg-type]
        # Not cached: run and plant reconfigure from the config's [logging] after parsing, and
        # nothing logs per cycle, so the lookup per event costs nothing that matters.
        cache_logger_on_first_use=False,
    )


def configure_from_config(level: str, fmt: Literal["auto", "console", "json"],
                          cli_level: str | None, cli_format: str | None) -> None:
    """Logging as a parameter file's ``[logging]`` says, where the command line said nothing
    (``--log-level``/``--log-format`` win). Call before the command logs anything: structlog
    caches a logger's configuration at its first use."""
    if cli_level is not None and cli_format is not None:
        return
    configure_logging(cli_level or level, _FORMATS.get(cli_format or "", fmt))


_FORMATS: dict[str, Literal["auto", "console", "json"]] = {
    "auto": "auto", "console": "console", "json": "json"}
