"""``cps-controller batch``: twenty small logs on a Dask cluster, one damaged; resumption.

One local Dask cluster of two worker processes on 127.0.0.1 serves the module (starting one
costs seconds) and is closed at its end; the batch reaches it by its scheduler address, the
``--scheduler`` path. One test lets the command start (and close) its own local cluster.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import distributed
import pyarrow.dataset as ds
import pyarrow.parquet as pq
import pytest

from cps_controller.cli.main import main
from cps_controller.fleet.runner import OnDask, dask_client, local_cluster_options, run_batch
from cps_controller.fleet.store import DONE_NAME, DoneStore
from cps_controller.fleet.sweep import Setting
from cps_controller.fleet.tasks import LogTask, RunOptions, config_sha256
from test_batch_logs import CONFIG, make_logs

N_LOGS = 20
DAMAGED = "machine08.log"  # a candump log with a byte that is no UTF-8 midway


@pytest.fixture(scope="module")
def cluster() -> Iterator[str]:
    """A local cluster for the module: its scheduler address; closed at the end."""
    with distributed.LocalCluster(**local_cluster_options(2)) as local:
        assert local.scheduler_address.startswith("tcp://127.0.0.1:")
        with distributed.Client(local) as client:
            workers = client.scheduler_info()["workers"]
        assert len(workers) == 2
        assert all(a.startswith("tcp://127.0.0.1:") for a in workers)  # loopback only
        yield local.scheduler_address


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Twenty logs (BLF, ASC, candump), one of them damaged."""
    folder = tmp_path_factory.mktemp("fleet")
    paths = make_logs(folder, N_LOGS)
    damaged = folder / DAMAGED
    assert damaged in paths
    text = damaged.read_bytes()
    middle = len(text) // 2
    damaged.write_bytes(text[:middle] + b"\xff\xfe garbage \xff\n" + text[middle:])
    return folder


def _batch(*argv: str) -> int:
    return main(["--log-level", "warning", "batch", *argv])


def _rows(out: Path) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = pq.read_table(out / "results.parquet").to_pylist()
    return rows


