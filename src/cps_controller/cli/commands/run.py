"""``cps-controller run --config FILE``: the controller service, live on CAN.

Set-up (all before the first cycle; a problem exits 2 naming the file or field): config,
DBC and roles, valve map, core, bus. Then the real-time measures (each reported, none fatal),
the frames queued meanwhile are discarded, then the loop. SIGTERM or SIGINT ends the loop after
the current cycle; all four currents are sent as 0 mA (valves closed, load held) with a final
status, and the process exits 0.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import structlog

from cps_controller.cli.busargs import add_bus_arguments, with_bus
from cps_controller.cli.logsetup import configure_from_config
from cps_controller.cli.signals import stop_on_signals
from cps_controller.errors import CpsError

if TYPE_CHECKING:
    from cps_controller.runtime.service import ControllerService
    from cps_controller.runtime.stats import CycleStats

log = structlog.get_logger("cps_controller.run")


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser("run", help="run the controller on a live CAN bus")
    parser.add_argument("--config", type=Path, required=True, help="parameter file (TOML)")
    add_bus_arguments(parser)
    parser.add_argument("--no-rt", action="store_true",
                        help="skip the real-time measures (SCHED_FIFO, mlockall, ...)")
    parser.add_argument("--max-cycles", type=int, default=None,
                        help="stop after this many cycles (tests, benchmarks)")
    parser.add_argument("--timing-dump", type=Path, default=None,
                        help="at exit, write the stats ring's per-cycle samples as .npy, one row "
                        "per channel: lateness, compute, cpu, warm_up, drain, decode, step, "
                        "encode, send (ns), then frames_drained (frames the cycle took off the "
                        "bus) (benchmarks; size the ring with runtime.stats_interval_s)")
    parser.set_defaults(func=run)


def dump_timing(path: Path, stats: CycleStats) -> None:
    """Save the stats ring to ``path`` (.npy): one row per channel (DUMP_ROWS: the time
    channels in ns, then the frames drained per cycle)."""
    import numpy as np

    from cps_controller.runtime.stats import DUMP_ROWS

    try:
        np.save(path, np.stack([stats.channel(name) for name in DUMP_ROWS]))
    except OSError as err:
        raise CpsError(f"{path}: cannot write the timing dump: {err.strerror or err}") from err


def run(args: argparse.Namespace) -> int:
    from cps_controller.cli.arm_detect import is_arm_file

    if is_arm_file(args.config):  # several axes on one pump (issue 19)
        from cps_controller.cli.arm_live import run_arm_controller

        return run_arm_controller(args, args.config)
    from cps_controller.canio.contract import Contract
    from cps_controller.canio.mapping_check import NO_STATUS_NOTE, require_timeouts_acknowledged
    from cps_controller.config import load_config
    from cps_controller.config.safety import require_acknowledged
    from cps_controller.runtime.build import build_service
    from cps_controller.runtime.rtsetup import RealtimeSession

    cfg = with_bus(load_config(args.config, args.overrides), args.interface, args.channel)
    require_acknowledged(cfg, str(args.config))  # a weakened protection: exit 2, named
    # and a message's staleness limit derived from its DBC cycle time over the bound
    contract = Contract.from_config(cfg)
    require_timeouts_acknowledged(contract, cfg, str(args.config))
    if "status" not in contract.groups:
        log.info("status_not_sent", reason=NO_STATUS_NOTE)
    configure_from_config(cfg.logging.level, cfg.logging.format, args.log_level, args.log_format)
    service = build_service(cfg)  # raises CpsError before any cycle: exit 2 via the CLI
    log.info("controller_ready", config=str(args.config), name=cfg.name,
             interface=cfg.bus.interface, channel=cfg.bus.channel,
             period_ms=cfg.cycle.period_ms)

    session = RealtimeSession(cfg.runtime)
    with stop_on_signals(service.request_stop):
        try:
            if not args.no_rt:
                for outcome in session.apply():
                    log.info("rt_setup", **outcome.as_fields())
            log.info("rt_setup", **session.pause_gc().as_fields())
            service.discard_backlog()  # frames from before the loop are not fresh inputs
            service.run(max_cycles=args.max_cycles)
            if args.timing_dump is not None:
                dump_timing(args.timing_dump, service.executor.stats)
        finally:
            session.release()
            service.shutdown()
    log.info("controller_stopped", reason=service.stop_reason or "max_cycles",
             bus_errors=service.counters.bus_errors, overruns=service.executor.counters.overruns)
    if sys.stdout.isatty():
        print(run_summary(service))
    return 0


def run_summary(service: ControllerService[Any]) -> str:
    """The few lines an engineer reads when ``run`` ends on a terminal (JSON lines went to
    stderr): why it stopped, cycles and overruns, bus trouble, faults seen, the final state."""
    from cps_controller.core.types import FaultFlag

    executor = service.executor.counters
    counters = service.counters
    faults = [str(f.name) for f in FaultFlag if f.value and service.faults_seen & f.value]
    rejected = {}
    if service.input_counters is not None:
        raw = service.input_counters()
        rejected = {k: v for k, v in getattr(raw, "as_dict", dict)().items()
                    if v and not k.startswith("accepted")}
    rows = [
        ("stopped", service.stop_reason or "max cycles reached"),
        ("cycles / overruns", f"{executor.cycles} / {executor.overruns} "
                              f"({executor.missed_slots} slots missed)"),
        ("frames received / sent", f"{counters.frames_received} / {counters.frames_sent}"),
        ("bus errors / re-opens", f"{counters.bus_errors} / {counters.bus_reopens}"),
        ("frames rejected or foreign", ", ".join(f"{k} {v}" for k, v in rejected.items())
         or "none"),
        ("faults seen", ", ".join(faults) or "none"),
        ("final state", f"{service.outputs.state.name} (zero currents sent on stop)"),
    ]
    width = max(len(name) for name, _ in rows)
    return "\n".join(f"{name:<{width}}  {value}" for name, value in rows)
