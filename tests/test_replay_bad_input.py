"""Logs a replay cannot fully trust: bad timestamps, garbled lines, read errors early, files
that are not the format their suffix says. Every frame or line not used is counted by reason
and named; nothing crashes; a replay of nothing is exit 2."""

from __future__ import annotations

import json
import random
from pathlib import Path

import can
import pytest

from cps_controller.cli import main as cli
from cps_controller.cli.commands import replay as replay_command
from cps_controller.replay.blocks import BACKWARDS_TOLERANCE_S, MAX_TIMESTAMP_S
from replay_stand_in import CONFIG, config, record_log, stand_in_parts
from test_replay_sources_agree import assert_all_same, run_all


@pytest.fixture
def stand_in(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(replay_command, "build_parts", lambda cfg: stand_in_parts(cfg))


def replay(tmp_path: Path, log: Path, *extra: str) -> tuple[int, dict[str, object]]:
    summary = tmp_path / "summary.json"
    summary.unlink(missing_ok=True)
    status = cli.main(["replay", str(log), "--config", str(CONFIG), "--summary", str(summary),
                       *extra])
    return status, json.loads(summary.read_text()) if summary.exists() else {}


def candump(tmp_path: Path, cycles: int = 300) -> tuple[Path, list[str]]:
    log = tmp_path / "good.log"
    record_log(log, config(), cycles=cycles, origin_s=100.0)
    return log, log.read_text().splitlines(keepends=True)


# --- timestamps ----------------------------------------------------------------------------


def test_bad_timestamps_are_skipped_counted_and_named_by_line(
        tmp_path: Path, stand_in: None, capsys: pytest.CaptureFixture[str]) -> None:
    """(inf), (nan), (-5), (1e300) in candump lines: no traceback, exit 0, each frame skipped
    and counted by reason with its line; the rest replays as without them."""
    good, lines = candump(tmp_path)
    _, reference = replay(tmp_path, good)
    bad = tmp_path / "bad.log"
    inserted = ["(inf) vcan0 123#00\n", "(nan) vcan0 123#00\n", "(-5.0) vcan0 123#00\n",
                "(1e300) vcan0 123#00\n", "(-inf) vcan0 123#00\n"]
    bad.write_text("".join([*lines[:40], *inserted, *lines[40:]]))
    capsys.readouterr()
    status, summary = replay(tmp_path, bad)
    out = capsys.readouterr()
    assert status == 0, out.err
    assert "Traceback" not in out.err
    assert summary["unusable"] == {"timestamp_negative": 1, "timestamp_not_finite": 3,
                                   "timestamp_too_large": 1}
    examples = summary["unusable_examples"]
    assert isinstance(examples, list)
    assert examples[0] == "frame 40 (line 41): timestamp_not_finite: timestamp inf s"
    assert "line 43" in examples[2] and "timestamp_negative" in examples[2]
    assert "timestamp_too_large" in out.out and "line 44" in out.out
    assert summary["frames_read"] == reference["frames_read"] + 5  # type: ignore[operator]
    for key in ("cycles", "states_sequence", "contract_frames", "rejections"):
        assert summary[key] == reference[key], key


def test_a_bad_first_timestamp_does_not_spoil_the_grid(tmp_path: Path, stand_in: None) -> None:
    """A NaN on the first frame (was: 0 cycles, exit 0): skipped, the origin taken from the
    usable frames, the replay as without it."""
    good, lines = candump(tmp_path)
    _, reference = replay(tmp_path, good)
    bad = tmp_path / "bad.log"
    bad.write_text("(nan) vcan0 123#00\n" + "".join(lines))
    status, summary = replay(tmp_path, bad)
    assert status == 0
    assert summary["unusable"] == {"timestamp_not_finite": 1}
    assert summary["cycles"] == reference["cycles"]
    assert summary["origin_s"] == reference["origin_s"]


def test_a_log_without_a_usable_timestamp_is_exit_2_with_the_reason(
        tmp_path: Path, stand_in: None, capsys: pytest.CaptureFixture[str]) -> None:
    """Every frame stamped NaN or inf: nothing replayed, exit 2 saying why."""
    bad = tmp_path / "bad.log"
    bad.write_text("(nan) vcan0 123#00\n(inf) vcan0 124#00\n")
    status, summary = replay(tmp_path, bad)
    err = capsys.readouterr().err
    assert status == 2
    assert summary["cycles"] == 0 and summary["frames_read"] == 2
    assert "nothing replayed (0 cycles)" in err and "timestamp_not_finite 2" in err


def test_frames_going_back_beyond_the_tolerance_are_skipped(tmp_path: Path,
                                                            stand_in: None) -> None:
    """A frame stamped more than the tolerance before the latest is skipped and counted; one
    within it is used (merged recordings are slightly out of order)."""
    _good, lines = candump(tmp_path)
    stamp = float(lines[100].split()[0].strip("()"))
    late = f"({stamp - BACKWARDS_TOLERANCE_S - 0.5:.6f}) vcan0 123#00\n"
    near = f"({stamp - 0.003:.6f}) vcan0 7AA#00\n"
    bad = tmp_path / "bad.log"
    bad.write_text("".join([*lines[:101], late, near, *lines[101:]]))
    status, summary = replay(tmp_path, bad)
    assert status == 0
    assert summary["unusable"] == {"timestamp_backwards": 1}
    assert "line 102" in str(summary["unusable_examples"])
    assert summary["rejections"] == {"unknown_id": 1}  # the near one was used (an unknown ID)


def _blf(path: Path, frames: list[can.Message]) -> None:
    with can.BLFWriter(path) as writer:
        for msg in frames:
            writer.on_message_received(msg)


def test_both_sources_skip_the_same_bad_timestamps(tmp_path: Path) -> None:
    """In a BLF (which cannot hold NaN or negative times): frames beyond any clock and frames
    going back are skipped alike by the per-frame and the batch source, cycle for cycle."""
    cfg = config()
    clean = tmp_path / "clean.blf"
    record_log(clean, cfg, cycles=2000, origin_s=1000.0)
    frames = list(can.LogReader(clean))
    rng = random.Random(4)
    out: list[can.Message] = []
    for index, msg in enumerate(frames):
        out.append(msg)
        if index % 151 == 7:
            out.append(can.Message(timestamp=MAX_TIMESTAMP_S * 1.5, arbitration_id=0x110,
                                   is_extended_id=False, data=bytes(8)))
        if index % 173 == 11:
            twin = can.Message(timestamp=msg.timestamp - rng.choice([2.0, 0.5, 5.0]),
                               arbitration_id=msg.arbitration_id, is_extended_id=False,
                               data=bytes(msg.data))
            out.append(twin)
    log = tmp_path / "bad.blf"
    _blf(log, out)
    runs = run_all(log, lambda: stand_in_parts(cfg), compare=True)
    result = runs[0].result
    assert result.unusable["timestamp_too_large"] > 0
    assert result.unusable["timestamp_backwards"] > 0
    assert_all_same(runs)
    for run in runs[1:]:
        assert run.result.unusable == result.unusable
        assert run.result.unusable_examples == result.unusable_examples


# --- lines and objects a reader could not use ---------------------------------------------


def _garble(lines: list[str], count: int, seed: int) -> tuple[list[str], list[int]]:
    rng = random.Random(seed)
    chosen = sorted(rng.sample(range(12, len(lines) - 2), count))
    garbled = list(lines)
    for i in chosen:
        garbled[i] = "@@ " + lines[i].replace(" ", "#", 2)
    return garbled, chosen


@pytest.mark.parametrize("suffix", [".asc", ".log"])
def test_garbled_lines_are_counted_by_reason_with_line_numbers(
        tmp_path: Path, stand_in: None, suffix: str,
        capsys: pytest.CaptureFixture[str]) -> None:
    """50 garbled frame lines: each is counted (none dropped silently), the first named with
    its line number in the summary and the printed report, the other frames replayed."""
    good = tmp_path / f"good{suffix}"
    record_log(good, config(), cycles=600)
    lines = good.read_text().splitlines(keepends=True)
    frames = len(list(can.LogReader(good)))
    garbled, chosen = _garble(lines, 50, seed=5)
    bad = tmp_path / f"bad{suffix}"
    bad.write_text("".join(garbled))
    capsys.readouterr()
    status, summary = replay(tmp_path, bad)
    out = capsys.readouterr().out
    unusable = summary["unusable"]
    assert isinstance(unusable, dict)
    assert sum(unusable.values()) == 50
    assert summary["frames_read"] == frames - 50
    examples = summary["unusable_examples"]
    assert isinstance(examples, list)
    assert examples[0].startswith(f"line {chosen[0] + 1}: ")
    assert f"line {chosen[0] + 1}: " in out
    assert status in (0, 1)  # replayed (1: the re-run over a spoiled log may break a rule)


def test_a_clean_foreign_asc_has_no_line_counted(tmp_path: Path, stand_in: None) -> None:
    """Headers, comments, 'Start of measurement', chip status, statistics and J1939 lines of a
    Vector log are not frames by design: nothing counted."""
    log = tmp_path / "vector.asc"
    log.write_text(
        "date Sam Sep 30 15:06:13.191 2017\nbase hex  timestamps absolute\n"
        "internal events logged\n// version 9.0.0\n"
        "Begin Triggerblock Sam Sep 30 15:06:13.191 2017\n   0.000000 Start of measurement\n"
        "   0.015991 CAN 1 Status:chip status error active\n"
        "   1.015991 1  Statistic: D 0 R 0 XD 0 XR 0 E 0 O 0 B 0.00%\n"
        "   1.100000 1  123             Rx   d 2 01 02\n"
        "   3.297743 1  J1939TP FEE3p        6    0  0   -   Rx   d 23 A0 0F A6\n"
        "   3.500000 1  124             Rx   d 1 05\nEnd TriggerBlock\n")
    status, summary = replay(tmp_path, log)
    assert status == 0
    assert summary["frames_read"] == 2
    assert summary["unusable"] == {}


def _without_outputs(source: Path, target: Path, frames: int) -> None:
    """The input frames only (a recording of a machine without our controller)."""
    kept = [m for m in can.LogReader(source) if m.arbitration_id not in (0x200, 0x210)]
    assert len(kept) >= frames
    with can.Logger(str(target)) as writer:
        for msg in kept[:frames]:
            writer.on_message_received(msg)


@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_a_read_error_early_in_a_log_without_outputs_reports_what_was_read(
        tmp_path: Path, stand_in: None, suffix: str) -> None:
    """A read error within the first 20,000 frames of a log without recorded outputs (was:
    nothing written, frames_read 0): the frames before it are replayed and written, exit 2."""
    cfg = config()
    full = tmp_path / "full.blf"
    record_log(full, cfg, cycles=3000)
    ids = {m.arbitration_id for m in can.LogReader(full)}
    assert {0x200, 0x210} & ids, ids  # the contract's output IDs are left out below
    clean = tmp_path / f"inputs{suffix}"
    _without_outputs(full, clean, 6000)
    raw = bytearray(clean.read_bytes())
    if suffix == ".asc":
        cut = raw.index(b"\n", len(raw) // 2)
        raw[cut + 1: cut + 3] = b"\xff\xfe"
    else:
        raw[len(raw) // 2] ^= 0xFF
        raw[len(raw) // 2 + 1] ^= 0xFF
    bad = tmp_path / f"bad{suffix}"
    bad.write_bytes(bytes(raw))
    out = tmp_path / "out.asc"
    status, summary = replay(tmp_path, bad, "--output", str(out))
    assert status == 2
    assert summary["error"]
    assert isinstance(summary["frames_read"], int) and summary["frames_read"] > 100
    assert isinstance(summary["cycles"], int) and summary["cycles"] > 100
    assert summary["frames_written"] == len(list(can.LogReader(out))) > 0


# --- not the format the suffix says ------------------------------------------------------


@pytest.mark.parametrize("suffix", [".asc", ".trc", ".log", ".csv"])
def test_a_text_file_that_is_no_log_is_exit_2(tmp_path: Path, stand_in: None, suffix: str,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    """A README named .asc/.trc/.log/.csv (was: exit 0, '0 frames ... TRUNCATED'): exit 2,
    saying no line of it is a frame of that format."""
    path = tmp_path / f"notes{suffix}"
    path.write_text("Meeting notes\n\nThe bench ran fine today.\nNext: valve maps.\n")
    status, _summary = replay(tmp_path, path)
    err = capsys.readouterr().err
    assert status == 2
    assert "nothing replayed" in err and f"is it a {suffix} file?" in err


@pytest.mark.parametrize("suffix", [".asc", ".log", ".csv"])
def test_binary_data_in_a_text_log_is_exit_2(tmp_path: Path, stand_in: None, suffix: str,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    """A BLF renamed .asc (binary in a text format): exit 2, 'not text'."""
    blf = tmp_path / "run.blf"
    record_log(blf, config(), cycles=50)
    path = tmp_path / f"run{suffix}"
    path.write_bytes(blf.read_bytes())
    status, _summary = replay(tmp_path, path)
    err = capsys.readouterr().err
    assert status == 2
    assert "not text" in err or "nothing replayed" in err


def test_text_in_a_blf_is_exit_2(tmp_path: Path, stand_in: None,
                                 capsys: pytest.CaptureFixture[str]) -> None:
    """An ASC log renamed .blf: exit 2 naming the BLF signature it lacks."""
    asc = tmp_path / "run.asc"
    record_log(asc, config(), cycles=50)
    path = tmp_path / "run.blf"
    path.write_bytes(asc.read_bytes())
    status, _summary = replay(tmp_path, path)
    assert status == 2
    assert "not a BLF file" in capsys.readouterr().err
