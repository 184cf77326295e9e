#!/usr/bin/env python3
"""Benchmark: how much faster than real time `simulate` runs, with its parts side by side.

All figures come from the same process and the same run, interleaved repeat by repeat so that
machine noise hits them alike:

- ``speed_factor``: simulated_time_s / wall_time_s of the whole lockstep run (controller +
  plant + CAN encode/decode/E2E + python-can virtual bus + recording), median of the repeats;
- ``plant_step_us``: the plant alone, replaying the run's own commanded currents and loads;
- ``core_step_us``: the controller core alone, replaying the run's own ``Inputs``;
- ``bus_baseline_us``: the bare python-can virtual bus moving the same number of frames per
  cycle between two endpoints (the floor any lockstep run over that bus pays).

    .venv/bin/python tools/bench_simulate.py [--scenario compressive] [--repeats 5]

``build`` says whether the installed package is the compiled one (``CPS_COMPILE=1``, see
setup.py) or pure Python; run it under both to compare (README, "Pure Python and the compiled
build"). ``load_average`` is the 1-minute load before and after: other work on the machine shows
there.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from typing import Any

import can

from cps_controller.canio.contract import Contract
from cps_controller.canio.port import InputPort
from cps_controller.cli.buildinfo import build_kind
from cps_controller.core.controller import Controller
from cps_controller.core.types import Inputs
from cps_controller.cycle.core_params import core_params
from cps_controller.cycle.parts import characteristic_from_config
from cps_controller.sim.lockstep import run_lockstep
from cps_controller.sim.machine import build_machine
from cps_controller.sim.runs import load_run


def plant_only_us(scenario: Any, cfg: Any, currents: list[tuple[float, float, float, float]],
                  loads: list[float]) -> float:
    contract = Contract.from_config(cfg)
    machine = build_machine(scenario, cfg, contract, characteristic_from_config(cfg))
    plant = machine.plant
    period_s = cfg.cycle.period_s
    start = time.perf_counter()
    for cmd, load in zip(currents, loads, strict=True):
        plant.step(period_s, cmd, load)
    return (time.perf_counter() - start) / len(currents) * 1e6


def core_only_us(cfg: Any, inputs: list[Inputs]) -> float:
    controller = Controller(core_params(cfg), characteristic_from_config(cfg))
    state = controller.initial_state()
    step = controller.step
    start = time.perf_counter()
    for item in inputs:
        state = step(state, item).state
    return (time.perf_counter() - start) / len(inputs) * 1e6


def bus_only_us(frames: list[can.Message], cycles: int) -> float:
    a = can.Bus(interface="virtual", channel="bench-baseline", preserve_timestamps=True)
    b = can.Bus(interface="virtual", channel="bench-baseline", preserve_timestamps=True)
    try:
        start = time.perf_counter()
        for msg in frames:
            a.send(msg)
            b.recv(0)
        for _ in range(2 * cycles):  # the two draining recv(0) that find nothing, per cycle
            b.recv(0)
        return (time.perf_counter() - start) / cycles * 1e6
    finally:
        a.shutdown()
        b.shutdown()


def record_inputs(scenario: Any, cfg: Any) -> list[Inputs]:
    """The controller's Inputs of one run, re-derived from the run's frames by a fresh port."""
    result = run_lockstep(scenario, cfg)
    contract = Contract.from_config(cfg)
    port = InputPort(contract)
    period_ns = cfg.cycle.period_ns
    inputs: list[Inputs] = []
    frames = iter(result.frames)
    pending = next(frames, None)
    for k in range(len(result.series["t_s"])):
        t = k * period_ns * 1e-9
        while pending is not None and pending.timestamp <= t + 1e-9:
            port.feed(pending, t)
            pending = next(frames, None)
        inputs.append(port.snapshot(k, t))
    return inputs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="compressive")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    load_before = os.getloadavg()[0]
    scenario, cfg = load_run(args.scenario)
    first = run_lockstep(scenario, cfg)  # warm-up, and the data the part benchmarks replay
    series = first.series
    currents = list(zip(series["i_pa_ma"], series["i_at_ma"], series["i_pb_ma"],
                        series["i_bt_ma"], strict=True))
    machine = build_machine(scenario, cfg, Contract.from_config(cfg),
                            characteristic_from_config(cfg))
    loads = [machine.load_at(t) for t in series["t_s"]]
    inputs = record_inputs(scenario, cfg)
    cycles = len(series["t_s"])
    speed, wall, plant_us, core_us, bus_us = [], [], [], [], []
    for _ in range(args.repeats):
        result = run_lockstep(scenario, cfg)
        speed.append(result.summary["speed_factor"])
        wall.append(result.summary["wall_time_s"])
        plant_us.append(plant_only_us(scenario, cfg, currents, loads))
        core_us.append(core_only_us(cfg, inputs))
        bus_us.append(bus_only_us(first.frames, cycles))
    median_speed = statistics.median(speed)
    per_cycle_us = statistics.median(wall) / cycles * 1e6
    print(json.dumps({
        "benchmark": "simulate",
        "scenario": args.scenario,
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                    "platform": platform.platform()},
        "build": build_kind(),
        "load_average": [load_before, os.getloadavg()[0]],
        "repeats": args.repeats,
        "cycles": cycles,
        "simulated_time_s": first.summary["simulated_time_s"],
        "speed_factor_median": median_speed,
        "speed_factors": speed,
        "target_speed_factor": 20.0,
        "meets_target": median_speed >= 20.0,
        "lockstep_cycle_us_median": per_cycle_us,
        "plant_step_us_median": statistics.median(plant_us),
        "core_step_us_median": statistics.median(core_us),
        "bus_baseline_us_per_cycle_median": statistics.median(bus_us),
        "frames_per_cycle": len(first.frames) / cycles,
    }, indent=2))


if __name__ == "__main__":
    main()
