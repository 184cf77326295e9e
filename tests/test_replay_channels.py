"""Replay takes one CAN channel: --channel N picks it; a log with several channels and no
choice is refused with the channels and their frame counts, not mixed into one bus."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import can
import pytest

from cps_controller.cli import main as cli
from cps_controller.cli.commands import replay as replay_command
from cps_controller.replay.blf_batch import open_blf_batches
from cps_controller.replay.blf_objects import concat_batches
from replay_stand_in import CONFIG, FOREIGN_LOGS, GOLDEN_LOGS, config, record_log, stand_in_parts
from test_replay_sources_agree import assert_all_same, run_all


@pytest.fixture
def stand_in(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(replay_command, "build_parts", lambda cfg: stand_in_parts(cfg))


def two_channels(tmp_path: Path, suffix: str) -> tuple[Path, Path, Counter[str]]:
    """A log of two machines on channels 0 and 1 (the second's controller with another gain),
    and the first machine alone as a reference."""
    cfg = config()
    first, second = tmp_path / "a.blf", tmp_path / "b.blf"
    record_log(first, cfg, cycles=600, gain_ma=8.0)
    record_log(second, cfg, cycles=500, gain_ma=20.0)
    frames = []
    for channel, log in ((0, first), (1, second)):
        for msg in can.LogReader(first if channel == 0 else log):
            msg.channel = channel
            frames.append(msg)
    frames.sort(key=lambda m: m.timestamp)  # stable: channel 0 first at equal times
    merged = tmp_path / f"two{suffix}"
    alone = tmp_path / f"alone{suffix}"
    with can.Logger(str(merged)) as writer, can.Logger(str(alone)) as reference:
        for msg in frames:
            writer.on_message_received(msg)
            if msg.channel == 0:
                reference.on_message_received(msg)
    counts = Counter(str(m.channel) for m in can.LogReader(merged))
    return merged, alone, counts


def _replay(tmp_path: Path, log: Path, *extra: str) -> tuple[int, dict[str, object]]:
    summary = tmp_path / "s.json"
    summary.unlink(missing_ok=True)
    status = cli.main(["replay", str(log), "--config", str(CONFIG), "--summary", str(summary),
                       *extra])
    return status, json.loads(summary.read_text()) if summary.exists() else {}


@pytest.mark.parametrize("suffix", [".blf", ".asc"])
def test_several_channels_without_a_choice_are_refused_with_their_counts(
        tmp_path: Path, stand_in: None, suffix: str,
        capsys: pytest.CaptureFixture[str]) -> None:
    """Two channels, no --channel: exit 2 listing each channel with its frame count (the
    whole log counted), no output written (was: both buses silently mixed)."""
    log, _alone, counts = two_channels(tmp_path, suffix)
    out = tmp_path / "out.blf"
    status, _summary = _replay(tmp_path, log, "--output", str(out))
    err = capsys.readouterr().err
    assert status == 2
    assert f"channel 0: {counts['0']} frames" in err
    assert f"channel 1: {counts['1']} frames" in err
    assert "--channel" in err
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if "partial" in p.name]


@pytest.mark.parametrize("suffix", [".blf", ".asc"])
def test_a_chosen_channel_replays_as_that_machine_alone(tmp_path: Path, stand_in: None,
                                                       suffix: str) -> None:
    """--channel 0 re-runs exactly what a log of that channel alone gives; the summary counts
    every channel's frames."""
    log, alone, counts = two_channels(tmp_path, suffix)
    status, summary = _replay(tmp_path, log, "--channel", "0", "--compare")
    reference_status, reference = _replay(tmp_path, alone, "--compare")
    assert status == reference_status == 0
    for key in ("frames_read", "cycles", "states_sequence", "contract_frames", "rejections",
                "compare", "invariant_violations", "recording_timing"):
        assert summary[key] == reference[key], key
    assert summary["channel"] == "0"
    assert summary["channels"] == dict(sorted(counts.items()))


def test_the_other_channel_is_another_machine(tmp_path: Path, stand_in: None) -> None:
    """--channel 1 is the second machine: its own cycles (500), its recorded gain differs from
    the stand-in's, so --compare finds the difference."""
    log, _alone, _counts = two_channels(tmp_path, ".blf")
    status, summary = _replay(tmp_path, log, "--channel", "1", "--compare")
    assert status == 1
    assert summary["cycles"] == 500


def test_a_channel_the_log_does_not_have_is_exit_2(tmp_path: Path, stand_in: None,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    """--channel 7 on a log of channels 0 and 1: nothing replayed, exit 2 naming the
    channels there are."""
    log, _alone, counts = two_channels(tmp_path, ".blf")
    status, summary = _replay(tmp_path, log, "--channel", "7")
    err = capsys.readouterr().err
    assert status == 2 and summary["cycles"] == 0
    assert f"no frame on channel 7 (the log's channels and frames: 0: {counts['0']}" in err


def test_both_sources_take_the_same_channel(tmp_path: Path) -> None:
    """The batch source and the per-frame source pick the same frames, cycle for cycle."""
    cfg = config()
    log, _alone, _counts = two_channels(tmp_path, ".blf")
    for channel in ("0", "1"):
        runs = run_all(log, lambda: stand_in_parts(cfg), compare=True, channel=channel)
        assert_all_same(runs)
        for run in runs[1:]:
            assert run.result.channels == runs[0].result.channels


def test_candump_channels_are_chosen_by_name(tmp_path: Path, stand_in: None) -> None:
    """A candump log of can0 and can1: --channel can1 takes can1's frames only."""
    log = tmp_path / "two.log"
    log.write_text("(1.000000) can0 123#00\n(1.001000) can1 124#00\n(1.002000) can1 125#00\n")
    status, summary = _replay(tmp_path, log, "--channel", "can1")
    assert status == 0
    assert summary["channels"] == {"can0": 1, "can1": 2}
    assert summary["frames_read"] == 2


@pytest.mark.parametrize("log", GOLDEN_LOGS + [p for p in FOREIGN_LOGS if p.suffix == ".blf"],
                         ids=lambda p: p.parent.name + "/" + p.name)
def test_the_batch_reader_reads_python_cans_channels(log: Path) -> None:
    """The native BLF reader gives every frame python-can's channel number."""
    batch = concat_batches(list(open_blf_batches(log)))
    assert batch.channel.tolist() == [m.channel for m in can.BLFReader(log)]
