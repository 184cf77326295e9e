"""The command line's shape and its logging: help lists every command, logs go to stderr."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import structlog

from cps_controller.cli.logsetup import configure_logging
from cps_controller.cli.main import build_parser, main

COMMANDS = ["config", "dbc", "doctor", "hub", "plant", "replay", "run", "simulate"]


def test_help_lists_every_command(capsys: pytest.CaptureFixture[str]) -> None:
    """`cps-controller --help` exits 0 and names every subcommand."""
    with pytest.raises(SystemExit) as info:
        main(["--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    for command in COMMANDS:
        assert command in out


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_has_help(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    """Each subcommand answers --help with its usage and exit 0."""
    with pytest.raises(SystemExit) as info:
        build_parser().parse_args([command, "--help"])
    assert info.value.code == 0
    assert f"cps-controller {command}" in capsys.readouterr().out


def test_json_lines_when_not_a_terminal(capsys: pytest.CaptureFixture[str]) -> None:
    """With --log-format auto and no terminal, each event is one JSON line on stderr."""
    configure_logging("info", "auto")
    structlog.get_logger("test").info("cycle_stats", overruns=3, lateness_us=1.5)
    line = capsys.readouterr().err.strip().splitlines()[-1]
    record = json.loads(line)
    assert record["event"] == "cycle_stats"
    assert record["overruns"] == 3 and record["level"] == "info"


def test_level_filters_and_stderr_is_followed(capsys: pytest.CaptureFixture[str]) -> None:
    """Below the chosen level nothing is written; a replaced stderr still gets the events."""
    configure_logging("warning", "json")
    log = structlog.get_logger("test")
    log.info("not_shown")
    log.warning("shown", what="x")
    err = capsys.readouterr().err
    assert "not_shown" not in err and "shown" in err
    configure_logging("info", "auto")


CONFIG = Path(__file__).resolve().parents[1] / "config" / "paper_simulation.toml"


@pytest.mark.parametrize(("extra", "shown"), [([], False), (["--log-level", "info"], True)])
def test_run_takes_the_configs_logging_level_unless_the_command_line_gives_one(
        extra: list[str], shown: bool, capsys: pytest.CaptureFixture[str]) -> None:
    """[logging] level = "error" silences run's info lines; --log-level info wins over it."""
    status = main([*extra, "run", "--config", str(CONFIG), "--set", "logging.level=error",
                   "--interface", "virtual", "--channel", f"test-cli-logging-{shown}",
                   "--max-cycles", "5", "--no-rt"])
    assert status == 0
    assert ("controller_ready" in capsys.readouterr().err) is shown
    configure_logging("info", "auto")
