"""``run --config ARM_FILE`` and ``plant --scenario ARM_SCENARIO``: the arm on a live bus.

Reached through ``run`` / ``plant`` when the file is an arm file or an arm scenario
(cli/arm_detect.py). One process steps every axis in one cycle (runtime/arm_service.py); the
plant process simulates every axis and the pump (sim/arm/live_plant.py). ``--interface`` and
``--channel`` override the first axis's bus (the arm's); ``--set`` applies to every axis.
Exit 0 when stopped (a signal, ``--max-cycles``, the scenario's end), 2 for bad input.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import structlog

from cps_controller.cli.logsetup import configure_from_config
from cps_controller.cli.signals import stop_on_signals

log = structlog.get_logger("cps_controller.arm")


def _bus_overrides(args: argparse.Namespace) -> list[str]:
    out = []
    if getattr(args, "interface", None):
        out.append(f"bus.interface={json.dumps(args.interface)}")
    if getattr(args, "channel", None):
        out.append(f"bus.channel={json.dumps(args.channel)}")
    return out


def run_arm_controller(args: argparse.Namespace, arm_path: Path) -> int:
    """``run`` with an arm file."""
    from cps_controller.config.arm import load_arm
    from cps_controller.config.safety import require_acknowledged
    from cps_controller.cycle.arm_parts import build_arm_parts
    from cps_controller.runtime.arm_service import build_arm_service
    from cps_controller.runtime.rtsetup import RealtimeSession

    loaded = load_arm(arm_path, [*args.overrides, *_bus_overrides(args)])
    for axis in loaded.axes:  # a weakened protection on any axis: exit 2, named
        require_acknowledged(axis.cfg, f"{arm_path} axis {axis.spec.name}")
    cfg = loaded.first
    configure_from_config(cfg.logging.level, cfg.logging.format, args.log_level, args.log_format)
    service = build_arm_service(build_arm_parts(loaded))
    log.info("arm_ready", arm=str(arm_path), axes=list(loaded.names),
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
        finally:
            session.release()
            service.shutdown()
    c = service.counters
    log.info("arm_stopped", reason=service.stop_reason or "max_cycles", cycles=c.cycles,
             frames_fed=c.frames_fed, frames_sent=c.frames_sent, bus_errors=c.bus_errors,
             overruns=service.executor.counters.overruns, state_changes=c.state_changes)
    return 0


def run_arm_plant(args: argparse.Namespace, scenario_path: Path) -> int:
    """``plant`` with an arm scenario."""
    from cps_controller.canio.buses import open_bus
    from cps_controller.cycle.arm_parts import build_arm_parts
    from cps_controller.runtime.build import make_executor
    from cps_controller.sim.arm.live_plant import ArmLivePlant
    from cps_controller.sim.arm.machine import build_arm_machine
    from cps_controller.sim.arm.scenario import load_arm_scenario

    scenario = load_arm_scenario(scenario_path, args.scenario_overrides)
    if args.config is not None:
        scenario = scenario.model_copy(update={"arm": args.config.resolve()})
    parts = build_arm_parts(scenario.load_arm([*args.overrides, *_bus_overrides(args)]))
    cfg = parts.loaded.first
    configure_from_config(cfg.logging.level, cfg.logging.format, args.log_level, args.log_format)
    duration_s = scenario.duration_s if args.duration is None else args.duration
    bus = open_bus(cfg.bus)
    body = ArmLivePlant(build_arm_machine(scenario, parts), parts, bus, args.wait, duration_s)
    executor = make_executor(cfg)

    log.info("plant_ready", scenario=scenario.name, axes=list(parts.names),
             interface=cfg.bus.interface, channel=cfg.bus.channel, duration_s=duration_s)
    with stop_on_signals(body.request_stop):
        try:
            executor.run(body, lambda: body.stop_reason is not None)
        finally:
            try:
                bus.shutdown()
            except Exception as err:  # a broken bus must not lose the report
                log.warning("plant_bus_shutdown_failed", error=repr(err))
    report = body.report()
    if args.report is not None:
        args.report.write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    log.info("plant_stopped", reason=body.stop_reason, **report["axes"])
    return 0
