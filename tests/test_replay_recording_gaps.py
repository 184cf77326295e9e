"""Replay judges the log's own timing apart from the controller: a recording gap is reported
as one (where, how long), not as a safety invariant violation, and the invariants restart
after it; a recorded status frame the recorder lost is the recording's, not the re-run's."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import can
import pytest

from cps_controller.canio.contract import Contract
from cps_controller.cli import main as cli
from cps_controller.cli.commands import replay as replay_command
from cps_controller.replay.offline import OfflineReplay, ReplayParts
from replay_stand_in import CONFIG, GOLDEN_LOGS, config, record_log, stand_in_parts
from test_replay_sources_agree import (
    _EnergisesClosedValves,
    assert_all_same,
    batched,
    faulty_log,
    per_frame,
    run_all,
)

CONTRACT = Contract.from_config(config())
STATUS_ID = int(CONTRACT.message("status").frame_id)


@pytest.fixture
def stand_in(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(replay_command, "build_parts", lambda cfg: stand_in_parts(cfg))


def _with_gaps(source: Path, target: Path, spans: list[tuple[float, float]]) -> list[int]:
    """``source`` without any frame inside each (start s, length s) span (a recorder that
    lost them); returns the index (in ``target``) of the first frame after each span."""
    frames = list(can.LogReader(source))
    kept = [m for m in frames
            if not any(a <= m.timestamp - frames[0].timestamp < a + n for a, n in spans)]
    after = []
    for a, n in spans:
        first = next(i for i, m in enumerate(kept) if m.timestamp - frames[0].timestamp >= a + n)
        after.append(first)
    with can.Logger(str(target)) as writer:
        for msg in kept:
            writer.on_message_received(msg)
    return after


def _replay(tmp_path: Path, log: Path, *extra: str) -> tuple[int, dict[str, Any]]:
    summary = tmp_path / "s.json"
    status = cli.main(["replay", str(log), "--config", str(CONFIG), "--summary", str(summary),
                       *extra])
    return status, json.loads(summary.read_text())


@pytest.mark.parametrize("suffix", [".blf", ".asc"])
def test_recording_gaps_are_the_logs_not_invariant_violations(
        tmp_path: Path, stand_in: None, suffix: str, capsys: pytest.CaptureFixture[str]) -> None:
    """A recording with gaps of 50 and 202 ms (what a loaded logger loses): each reported
    with the frame after it, where and how long; no safety invariant violation (was: the
    status period 'violated' at every gap, exit 1)."""
    clean = tmp_path / "clean.blf"
    record_log(clean, config(), cycles=2000)
    log = tmp_path / f"gaps{suffix}"
    after = _with_gaps(clean, log, [(0.6, 0.05), (1.5, 0.202)])
    capsys.readouterr()
    status, summary = _replay(tmp_path, log)
    out = capsys.readouterr().out
    assert status == 0
    assert summary["invariant_violations"] == 0
    timing = summary["recording_timing"]
    assert timing["gaps"] == 2
    frames = [g["frame"] for g in timing["gap_examples"]]
    assert frames == after
    starts = [g["at_s"] for g in timing["gap_examples"]]
    lengths = [g["length_s"] for g in timing["gap_examples"]]
    period = config().cycle.period_s
    assert starts[0] == pytest.approx(0.6 - period, abs=1.5 * period)
    assert lengths[0] == pytest.approx(0.05 + period, abs=1.5 * period)
    assert lengths[1] == pytest.approx(0.202 + period, abs=1.5 * period)
    assert timing["longest_gap_s"] == pytest.approx(max(lengths), abs=1e-9)
    assert "2 recording gaps" in out and "not the controller's" in out


def test_the_invariants_restart_after_a_gap_and_still_catch_the_controller(
        tmp_path: Path) -> None:
    """A controller that breaks Table 1 now and then is still caught on both sides of a
    recording gap: the checker restarts, it does not stop; the gap itself adds no
    status-period violation."""
    cfg = config()
    clean = tmp_path / "clean.blf"
    record_log(clean, cfg, cycles=400)
    log = tmp_path / "gaps.blf"
    _with_gaps(clean, log, [(0.12, 0.03)])  # inside the stand-in's extending phase (I_R)
    parts = stand_in_parts(cfg)
    parts.controller = _EnergisesClosedValves(parts.controller)
    engine = OfflineReplay(parts)
    result = engine.run(per_frame(log), lambda _m: None)
    assert result.recording_gap_count == 1
    assert engine.checker is not None
    assert "closed_valve_energised" in engine.checker.by_rule
    assert "status_period" not in engine.checker.by_rule
    gap_end = round(0.15 / cfg.cycle.period_s)
    cycles = [e["cycle"] for e in result.invariant_examples
              if e["rule"] == "closed_valve_energised"]
    assert min(cycles) < gap_end < max(cycles)


def test_a_lost_recorded_status_frame_is_the_recordings(tmp_path: Path, stand_in: None) -> None:
    """One recorded CPS_Status frame missing (the recorder dropped it): the re-run follows
    the recording's status grid, so the odd spacing is counted as the recording's, with the
    cycle, and is no status-period violation."""
    clean = tmp_path / "clean.blf"
    record_log(clean, config(), cycles=600)
    frames = list(can.LogReader(clean))
    statuses = [i for i, m in enumerate(frames) if m.arbitration_id == STATUS_ID]
    assert len(statuses) > 20
    drop = statuses[20]
    log = tmp_path / "lost.blf"
    with can.BLFWriter(log) as writer:
        for i, msg in enumerate(frames):
            if i != drop:
                writer.on_message_received(msg)
    status, summary = _replay(tmp_path, log)
    assert status == 0
    assert summary["invariant_violations"] == 0
    timing = summary["recording_timing"]
    assert timing["gaps"] == 0 and timing["status_off_period"] == 1
    assert "cycles after the previous one" in timing["status_examples"][0]


def test_both_sources_judge_the_recording_alike(tmp_path: Path) -> None:
    """Dropouts, a skipped long gap, reordering, bad frames: both sources report the same
    recording gaps and recorded-status faults, and restart the checker at the same cycles."""
    cfg = config()
    log = tmp_path / "faulty.blf"
    faulty_log(log, cfg, cycles=3000)

    def broken() -> ReplayParts:
        parts = stand_in_parts(cfg)
        parts.controller = _EnergisesClosedValves(parts.controller)
        return parts

    runs = run_all(log, broken, lambda p: batched(p, batch_bytes=5000), compare=True,
                   max_gap_s=1.0)
    reference = runs[0].result
    assert reference.recording_gap_count >= 2  # the 60 ms dropout and the 3 s gap
    assert_all_same(runs)
    for run in runs[1:]:
        for name in ("recording_gap_count", "longest_recording_gap_s", "recording_gaps",
                     "recorded_status_off_period", "recorded_status_examples", "unusable",
                     "unusable_examples"):
            assert getattr(run.result, name) == getattr(reference, name), name


@pytest.mark.skipif(not GOLDEN_LOGS, reason="no golden logs")
def test_a_golden_log_has_no_recording_gap(tmp_path: Path) -> None:
    """The shipped simulate logs have no gap and a regular status grid: nothing reported."""
    result = OfflineReplay(stand_in_parts(config())).run(batched(GOLDEN_LOGS[0]),
                                                         lambda _m: None)
    assert result.recording_gap_count == 0
    assert result.recorded_status_off_period == 0


@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf", "soon"])
def test_a_bad_recording_gap_limit_is_exit_2(tmp_path: Path, value: str,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    """--recording-gap-s must be seconds > 0: anything else is exit 2 naming the value."""
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["replay", "x.blf", "--config", str(CONFIG), "--recording-gap-s", value])
    assert exit_info.value.code == 2
    assert "expected seconds > 0" in capsys.readouterr().err


def test_the_recording_gap_limit_is_a_setting(tmp_path: Path, stand_in: None) -> None:
    """With --recording-gap-s above the gap's length it is no recording gap."""
    clean = tmp_path / "clean.blf"
    record_log(clean, config(), cycles=1000)
    log = tmp_path / "gaps.blf"
    _with_gaps(clean, log, [(0.6, 0.05)])
    _, summary = _replay(tmp_path, log, "--recording-gap-s", "0.1")
    assert summary["recording_timing"]["gaps"] == 0
    _, summary = _replay(tmp_path, log, "--recording-gap-s", "0.01")
    assert summary["recording_timing"]["gaps"] == 1
