"""Start-up cost: the light commands import none of the heavy libraries nor the plant.

``cps-controller --help``, ``--version`` and ``config check`` are what a new user runs first;
each is run in a fresh interpreter (the way the console script runs it) and the modules it left
in ``sys.modules`` are checked. Every command module is imported to build the parser, so this
also holds each command to importing its engine inside the command (issue 18).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config" / "paper_simulation.toml"

HEAVY = ("numpy", "matplotlib", "cantools", "can")
"""Top-level packages none of the light commands may import."""

PROBE = """
import json, sys
from cps_controller.cli.main import main
try:
    status = main(sys.argv[1:])
except SystemExit as exit_:
    status = exit_.code
sys.stdout.flush()
print("\\n" + json.dumps({"status": status, "modules": sorted(sys.modules)}))
"""


def modules_after(*argv: str) -> tuple[object, list[str]]:
    """Run the CLI with ``argv`` in a fresh interpreter; its exit status and ``sys.modules``."""
    done = subprocess.run([sys.executable, "-c", PROBE, *argv], capture_output=True, text=True,
                          timeout=120, check=False, cwd=REPO)
    last = done.stdout.strip().splitlines()[-1]
    report = json.loads(last)
    return report["status"], report["modules"]


def heavy_in(modules: list[str]) -> list[str]:
    """The modules of the forbidden packages, and any module of the plant."""
    return [name for name in modules
            if name.split(".")[0] in HEAVY or name.startswith("cps_controller.plant")]


@pytest.mark.parametrize("argv", [("--help",), ("--version",),
                                  ("config", "check", str(CONFIG), "--no-dbc")],
                         ids=["help", "version", "config-check-no-dbc"])
def test_light_commands_import_no_heavy_module(argv: tuple[str, ...]) -> None:
    status, modules = modules_after(*argv)
    assert status in (0, None)
    assert "cps_controller.cli.main" in modules  # the probe really ran the CLI
    assert heavy_in(modules) == []


def test_config_check_loads_the_dbc_but_never_the_plant() -> None:
    """Plain ``config check`` also checks the [can] mapping against the DBC (issue 14), which
    needs cantools and the contract (python-can): those it may import, matplotlib and the
    plant it may not. ``--no-dbc`` (above) is the light check of the parameter file alone."""
    status, modules = modules_after("config", "check", str(CONFIG))
    assert status in (0, None)
    assert "cantools" in {name.split(".")[0] for name in modules}
    assert [name for name in heavy_in(modules)
            if name.split(".")[0] not in ("cantools", "can", "numpy")] == []


def test_the_probe_sees_a_heavy_import() -> None:
    # The check can fail: `dbc` loads the contract through cantools.
    status, modules = modules_after("dbc", "check", "--dbc", str(REPO / "dbc" / "cps.dbc"))
    assert "cantools" in heavy_in(modules)
    assert status == 0


def test_replay_parser_default_matches_the_engine() -> None:
    from cps_controller.cli.commands import replay
    from cps_controller.replay import blocks

    assert replay.DEFAULT_MAX_GAP_S == blocks.DEFAULT_MAX_GAP_S
