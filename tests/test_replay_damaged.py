"""Damaged and foreign logs: every failure is named (file, frame, position, reason), exit 2
after writing what was produced; silent truncation is reported; foreign logs replay truthfully."""

from __future__ import annotations

import json
import random
from pathlib import Path

import can
import pytest

from cps_controller.cli import main as cli
from cps_controller.cli.commands import replay as replay_command
from cps_controller.replay.sources import LogReadError, open_log
from replay_stand_in import config, record_log, stand_in_parts

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "paper_simulation.toml"
FOREIGN = ROOT / ".." / "shared" / "foreign_logs"


@pytest.fixture
def stand_in(monkeypatch: pytest.MonkeyPatch) -> None:
    """The CLI builds the stand-in controller instead of the core (tests of the shell)."""
    monkeypatch.setattr(replay_command, "build_parts", lambda cfg: stand_in_parts(cfg))


def damage(raw: bytes, case: str) -> bytes:
    rng = random.Random(6)
    if case == "half":
        return raw[: len(raw) // 2]
    if case == "last_bytes":
        return raw[:-5]
    if case == "flipped":
        data = bytearray(raw)
        for _ in range(30):
            data[rng.randrange(200, len(data))] ^= 0xA5
        return bytes(data)
    if case == "empty":
        return b""
    if case == "random":
        return bytes(rng.randrange(256) for _ in range(4000))
    if case == "bad_line":
        lines = raw.split(b"\n")
        lines[len(lines) // 2] = b"0.123456 1  zz7   Rx   d 8 GG HH 00 00 00 00 00 00"
        return b"\n".join(lines)
    raise AssertionError(case)


def run_cli(tmp_path: Path, log: Path, *extra: str) -> tuple[int, dict[str, object]]:
    summary = tmp_path / "summary.json"
    status = cli.main(["replay", str(log), "--config", str(CONFIG), "--output",
                       str(tmp_path / "out.asc"), "--summary", str(summary), *extra])
    return status, json.loads(summary.read_text()) if summary.exists() else {}


CASES = ["half", "last_bytes", "flipped", "empty", "random", "bad_line"]


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".log"])
@pytest.mark.parametrize("case", CASES)
def test_a_damaged_log_is_reported_and_never_crashes(
        tmp_path: Path, stand_in: None, suffix: str, case: str,
        capsys: pytest.CaptureFixture[str]) -> None:
    """A damaged log either fails with exit 2 naming the file, or is reported as truncated."""
    cfg = config()
    good = tmp_path / f"good{suffix}"
    record_log(good, cfg, cycles=300)
    bad = tmp_path / f"bad_{case}{suffix}"
    bad.write_bytes(damage(good.read_bytes(), case))
    status, summary = run_cli(tmp_path, bad)
    err = capsys.readouterr().err
    if status == 2:
        assert str(bad) in err
        assert "frame" in err
    else:
        # Not unreadable: then the damage must show in the summary (truncation, rejections,
        # lines or frames not usable, or frames missing), never pass silently as complete.
        assert status == 0
        assert (summary["truncated"] or summary["rejections"] or summary["unusable"]
                or summary["frames_read"] < 300 * 2)
    if case in ("half", "last_bytes") and status == 0:
        assert summary["truncated"] is True


@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_output_is_written_up_to_the_point_where_the_input_failed(
        tmp_path: Path, stand_in: None, suffix: str) -> None:
    """After a read error midway, the output holds the cycles replayed before it (exit 2)."""
    cfg = config()
    good = tmp_path / f"good{suffix}"
    record_log(good, cfg, cycles=3000)
    raw = bytearray(good.read_bytes())
    if suffix == ".asc":
        cut = raw.index(b"\n", len(raw) // 2)
        raw[cut + 1: cut + 3] = b"\xff\xfe"  # an undecodable byte in a later line
    else:
        raw[len(raw) // 2] ^= 0xFF  # inside a compressed container
        raw[len(raw) // 2 + 1] ^= 0xFF
    bad = tmp_path / f"bad{suffix}"
    bad.write_bytes(bytes(raw))
    status, summary = run_cli(tmp_path, bad)
    assert status == 2
    assert summary["error"] and str(bad) in str(summary["error"])
    written = list(can.LogReader(tmp_path / "out.asc"))
    assert len(written) > 0 and summary["frames_written"] == len(written)


def test_a_truncated_asc_names_the_missing_end_marker() -> None:
    """An ASC log without 'End TriggerBlock' is reported as truncated."""
    path = FOREIGN / "issue_1256.asc"
    if not path.exists():
        pytest.skip("foreign logs not present")
    source = open_log(path)
    frames = sum(1 for _ in source)
    assert frames > 0 and source.truncated
    assert any("End TriggerBlock" in w for w in source.warnings)


def test_an_unknown_suffix_is_a_clear_error(tmp_path: Path) -> None:
    """A log with an unknown suffix fails at open naming the readable formats."""
    path = tmp_path / "x.bin"
    path.write_bytes(b"1234")
    with pytest.raises(LogReadError, match="readable"):
        open_log(path)


def test_a_bad_blf_signature_is_named(tmp_path: Path) -> None:
    """A file named .blf that is not BLF fails with the signature found."""
    path = tmp_path / "x.blf"
    path.write_bytes(b"NOPE" + bytes(200))
    with pytest.raises(LogReadError, match="not a BLF file"):
        open_log(path)


FOREIGN_LOGS = sorted(p.name for p in FOREIGN.glob("*") if p.name != "README.md") \
    if FOREIGN.exists() else []


@pytest.mark.skipif(not FOREIGN.exists(), reason="../shared/foreign_logs not present")
@pytest.mark.parametrize("name", FOREIGN_LOGS)
def test_each_foreign_log_replays_with_a_truthful_summary(
        tmp_path: Path, stand_in: None, name: str) -> None:
    """A foreign log replays without a crash; the summary counts what the reader yields."""
    path = FOREIGN / name
    every = list(can.LogReader(path))
    channels = sorted({str(m.channel) for m in every})
    if len(channels) > 1:
        # A replay takes one channel: without --channel, exit 2 naming them; then each.
        status, _summary = run_cli(tmp_path, path)
        assert status == 2
    for channel in channels:
        expected = [m for m in every if str(m.channel) == channel]
        status, summary = run_cli(tmp_path, path,
                                  *(["--channel", channel] if len(channels) > 1 else []))
        assert status == 0
        assert summary["frames_read"] == len(expected)
        kinds = summary["frames_by_kind"]
        assert isinstance(kinds, dict)
        assert sum(kinds.values()) == len(expected)
        assert kinds.get("error", 0) == sum(m.is_error_frame for m in expected)
        assert summary["contract_frames"] == "none"


@pytest.mark.skipif(not FOREIGN.exists(), reason="../shared/foreign_logs not present")
def test_compare_on_a_foreign_log_is_bad_input(tmp_path: Path, stand_in: None) -> None:
    """--compare on a log without recorded controller outputs exits 2."""
    status, summary = run_cli(tmp_path, FOREIGN / "test_CanMessage.asc", "--compare",
                              "--channel", "0")
    assert status == 2
    assert summary["compare"]["verdict"] == "nothing_to_compare"  # type: ignore[index]
