"""simulate's outputs never lose or mix data: bad folders and late faults exit 2 up front,
files appear whole or not at all, and --no-figure leaves no figure of an earlier run."""

from __future__ import annotations

import errno
import json
import os
from pathlib import Path

import can
import pytest

from cps_controller.cli.main import main
from cps_controller.errors import OutputError
from cps_controller.files import atomic_path, refuse_input_as_output
from cps_controller.sim.lockstep import run_lockstep
from cps_controller.sim.report import write_outputs
from cps_controller.sim.runs import load_run

SHORT = ["--set", "scenario.duration_s=0.05"]


def test_an_inject_time_at_or_after_the_end_is_refused_with_exit_2(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """--inject chamber_a:stuck@20 on a 0.05 s run would never act: exit 2, nothing written."""
    status = main(["simulate", "compressive", *SHORT, "--out", str(tmp_path / "out"),
                   "--no-figure", "--inject", "chamber_a:stuck@20"])
    err = capsys.readouterr().err
    assert status == 2
    assert "chamber_a:stuck@20" in err and "never act" in err
    assert not (tmp_path / "out" / "summary.json").exists()


@pytest.mark.parametrize("kind", ["under_a_file", "is_a_file"])
def test_an_output_folder_that_cannot_be_made_exits_2_naming_it(
        tmp_path: Path, kind: str, capsys: pytest.CaptureFixture[str]) -> None:
    """--out below a file, or --out naming a file: exit 2 with the path and the reason."""
    blocker = tmp_path / "blocker"
    blocker.write_text("x")
    out = blocker / "run" if kind == "under_a_file" else blocker
    status = main(["simulate", "compressive", *SHORT, "--out", str(out), "--no-figure"])
    err = capsys.readouterr().err
    assert status == 2
    assert str(out) in err and "Traceback" not in err


def test_no_figure_removes_the_figure_of_an_earlier_run(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A figure.png left by an earlier run is removed (and said), never kept beside new data."""
    (tmp_path / "figure.png").write_bytes(b"old")
    assert main(["simulate", "compressive", *SHORT, "--out", str(tmp_path), "--no-figure"]) == 0
    assert not (tmp_path / "figure.png").exists()
    assert "removed" in capsys.readouterr().out
    assert json.loads((tmp_path / "summary.json").read_text())["cycles"] > 0


def test_an_interrupted_write_leaves_no_file_under_the_final_name(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A run interrupted while traffic.blf is written: no traffic.blf, no partial file; an
    earlier complete summary stays as it was."""
    scenario, cfg = load_run("compressive", ["scenario.duration_s=0.05"])
    result = run_lockstep(scenario, cfg)
    (tmp_path / "summary.json").write_text('{"old": true}')
    calls = {"n": 0}
    original = can.BLFWriter.on_message_received

    def interrupted(self: can.BLFWriter, msg: can.Message) -> None:
        calls["n"] += 1
        if calls["n"] == 10:
            raise KeyboardInterrupt
        original(self, msg)

    monkeypatch.setattr(can.BLFWriter, "on_message_received", interrupted)
    with pytest.raises(KeyboardInterrupt):
        write_outputs(result, tmp_path, figure=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]
    assert json.loads((tmp_path / "summary.json").read_text()) == {"old": True}


def test_a_full_disk_is_an_output_error_naming_the_file(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """ENOSPC at the rename: OutputError with the final path and the OS's reason."""
    def full(_a: object, _b: object) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "replace", full)
    target = tmp_path / "summary.json"
    with pytest.raises(OutputError, match="No space left on device") as info, \
            atomic_path(target) as temporary:
        temporary.write_text("{}")
    assert str(target) in str(info.value)
    assert list(tmp_path.iterdir()) == []


def test_an_output_that_is_an_input_is_refused(tmp_path: Path) -> None:
    """The same file, a hard link and a symlink to an input are all refused."""
    source = tmp_path / "log.blf"
    source.write_bytes(b"x")
    (tmp_path / "hard.blf").hardlink_to(source)
    (tmp_path / "soft.blf").symlink_to(source)
    for output in ("log.blf", "hard.blf", "soft.blf"):
        with pytest.raises(OutputError, match="would overwrite the input"):
            refuse_input_as_output(tmp_path / output, [source])
    refuse_input_as_output(tmp_path / "other.blf", [source])
