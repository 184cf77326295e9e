"""Real-time set-up of the controller process: applied where permitted, reported where not.

Each measure is tried once, before the first cycle, and yields an :class:`Outcome` (logged as
one structlog line by the caller). None is fatal: a bench without privileges still runs, only
with worse timing, and says so. Measures:

- SCHED_FIFO at the configured priority (removes timer slack, pre-empts normal tasks);
- CPU affinity (pin to an isolated core);
- mlockall(MCL_CURRENT | MCL_FUTURE) (no page faults in the loop);
- PR_SET_TIMERSLACK = 1 ns (the default 50 us slack delays every sleep's wake-up);
- /dev/cpu_dma_latency held open with 0 (keeps CPUs out of deep C-states while open);
- the garbage collector frozen and disabled while the loop runs (a full collection of a big
  heap takes milliseconds).
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import os
import struct
from dataclasses import dataclass
from typing import BinaryIO

from cps_controller.config import RuntimeConfig

MCL_CURRENT = 1
MCL_FUTURE = 2
PR_SET_TIMERSLACK = 29
PR_GET_TIMERSLACK = 30
CPU_DMA_LATENCY_PATH = "/dev/cpu_dma_latency"


@dataclass(frozen=True, slots=True)
class Outcome:
    """Result of one set-up measure: ``applied`` true if in force, ``detail`` says why not."""

    measure: str
    applied: bool
    detail: str

    def as_fields(self) -> dict[str, object]:
        return {"measure": self.measure, "applied": self.applied, "detail": self.detail}


def _libc() -> ctypes.CDLL | None:
    name = ctypes.util.find_library("c")
    try:
        return ctypes.CDLL(name or "libc.so.6", use_errno=True)
    except OSError:
        return None


def set_sched_fifo(priority: int) -> Outcome:
    """Switch this process to SCHED_FIFO at ``priority`` (1..99; 0 = leave as is)."""
    if priority == 0:
        return Outcome("sched_fifo", False, "not requested (runtime.sched_fifo_priority = 0)")
    if not hasattr(os, "sched_setscheduler"):
        return Outcome("sched_fifo", False, "os.sched_setscheduler not available on this OS")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as err:
        return Outcome("sched_fifo", False, f"priority {priority}: {err.strerror or err} "
                       "(needs CAP_SYS_NICE or RLIMIT_RTPRIO; systemd: CPUSchedulingPolicy=fifo)")
    return Outcome("sched_fifo", True, f"priority {priority}")


def set_affinity(cpus: list[int]) -> Outcome:
    """Pin this process to ``cpus`` (empty = leave as is)."""
    if not cpus:
        return Outcome("cpu_affinity", False, "not requested (runtime.cpu_affinity = [])")
    try:
        os.sched_setaffinity(0, set(cpus))
    except (OSError, ValueError) as err:
        return Outcome("cpu_affinity", False, f"cpus {cpus}: {err}")
    return Outcome("cpu_affinity", True, f"cpus {sorted(os.sched_getaffinity(0))}")


def lock_memory(requested: bool) -> Outcome:
    """mlockall(MCL_CURRENT | MCL_FUTURE) so the loop never waits on a page fault."""
    if not requested:
        return Outcome("mlockall", False, "not requested (runtime.lock_memory = false)")
    libc = _libc()
    if libc is None:
        return Outcome("mlockall", False, "libc not found")
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        errno = ctypes.get_errno()
        return Outcome("mlockall", False, f"{os.strerror(errno)} (raise RLIMIT_MEMLOCK; "
                       "systemd: LimitMEMLOCK=infinity)")
    return Outcome("mlockall", True, "current and future pages locked")


def set_timer_slack(slack_ns: int = 1) -> Outcome:
    """prctl(PR_SET_TIMERSLACK, slack_ns): wake from sleeps without the default 50 us slack."""
    libc = _libc()
    if libc is None:
        return Outcome("timer_slack", False, "libc not found")
    if libc.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(slack_ns), 0, 0, 0) != 0:
        return Outcome("timer_slack", False, os.strerror(ctypes.get_errno()))
    current = libc.prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0)
    return Outcome("timer_slack", True, f"{current} ns")


def hold_cpu_dma_latency(path: str = CPU_DMA_LATENCY_PATH) -> tuple[Outcome, BinaryIO | None]:
    """Open the PM QoS file and write 0 us; the request holds while the file stays open."""
    try:
        handle = open(path, "wb", buffering=0)  # noqa: SIM115 - held open for the whole run
    except OSError as err:
        return Outcome("cpu_dma_latency", False, f"{path}: {err.strerror or err}"), None
    try:
        handle.write(struct.pack("i", 0))
    except OSError as err:
        handle.close()
        return Outcome("cpu_dma_latency", False, f"{path}: write: {err.strerror or err}"), None
    return Outcome("cpu_dma_latency", True, f"{path} held at 0 us"), handle


class RealtimeSession:
    """The process-wide real-time measures, applied once and released at teardown.

    Usage: ``session = RealtimeSession(cfg.runtime); outcomes = session.apply()``, then
    ``with session.gc_paused(): executor.run(...)``, finally ``session.release()``.
    """

    def __init__(self, runtime: RuntimeConfig, dma_latency_path: str = CPU_DMA_LATENCY_PATH):
        self.runtime = runtime
        self.dma_latency_path = dma_latency_path
        self._dma_handle: BinaryIO | None = None
        self.outcomes: list[Outcome] = []

    def apply(self) -> list[Outcome]:
        """Try every measure; returns one outcome each (never raises)."""
        runtime = self.runtime
        # Affinity before the scheduler class: a FIFO task briefly on a busy CPU is what we avoid.
        outcomes = [
            set_affinity(list(runtime.cpu_affinity)),
            set_sched_fifo(runtime.sched_fifo_priority),
            lock_memory(runtime.lock_memory),
            set_timer_slack(1),
        ]
        dma_outcome, self._dma_handle = hold_cpu_dma_latency(self.dma_latency_path)
        outcomes.append(dma_outcome)
        self.outcomes = outcomes
        return outcomes

    def pause_gc(self) -> Outcome:
        """Freeze every object alive now out of the collector's reach, then disable it."""
        gc.collect()
        gc.freeze()
        gc.disable()
        return Outcome("gc", True, f"frozen {gc.get_freeze_count()} objects, collector disabled")

    def resume_gc(self) -> None:
        gc.enable()
        gc.unfreeze()

    def release(self) -> None:
        """Close the DMA-latency request and re-enable the collector. Idempotent."""
        if self._dma_handle is not None:
            with contextlib.suppress(OSError):
                self._dma_handle.close()
            self._dma_handle = None
        if not gc.isenabled():
            self.resume_gc()
