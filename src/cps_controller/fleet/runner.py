"""The batch: its tasks on an executor, each finished row into the store, the table at the end.

Two executors behind one call (``map``: rows in the order they finish):

* :class:`InProcess`: one task after another in this process (``--workers 0``; the
  sequential baseline of ``tools/bench_batch.py``);
* :class:`OnDask`: the tasks on a Dask cluster through a ``distributed.Client``;
  :func:`dask_client` gives one for a local cluster of processes (one thread each, bound to
  127.0.0.1, no dashboard unless asked, closed at the end whatever happens) or for an
  existing cluster by its scheduler address.

A task whose worker died (or that Dask could not run) comes back as a failed row naming the
reason; only an error of the batch itself (the store cannot be written) or ``on_row`` raising
(an interruption) ends :func:`run_batch` early - every row finished before it is in the store.
"""

from __future__ import annotations

import contextlib
import importlib
import logging
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from cps_controller.fleet.store import DoneStore
from cps_controller.fleet.table import empty_row
from cps_controller.fleet.tasks import LogTask
from cps_controller.fleet.worker import FAILED, run_task

SCHEDULER_TIMEOUT_S = 10.0
"""How long to try to reach an existing cluster's scheduler, s."""

Client = Any  # distributed.Client: typed loosely here (its own annotations are partial)


def _distributed() -> Any:
    """The distributed package, imported on first use (the fleet extra)."""
    return importlib.import_module("distributed")


class Executor(Protocol):
    """Runs ``run_task`` over tasks; yields (task, row) as each finishes."""

    def map(self, tasks: Sequence[LogTask]) -> Iterator[tuple[LogTask, dict[str, Any]]]: ...


class InProcess:
    """One task after another, here."""

    def map(self, tasks: Sequence[LogTask]) -> Iterator[tuple[LogTask, dict[str, Any]]]:
        for task in tasks:
            yield task, run_task(task)


class OnDask:
    """The tasks on the cluster behind ``client``, rows as they complete."""

    def __init__(self, client: Client) -> None:
        self.client = client

    def map(self, tasks: Sequence[LogTask]) -> Iterator[tuple[LogTask, dict[str, Any]]]:
        as_completed = _distributed().as_completed
        if not tasks:
            return
        futures = self.client.map(run_task, list(tasks), pure=False)
        task_of = {future.key: task for future, task in zip(futures, tasks, strict=True)}
        try:
            for future in as_completed(futures):
                task = task_of[future.key]
                try:
                    row = future.result()
                except Exception as err:  # the worker died, or Dask could not run it
                    row = failed_row(task, f"the worker did not finish it: "
                                           f"{type(err).__name__}: {err}")
                future.release()
                yield task, row
        finally:
            self.client.cancel([f for f in futures if not f.done()])


def failed_row(task: LogTask, error: str) -> dict[str, Any]:
    """The row of a task that produced none (its worker died, its log could not be hashed)."""
    row = empty_row()
    row.update(path=task.path, sha256=task.sha256, format=task.format,
               setting=task.setting.text, setting_id=task.setting.id, run_key=task.run_key,
               status=FAILED, error=error, analysis="off")
    return row


def local_cluster_options(workers: int, dashboard: str | None = None) -> dict[str, Any]:
    """``distributed.LocalCluster`` keywords: ``workers`` processes of one thread each, every
    server on 127.0.0.1; the dashboard only at ``dashboard``. Without one the scheduler still
    serves its HTTP routes (health, metrics), so they go to a free loopback port, not 8787
    (another cluster may hold it)."""
    options: dict[str, Any] = dict(n_workers=workers, threads_per_worker=1, processes=True,
                                   host="127.0.0.1", dashboard_address=dashboard,
                                   silence_logs=logging.ERROR)
    if dashboard is None:
        options["scheduler_kwargs"] = {"dashboard_address": "127.0.0.1:0"}
    return options


#: The environment variable Dask's nanny sets for each worker process
#: (``distributed.nanny.pre-spawn-environ``) and our own local cluster leaves out.
TRIM_VARIABLE = "MALLOC_TRIM_THRESHOLD_"
# Its value when this process started (None: unset). A local nanny sets the variable in its
# own process too (Dask says so: "this leaks variables into the nanny process"), which is
# this one: a cluster started before ours in the same process would leave it to our workers.
_STARTED_WITH_TRIM = os.environ.get(TRIM_VARIABLE)


#: How often our local cluster's processes wake their event loop to see whether it is
#: blocked (Dask's default 20 ms), and refresh the system metrics of the dashboard (500 ms).
TICK_INTERVAL = "1s"
SYSTEM_MONITOR_INTERVAL = "5s"