def test_twenty_logs_one_damaged_on_an_existing_cluster(
        logs: Path, cluster: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Every log gets one row with its hash and figures; the damaged one is failed with its
    error and the batch went on (exit 1: some log failed); the series read as one dataset."""
    out = tmp_path / "out"
    status = _batch(str(logs), "--config", str(CONFIG), "--out", str(out), "--scheduler",
                    cluster, "--compare", "--series")
    printed = capsys.readouterr().out
    assert status == 1
    assert f"{N_LOGS} runs: 0 done before (skipped), {N_LOGS} run now, 1 failed" in printed
    rows = _rows(out)
    assert sorted(Path(r["path"]).name for r in rows) == sorted(p.name for p in logs.iterdir())
    for row in rows:
        assert row["sha256"] == hashlib.sha256(Path(row["path"]).read_bytes()).hexdigest()
    failed = [r for r in rows if r["status"] != "ok"]
    assert [Path(r["path"]).name for r in failed] == [DAMAGED]
    assert "not UTF-8" in failed[0]["error"] or "utf-8" in failed[0]["error"].lower()
    assert failed[0]["cycles"] > 0  # what was replayed before the damage is kept
    ok = [r for r in rows if r["status"] == "ok"]
    assert {r["format"] for r in ok} == {"blf", "asc", "log"}
    for row in ok:
        # the golden runs are the real core's: the re-run reproduces them
        assert row["compare_verdict"] == "identical", row["path"]
        assert row["duration_s"] == pytest.approx(2.0, abs=0.01)
        shares = [v for k, v in row.items() if k.startswith("share_")]
        assert sum(shares) == pytest.approx(1.0)
        assert row["energy_supply_j"] > 0
        assert json.loads(row["reader_problems"])["unusable"] == {}
        assert row["analysis"] == "off" and row["findings"] is None
    # the series: one hive-partitioned dataset, a row per replayed cycle
    series = ds.dataset(out / "series", format="parquet", partitioning="hive").to_table()
    assert series.num_rows == sum(r["cycles"] for r in rows if r["series_path"])
    assert set(series.column("log").to_pylist()) == {r["sha256"][:16] for r in rows
                                                     if r["series_path"]}
    assert len(set(series.column("log").to_pylist())) == N_LOGS  # the damaged one: in part
    frame = series.to_pandas()
    assert {"time_s", "state", "current_pa_ma", "pressure_a_bar"} <= set(frame.columns)
    assert frame["state"].isin(["O", "I_R", "I_F", "II", "III", "IV", "FALLBACK",
                                "SAFE"]).all()
    import pandas as pd

    table = pd.read_parquet(out / "results.parquet")
    assert len(table) == N_LOGS and (table["status"] == "ok").sum() == N_LOGS - 1


def _tasks(logs: Path, out: Path) -> list[LogTask]:
    options = RunOptions(str(CONFIG), config_sha256(CONFIG))
    paths = sorted(logs.iterdir())
    return [LogTask(str(p), hashlib.sha256(p.read_bytes()).hexdigest(),
                    p.suffix.lstrip("."), Setting(), options) for p in paths]


class _Interrupted(Exception):
    pass


def test_an_interrupted_batch_resumes_and_runs_every_log_once(
        logs: Path, cluster: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Interrupted after 6 rows (and with a line cut by the interruption), the batch run
    again skips those 6 and runs the other 14: every log is in the store once."""
    out = tmp_path / "out"
    k = 6
    store = DoneStore(out)
    done: list[str] = []

    def interrupt(row: dict[str, Any]) -> None:
        done.append(row["path"])
        if len(done) == k:
            raise _Interrupted

    with dask_client(cluster, workers=0) as client, pytest.raises(_Interrupted):
        run_batch(_tasks(logs, out), store, OnDask(client), on_row=interrupt)
    store.close()
    with (out / DONE_NAME).open("a", encoding="utf-8") as cut:
        cut.write('{"path": "half a line')  # the process killed while writing
    assert len(DoneStore(out)) == k

    status = _batch(str(logs), "--config", str(CONFIG), "--out", str(out), "--scheduler",
                    cluster)
    printed = capsys.readouterr().out
    assert status == 1  # the damaged log
    assert f"{k} done before (skipped), {N_LOGS - k} run now" in printed
    lines = [json.loads(line) for line in (out / DONE_NAME).read_text().splitlines()
             if line.startswith("{") and line.endswith("}")]
    assert sorted(row["path"] for row in lines) == sorted(str(p) for p in logs.iterdir())
    assert len(_rows(out)) == N_LOGS

    # and once more: nothing left to run
    assert _batch(str(logs), "--config", str(CONFIG), "--out", str(out), "--scheduler",
                  cluster) == 1
    assert f"{N_LOGS} done before (skipped), 0 run now" in capsys.readouterr().out


def test_a_moved_log_is_known_by_its_content_and_a_new_setting_runs_again(
        logs: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Renamed, a log done before is skipped (its row under the new path); another --set
    is another run key, so the same log runs again."""
    folder = tmp_path / "logs"
    folder.mkdir()
    shutil.copy(logs / "machine00.blf", folder / "a.blf")
    out = tmp_path / "out"
    argv = ["--config", str(CONFIG), "--out", str(out), "--workers", "0"]
    assert _batch(str(folder), *argv) == 0
    (folder / "a.blf").rename(folder / "b.blf")
    assert _batch(str(folder), *argv) == 0
    assert "1 done before (skipped), 0 run now" in capsys.readouterr().out
    assert [Path(r["path"]).name for r in _rows(out)] == ["b.blf"]
    assert _batch(str(folder), *argv, "--set", "dither.amplitude_ma=50") == 0
    assert "0 done before (skipped), 1 run now" in capsys.readouterr().out


def test_a_sweep_tells_how_far_each_setting_moves_the_outputs(
        logs: Path, cluster: str, tmp_path: Path) -> None:
    """Two logs x three dither amplitudes: the recorded one (60 mA) reproduces the log,
    the others move the currents by about the amplitude's change."""
    folder = tmp_path / "logs"
    folder.mkdir()
    for name in ("machine00.blf", "machine01.asc"):
        shutil.copy(logs / name, folder / name)
    out = tmp_path / "out"
    assert _batch(str(folder), "--config", str(CONFIG), "--out", str(out), "--scheduler",
                  cluster, "--sweep", "dither.amplitude_ma=40,60,70") == 0
    rows = _rows(out)
    assert len(rows) == 6
    by_setting: dict[str, list[dict[str, Any]]] = {}
    for row in rows:
        by_setting.setdefault(row["setting"], []).append(row)
    assert sorted(by_setting) == ["dither.amplitude_ma=40", "dither.amplitude_ma=60",
                                  "dither.amplitude_ma=70"]
    for row in by_setting["dither.amplitude_ma=60"]:
        assert row["compare_verdict"] == "identical"
        assert row["compare_max_diff_ma"] == 0.0
    for setting, change_ma in (("dither.amplitude_ma=40", 20.0),
                               ("dither.amplitude_ma=70", 10.0)):
        for row in by_setting[setting]:
            assert row["compare_verdict"] == "different"
            assert row["compare_current_cycles"] > 1000
            assert row["compare_max_diff_ma"] == pytest.approx(change_ma, abs=1.0)
            assert 0 < row["compare_rms_diff_ma"] < row["compare_max_diff_ma"]
            assert row["compare_state_agreement_percent"] == 100.0


def test_the_default_local_cluster_is_started_and_closed(
        logs: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Without --scheduler the command runs its own local cluster (here one worker) and
    closes it: no worker process of it is left."""
    import multiprocessing

    folder = tmp_path / "logs"
    folder.mkdir()
    shutil.copy(logs / "machine02.log", folder / "x.log")
    before = {p.pid for p in multiprocessing.active_children()}
    assert _batch(str(folder), "--config", str(CONFIG), "--out", str(tmp_path / "out"),
                  "--workers", "1") == 0
    assert "1 run now, 0 failed" in capsys.readouterr().out
    assert {p.pid for p in multiprocessing.active_children()} <= before


def _worker_environment() -> dict[str, str | None]:
    import os

    return {name: os.environ.get(name) for name in ("MALLOC_TRIM_THRESHOLD_", "OMP_NUM_THREADS")}


def test_our_local_clusters_workers_keep_glibcs_own_trim_and_mmap_thresholds() -> None:
    """The nanny's MALLOC_TRIM_THRESHOLD_ (it fixes the mmap threshold: a task's large arrays
    are faulted in page by page, +27 % CPU per log) is left out for our own cluster; the
    rest of Dask's pre-spawn environment and the profiler setting stand as configured."""
    import dask

    from cps_controller.fleet.runner import TRIM_VARIABLE, local_cluster_config

    assert TRIM_VARIABLE in dask.config.get("distributed.nanny.pre-spawn-environ")  # Dask's
    config = local_cluster_config(dask.config)
    assert config["distributed.worker.profile.enabled"] is False
    assert config["distributed.admin.tick.interval"] == "1s"
    assert "distributed.admin.system-monitor.interval" in config
    assert "distributed.admin.system-monitor.interval" not in local_cluster_config(
        dask.config, dashboard=True)  # the dashboard's figures keep Dask's rate
    environ = config["distributed.nanny.pre-spawn-environ"]
    assert TRIM_VARIABLE not in environ
    assert environ["OMP_NUM_THREADS"] == dask.config.get(
        "distributed.nanny.pre-spawn-environ")["OMP_NUM_THREADS"]
    with dask_client(None, 1) as client:
        seen = list(client.run(_worker_environment).values())
    assert seen == [{"MALLOC_TRIM_THRESHOLD_": None, "OMP_NUM_THREADS": "1"}]
