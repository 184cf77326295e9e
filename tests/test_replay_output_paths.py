"""Replay outputs never destroy data: no output over an input, written whole or not at all,
and the re-run controller's frames marked as transmitted."""

from __future__ import annotations

import json
import os
from pathlib import Path

import can
import pytest

from cps_controller.cli import main as cli
from cps_controller.cli.commands import replay as replay_command
from cps_controller.replay.offline import OfflineReplay
from replay_stand_in import CONFIG, config, record_log, stand_in_parts


@pytest.fixture
def stand_in(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(replay_command, "build_parts", lambda cfg: stand_in_parts(cfg))


def _log(tmp_path: Path, suffix: str = ".blf") -> Path:
    log = tmp_path / f"run{suffix}"
    record_log(log, config(), cycles=200)
    return log


@pytest.mark.parametrize("how", ["same", "hard_link", "symlink"])
@pytest.mark.parametrize("option", ["--output", "--summary"])
def test_an_output_that_is_the_input_is_refused_and_the_input_kept(
        tmp_path: Path, stand_in: None, capsys: pytest.CaptureFixture[str], how: str,
        option: str) -> None:
    """--output or --summary naming the log (itself, a hard link or a symlink): exit 2 with a
    message naming both, the log unchanged byte for byte."""
    log = _log(tmp_path)
    before = log.read_bytes()
    target = log
    if how == "hard_link":
        target = tmp_path / "link.blf"
        os.link(log, target)
    elif how == "symlink":
        target = tmp_path / "sym.blf"
        target.symlink_to(log)
    status = cli.main(["replay", str(log), "--config", str(CONFIG), option, str(target)])
    err = capsys.readouterr().err
    assert status == 2
    assert "would overwrite the input" in err and str(target) in err
    assert log.read_bytes() == before


def test_an_output_over_the_config_is_refused(tmp_path: Path, stand_in: None,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    """The parameter file is an input too: --summary onto it is exit 2, the file kept."""
    log = _log(tmp_path)
    cfg = tmp_path / "p.toml"
    cfg.write_bytes(CONFIG.read_bytes())
    status = cli.main(["replay", str(log), "--config", str(cfg), "--summary", str(cfg)])
    assert status == 2
    assert cfg.read_bytes() == CONFIG.read_bytes()
    assert "would overwrite the input" in capsys.readouterr().err


def test_summary_and_output_on_one_path_are_refused(tmp_path: Path, stand_in: None) -> None:
    """--summary X --output X would write one over the other: exit 2, nothing written."""
    log = _log(tmp_path)
    same = tmp_path / "x.asc"
    status = cli.main(["replay", str(log), "--config", str(CONFIG), "--output", str(same),
                       "--summary", str(same)])
    assert status == 2
    assert not same.exists()


def test_outputs_appear_only_when_complete(tmp_path: Path, stand_in: None,
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """A run interrupted midway leaves neither a half output nor a temporary file; an older
    complete output under the final name stays as it was."""
    log = _log(tmp_path)
    out = tmp_path / "out" / "re.blf"
    out.parent.mkdir()
    out.write_bytes(b"an older complete file")

    def interrupted(*_args: object, **_kw: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(OfflineReplay, "run", interrupted)
    status = cli.main(["replay", str(log), "--config", str(CONFIG), "--output", str(out)])
    assert status == 130
    assert out.read_bytes() == b"an older complete file"
    assert sorted(p.name for p in out.parent.iterdir()) == ["re.blf"]


def test_an_unwritable_output_folder_is_exit_2_naming_the_path(
        tmp_path: Path, stand_in: None, capsys: pytest.CaptureFixture[str]) -> None:
    """--output into a folder that does not exist: exit 2, the message names the final path
    (not a temporary one)."""
    log = _log(tmp_path)
    out = tmp_path / "missing" / "re.asc"
    status = cli.main(["replay", str(log), "--config", str(CONFIG), "--output", str(out)])
    err = capsys.readouterr().err
    assert status == 2
    assert str(out) in err and "partial" not in err


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".log"])
def test_the_rerun_frames_are_marked_transmitted(tmp_path: Path, stand_in: None,
                                                suffix: str) -> None:
    """Every frame of the re-run's output log is the controller's own: Tx (ASC: 'Tx')."""
    log = _log(tmp_path)
    out = tmp_path / f"re{suffix}"
    summary = tmp_path / "s.json"
    status = cli.main(["replay", str(log), "--config", str(CONFIG), "--output", str(out),
                       "--summary", str(summary)])
    assert status == 0
    frames = list(can.LogReader(out))
    assert frames and json.loads(summary.read_text())["frames_written"] == len(frames)
    assert all(not m.is_rx for m in frames)
    if suffix == ".asc":
        body = [line for line in out.read_text().splitlines() if " d 8 " in line]
        assert body and all(" Tx " in line for line in body)
