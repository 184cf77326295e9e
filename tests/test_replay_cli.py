"""The ``replay`` subcommand: --compare exit status, --set what-if, summary JSON, golden logs."""

from __future__ import annotations

import importlib
import json
from pathlib import Path

import pytest

from cps_controller.cli import main as cli
from cps_controller.cli.commands import replay as replay_command
from cps_controller.config import CpsConfig
from replay_stand_in import config, record_log, stand_in_parts

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "paper_simulation.toml"
GOLDEN = ROOT / "tests" / "data" / "golden"


def _gain(cfg: CpsConfig) -> float:
    return cfg.dither.amplitude_ma / 7.5  # 60 mA in the file -> the recorded gain of 8


@pytest.fixture
def stand_in(monkeypatch: pytest.MonkeyPatch) -> None:
    """The CLI builds the stand-in controller, its gain taken from a config value."""
    monkeypatch.setattr(replay_command, "build_parts",
                        lambda cfg: stand_in_parts(cfg, gain_ma=_gain(cfg)))


def run(log: Path, tmp_path: Path, *extra: str) -> tuple[int, dict[str, object]]:
    summary = tmp_path / "s.json"
    status = cli.main(["replay", str(log), "--config", str(CONFIG), "--output",
                       str(tmp_path / "out.blf"), "--summary", str(summary), *extra])
    return status, json.loads(summary.read_text())


def test_compare_of_an_exact_reproduction_exits_0(tmp_path: Path, stand_in: None) -> None:
    """--compare on a log recorded by the same controller says identical, exit 0."""
    log = tmp_path / "run.blf"
    record_log(log, config(), cycles=300, gain_ma=8.0)
    status, summary = run(log, tmp_path, "--compare")
    assert status == 0
    compare = summary["compare"]
    assert isinstance(compare, dict) and compare["verdict"] == "identical"
    assert compare["first_divergence_s"] is None
    assert summary["states_sequence"] and summary["cycles"] == 300


def test_a_set_override_makes_compare_report_the_difference(
        tmp_path: Path, stand_in: None) -> None:
    """--set changing a parameter makes --compare exit 1 with the first divergence."""
    log = tmp_path / "run.blf"
    record_log(log, config(), cycles=300, gain_ma=8.0)
    status, summary = run(log, tmp_path, "--compare", "--set", "dither.amplitude_ma=90")
    assert status == 1
    compare = summary["compare"]
    assert isinstance(compare, dict) and compare["verdict"] == "different"
    assert compare["first_divergence_s"] is not None
    assert compare["max_current_diff_ma"]["PA"] > 0.5


def test_the_summary_has_every_documented_field(tmp_path: Path, stand_in: None) -> None:
    """The summary JSON names log, counts, cycles, span, states, faults, speed and warnings."""
    log = tmp_path / "run.asc"
    record_log(log, config(), cycles=50)
    status, summary = run(log, tmp_path)
    assert status == 0
    for key in ("log", "frames_read", "frames_by_kind", "rejections", "cycles", "span_s",
                "states_sequence", "faults_seen", "wall_time_s", "speed_factor", "truncated",
                "warnings", "contract_frames"):
        assert key in summary


def test_mf4_output_without_asammdf_names_the_extra(tmp_path: Path, stand_in: None,
                                                    capsys: pytest.CaptureFixture[str],
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """Writing .mf4 without asammdf fails with exit 2 naming the mf4 extra."""
    import sys

    monkeypatch.setitem(sys.modules, "asammdf", None)  # import asammdf -> ImportError
    log = tmp_path / "run.asc"
    record_log(log, config(), cycles=5)
    status = cli.main(["replay", str(log), "--config", str(CONFIG), "--output",
                       str(tmp_path / "o.mf4")])
    assert status == 2
    assert "cps-controller[mf4]" in capsys.readouterr().err


def _core_available() -> bool:
    try:
        importlib.import_module("cps_controller.core.controller")
    except ImportError:
        return False
    return True


GOLDEN_LOGS = sorted(GOLDEN.glob("*/traffic.blf")) + sorted(GOLDEN.glob("*.blf"))


@pytest.mark.skipif(not _core_available() or not GOLDEN_LOGS,
                    reason="needs the core and committed golden logs from `simulate`")
@pytest.mark.parametrize("log", GOLDEN_LOGS, ids=lambda p: p.parent.name + "/" + p.name)
def test_golden_logs_reproduce_exactly_with_the_real_core(tmp_path: Path, log: Path) -> None:
    """Replaying a committed simulate log with the real core gives identical outputs."""
    status, summary = run(log, tmp_path, "--compare")
    assert status == 0, summary.get("compare")


@pytest.mark.skipif(not _core_available() or not GOLDEN_LOGS,
                    reason="needs the core and committed golden logs from `simulate`")
def test_golden_log_with_another_parameter_differs(tmp_path: Path) -> None:
    """A golden log replayed with another dither amplitude differs (exit 1)."""
    status, _ = run(GOLDEN_LOGS[0], tmp_path, "--compare", "--set", "dither.amplitude_ma=10")
    assert status == 1


def test_a_rerun_that_violates_an_invariant_exits_1(tmp_path: Path, stand_in: None) -> None:
    """A what-if whose controller commands more than I_max makes replay exit 1 and name it."""
    log = tmp_path / "run.blf"
    record_log(log, config(), cycles=300, gain_ma=8.0)
    # dither 500 mA -> stand-in gain 66.7 mA/% -> 60 % deflection asks ~4500 mA > I_max
    status, summary = run(log, tmp_path, "--set", "dither.amplitude_ma=500")
    assert status == 1
    assert summary["invariant_violations"] > 0


def test_mf4_round_trip_with_the_extra(tmp_path: Path) -> None:
    """With asammdf, a replay writes .mf4 and that file replays again (reader closed cleanly)."""
    pytest.importorskip("asammdf")
    first = tmp_path / "out.mf4"
    status = cli.main(["replay", str(GOLDEN / "joystick_loss" / "traffic.blf"), "--config",
                       str(CONFIG), "--output", str(first)])
    assert status == 0 and first.stat().st_size > 0
    status, summary = run(first, tmp_path)
    assert status == 0
    assert summary["frames_read"] > 0
