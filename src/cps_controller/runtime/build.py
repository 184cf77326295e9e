"""Build the live controller service from a validated configuration.

The cycle's parts come from :func:`cps_controller.cycle.parts.build_cycle_parts` (contract, valve
characteristic, controller, ports: everything checked before the first cycle); this module adds
the live loop's own: the cyclic executor, the service timing and the bus (``open_bus``). Any
problem raises a ``CpsError`` naming the file or field; nothing of this runs inside the loop.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any

from cps_controller.canio.buses import open_bus
from cps_controller.canio.dm1 import Dm1Sender
from cps_controller.config import CpsConfig
from cps_controller.cycle.parts import build_cycle_parts
from cps_controller.cycle.protocols import BusLike
from cps_controller.runtime.clock import Clock, MonotonicClock
from cps_controller.runtime.executor import CyclicExecutor
from cps_controller.runtime.fault_store import FaultStore
from cps_controller.runtime.frame_age import frame_age_for
from cps_controller.runtime.sd_notify import SdNotifier
from cps_controller.runtime.service import ControllerService, ServiceTiming
from cps_controller.runtime.stats import MAX_CAPACITY, CycleStats


@dataclass(frozen=True, slots=True)
class LoopSettings:
    """The executor's parameters derived from ``cfg.cycle`` and ``cfg.runtime``, integer ns."""

    period_ns: int
    spin_margin_ns: int
    late_tolerance_ns: int
    safe_after_overruns: int
    stats_interval_ns: int
    stats_capacity: int
    warm_up_lead_ns: int = 0
    stall_after_ns: int = 0
    stall_hold_cycles: int = 1

    @classmethod
    def from_config(cls, cfg: CpsConfig) -> LoopSettings:
        period_ns = cfg.cycle.period_ns
        stats_interval_ns = round(cfg.runtime.stats_interval_s * 1e9)
        capacity = min(MAX_CAPACITY, max(1, math.ceil(stats_interval_ns / period_ns) + 1))
        return cls(
            period_ns=period_ns,
            spin_margin_ns=round(cfg.runtime.spin_margin_us * 1e3),
            late_tolerance_ns=round(cfg.runtime.late_tolerance_us * 1e3),
            safe_after_overruns=cfg.runtime.safe_after_overruns,
            stats_interval_ns=stats_interval_ns,
            stats_capacity=capacity,
            warm_up_lead_ns=round(cfg.runtime.warm_up_us * 1e3),
            stall_after_ns=round(cfg.runtime.stall_ms * 1e6),
            # long enough that one CPS_Status frame shows the stall
            stall_hold_cycles=math.ceil(cfg.can.status_period_ms * 1e6 / period_ns) + 1,
        )


def make_executor(cfg: CpsConfig, clock: Clock | None = None) -> CyclicExecutor:
    """A cyclic executor per config; the monotonic clock unless one is injected."""
    settings = LoopSettings.from_config(cfg)
    return CyclicExecutor(
        clock if clock is not None else MonotonicClock(settings.spin_margin_ns),
        settings.period_ns,
        settings.late_tolerance_ns,
        settings.safe_after_overruns,
        CycleStats(settings.stats_capacity),
        settings.stats_interval_ns,
        warm_up_lead_ns=settings.warm_up_lead_ns,
        stall_after_ns=settings.stall_after_ns,
        stall_hold_cycles=settings.stall_hold_cycles,
    )


def watchdog_interval_ns(environ: dict[str, str] | None = None) -> int:
    """Half of systemd's WATCHDOG_USEC (ns), 0 when no watchdog is asked for."""
    env = os.environ if environ is None else environ
    text = env.get("WATCHDOG_USEC", "")
    pid = env.get("WATCHDOG_PID", "")
    if not text.isdigit() or (pid.isdigit() and int(pid) != os.getpid()):
        return 0
    return int(text) * 1000 // 2


def service_timing(cfg: CpsConfig, environ: dict[str, str] | None = None) -> ServiceTiming:
    return ServiceTiming(
        status_period_ns=round(cfg.can.status_period_ms * 1e6),
        reopen_delay_ns=round(cfg.bus.reopen_delay_ms * 1e6),
        watchdog_interval_ns=watchdog_interval_ns(environ),
    )


def build_service(
    cfg: CpsConfig,
    clock: Clock | None = None,
    bus: BusLike | None = None,
    environ: dict[str, str] | None = None,
) -> ControllerService[Any]:
    """Validate everything and wire the live service; opens ``cfg.bus`` unless ``bus`` is given.

    Raises ContractError, ValveMapError, ConfigError or BusError before any cycle runs.
    """
    parts = build_cycle_parts(cfg)
    # The kernel drops other IDs on socketcan (open and every re-open alike).
    filters = parts.input_port.kernel_filters()

    def reopen() -> BusLike:
        return open_bus(cfg.bus, can_filters=filters)

    first_bus = bus if bus is not None else reopen()
    env = os.environ if environ is None else environ
    input_port = parts.input_port
    # One reused message per output group on a python-can bus (the opener's are, so a
    # re-opened bus is one too): no new frame per cycle (canio/output_port.py).
    parts.output_port.reuse_frames_for(first_bus)
    memory = cfg.runtime.fault_memory_file
    store = None if memory is None else FaultStore(memory).load()
    return ControllerService(
        make_executor(cfg, clock),
        parts.controller,
        input_port,
        parts.output_port,
        reopen,
        first_bus,
        service_timing(cfg, environ),
        notifier=SdNotifier(env.get("NOTIFY_SOCKET")),
        input_counters=lambda: input_port.counters,
        fault_store=store,
        fault_min_interval_s=cfg.runtime.fault_memory_min_interval_s,
        # the occurrence counts carry on from the fault memory's
        dm1=Dm1Sender.from_config(cfg, None if store is None else {
            name: entry.count for name, entry in store.entries.items()}),
        # a stall's backlog judged by the kernel's receive stamps where the interface has them
        frame_age_s=frame_age_for(cfg.bus.interface),
    )