def local_cluster_config(config: Any, *, dashboard: bool = False) -> dict[str, Any]:
    """Dask configuration for our own local cluster, from ``config`` (``dask.config``); an
    existing cluster keeps its own.

    - The workers' statistical profiler off: it samples every thread's stack every 10 ms
      (for the dashboard), which on a CPU-bound Python task costs CPU and holds the GIL the
      task needs (tools/bench_batch.py, 10 two-minute logs: batch over sequential 1.45 with
      it, 0.82 without).
    - The worker processes start without ``MALLOC_TRIM_THRESHOLD_=65536``, which the nanny
      sets so that freed memory goes back to the OS at once. Setting it also fixes glibc's
      mmap threshold at 128 KiB, so every large array a task allocates and frees (a log's
      columns, tens of MB) is mapped afresh and faulted in page by page. One 5-minute log in
      one process, compiled (``resource.getrusage``): 215,600 minor page faults, 0.36 s of
      system time and 2.10 s of CPU with the variable; 39,700, 0.07 s and 1.65 s without.
      Without it a worker keeps the memory of its largest task for the next one.
    - The event loop's blocked-loop check every :data:`TICK_INTERVAL` instead of 20 ms, and
      (without a dashboard) the system metrics every :data:`SYSTEM_MONITOR_INTERVAL`: each
      wake-up takes the GIL from the task (2 workers, 8 five-minute logs, three alternations:
      1.49-1.51 s of wall time per log against 1.53-1.65 s with Dask's intervals). The memory
      monitor (pause, spill, restart of a worker over its limit) keeps Dask's interval.
    """
    environ = dict(config.get("distributed.nanny.pre-spawn-environ", default={}) or {})
    environ.pop(TRIM_VARIABLE, None)
    settings: dict[str, Any] = {"distributed.worker.profile.enabled": False,
                                "distributed.nanny.pre-spawn-environ": environ,
                                "distributed.admin.tick.interval": TICK_INTERVAL}
    if not dashboard:
        settings["distributed.admin.system-monitor.interval"] = SYSTEM_MONITOR_INTERVAL
    return settings


def _restore_trim_variable() -> None:
    """:data:`TRIM_VARIABLE` back to what this process started with (a user's own setting
    stands; one a local nanny left here goes)."""
    if _STARTED_WITH_TRIM is None:
        os.environ.pop(TRIM_VARIABLE, None)
    else:
        os.environ[TRIM_VARIABLE] = _STARTED_WITH_TRIM


@contextlib.contextmanager
def dask_client(scheduler: str | None, workers: int,
                dashboard: str | None = None) -> Iterator[Client]:
    """A client of the cluster at ``scheduler`` (``tcp://host:port``), or of a new local
    cluster of ``workers`` processes (1 thread each, 127.0.0.1, the dashboard only at
    ``dashboard``); the client, and a local cluster, are closed when the block ends."""
    distributed = _distributed()
    if scheduler is not None:
        client = distributed.Client(scheduler, timeout=f"{SCHEDULER_TIMEOUT_S}s")
        try:
            yield client
        finally:
            client.close()
        return
    dask = importlib.import_module("dask")
    _restore_trim_variable()
    with dask.config.set(local_cluster_config(dask.config, dashboard=dashboard is not None)):
        # The nannies read their configuration here, once: a restarted worker has it too.
        cluster = distributed.LocalCluster(**local_cluster_options(workers, dashboard))
    try:
        client = distributed.Client(cluster)
        try:
            yield client
        finally:
            client.close()
    finally:
        cluster.close()


@dataclass
class BatchReport:
    """What one batch did: tasks in all, found done before, run now, and the table's rows
    (one per task, in task order)."""

    tasks: int = 0
    skipped: int = 0
    ran: int = 0
    rows: list[dict[str, Any]] = field(default_factory=list)

    @property
    def failed(self) -> list[dict[str, Any]]:
        return [row for row in self.rows if row.get("status") != "ok"]


def run_batch(tasks: Sequence[LogTask], store: DoneStore, executor: Executor, *,
              on_row: Callable[[dict[str, Any]], None] | None = None) -> BatchReport:
    """Run the tasks not in ``store`` on ``executor``; every row goes into the store as it
    finishes, then to ``on_row`` (progress; raising there interrupts the batch). Tasks of one
    key (the same content twice) run once. Returns the report with a row per task."""
    report = BatchReport(tasks=len(tasks))
    pending: dict[str, LogTask] = {}
    for task in tasks:
        if task.done_key in store:
            report.skipped += 1
        else:
            pending.setdefault(task.done_key, task)
    for _task, row in executor.map(list(pending.values())):
        store.add(row)
        report.ran += 1
        if on_row is not None:
            on_row(row)
    for task in tasks:
        done = store.get(task.done_key)
        assert done is not None  # every task ran above or was done before
        report.rows.append({**done, "path": task.path})
    return report
