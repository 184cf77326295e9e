"""``cps-controller plant --scenario NAME``: the simulated machine, in real time on a live bus.

The machine's per-cycle body is :class:`cps_controller.sim.live_plant.LivePlant`; this command
builds it, runs it on the cyclic executor until the scenario's duration (or ``--duration``),
SIGTERM or SIGINT, and writes what it observed to ``--report FILE`` (JSON).
"""

from __future__ import annotations

import argparse
from dataclasses import asdict
from pathlib import Path

import structlog

from cps_controller.cli.busargs import add_bus_arguments, with_bus
from cps_controller.cli.logsetup import configure_from_config
from cps_controller.cli.signals import stop_on_signals

log = structlog.get_logger("cps_controller.plant")


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "plant", help="run the simulated machine and scripted operator on a live bus")
    parser.add_argument("--scenario", required=True,
                        help="scenario name (config/scenarios/NAME.toml) or a path")
    parser.add_argument("--config", type=Path, help="parameter file instead of the scenario's")
    parser.add_argument("--scenario-set", dest="scenario_overrides", action="append", default=[],
                        metavar="KEY=VALUE", help="override a scenario field, e.g. duration_s=70")
    add_bus_arguments(parser)
    parser.add_argument("--duration", type=float, help="run this long (s) instead of the "
                        "scenario's duration")
    parser.add_argument("--no-wait", dest="wait", action="store_false",
                        help="start scenario time at once, not at the controller's first frame")
    parser.add_argument("--rt", action="store_true",
                        help="apply the config's real-time measures (SCHED_FIFO, mlockall, ...)")
    parser.add_argument("--report", type=Path, help="write observations here (JSON) on exit")
    parser.add_argument("--sample-every", type=int, default=1,
                        help="record one sample per N cycles in the report (default 1)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from cps_controller.cli.arm_detect import arm_scenario_path

    arm_path = arm_scenario_path(args.scenario)
    if arm_path is not None:  # several axes on one pump (issue 19)
        from cps_controller.cli.arm_live import run_arm_plant

        return run_arm_plant(args, arm_path)
    from cps_controller.canio.buses import open_bus
    from cps_controller.canio.contract import Contract
    from cps_controller.cycle.parts import characteristic_from_config
    from cps_controller.runtime.build import make_executor
    from cps_controller.runtime.rtsetup import RealtimeSession
    from cps_controller.sim.live_plant import LivePlant, load_machine_config, write_report
    from cps_controller.sim.machine import build_machine
    from cps_controller.sim.scenario import find_scenario, load_scenario

    scenario = load_scenario(find_scenario(args.scenario), args.scenario_overrides)
    cfg = with_bus(load_machine_config(scenario, args.config, args.overrides),
                   args.interface, args.channel)
    configure_from_config(cfg.logging.level, cfg.logging.format, args.log_level, args.log_format)
    contract = Contract.from_config(cfg)
    machine = build_machine(scenario, cfg, contract, characteristic_from_config(cfg))
    duration_s = scenario.duration_s if args.duration is None else args.duration
    bus = open_bus(cfg.bus)
    body = LivePlant(machine, contract, bus, args.wait, duration_s, args.sample_every)
    executor = make_executor(cfg)

    log.info("plant_ready", scenario=scenario.name, interface=cfg.bus.interface,
             channel=cfg.bus.channel, duration_s=duration_s, wait=args.wait)
    session = RealtimeSession(cfg.runtime)
    with stop_on_signals(body.request_stop):
        try:
            if args.rt:
                for outcome in session.apply():
                    log.info("rt_setup", **outcome.as_fields())
            session.pause_gc()
            counters = executor.run(body, lambda: body.stop_reason is not None)
        finally:
            session.release()
            try:
                bus.shutdown()
            except Exception as err:  # a broken bus must not lose the report
                log.warning("plant_bus_shutdown_failed", error=repr(err))
    report = body.report()
    report["executor"] = asdict(counters)
    if args.report is not None:
        write_report(args.report, report)
    log.info("plant_stopped", reason=body.stop_reason, cycles=body.cycles,
             overruns=counters.overruns, missed_slots=counters.missed_slots,
             final_position_mm=round(machine.plant.position_m * 1e3, 3))
    return 0
