#!/usr/bin/env python3
"""Benchmark of the control core's step alone (no CAN): median and p99 per step, JSON on stdout.

``--inputs recorded`` (default): the controller's own ``Inputs`` of lockstep runs of the
paper-parameter scenarios (compressive, tensile, inertia, sensor_fault, joystick_loss, operator),
re-derived from their CAN traffic by a fresh input port and re-stamped onto one continuous cycle
grid, repeated up to ``--steps``: consistent pressures, motion and faults, every state visited.
``--inputs synthetic``: the older generator (sinusoidal joystick, a load swinging from tensile to
compressive, the unloaded chamber at tank). Its pressures do not match the motion, so the
plausibility checks trip and part of it runs in SAFE (``states_visited`` shows how much).
The inputs are built before timing starts.

Usage: python tools/bench_core.py [--steps 100000] [--characteristic ideal|map] [--repeat 3]
       [--inputs recorded|synthetic]
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import random
import statistics
import sys
import time
from pathlib import Path
from typing import Any

from cps_controller.cli.buildinfo import build_kind
from cps_controller.config import config_from_dict
from cps_controller.core.controller import Controller
from cps_controller.core.types import Inputs
from cps_controller.cycle.core_params import core_params
from cps_controller.cycle.parts import characteristic_from_config

REPO = Path(__file__).resolve().parent.parent
TABLE_A1A: dict[str, Any] = {
    "name": "bench-table-a1a",
    "cylinder": {"piston_area_cm2": 31.0, "rod_area_cm2": 15.0, "stroke_mm": 800.0,
                 "dead_volume_a_l": 0.1, "dead_volume_b_l": 0.1},
    "valves": {"nominal_flow_l_min": 20.0, "nominal_pressure_drop_bar": 5.0,
               "opening_current_ma": 500.0, "max_current_ma": 1600.0, "response_time_ms": 100.0},
    "supply": {"supply_pressure_bar": 200.0, "tank_pressure_bar": 20.0},
    "joystick": {"max_velocity_mm_s": 200.0},
}  # fmt: skip


def make_inputs(steps: int, seed: int) -> list[Inputs]:
    rng = random.Random(seed)
    a_p, a_r, p_t = 31e-4, 15e-4, 20e5
    items = []
    for k in range(steps):
        t = k * 1.5e-3
        deflection = 100.0 * math.sin(2.0 * math.pi * t / 4.0)
        if abs(deflection) < 10.0:
            deflection = 0.0
        force = 15e3 + 25e3 * math.sin(2.0 * math.pi * t / 7.3)
        if force > p_t * (a_p - a_r):
            p_b = p_t
            p_a = (force + p_b * a_r) / a_p
        else:
            p_a = p_t
            p_b = (p_a * a_p - force) / a_r
        items.append(
            Inputs(
                cycle=k,
                time_s=t,
                deflection_percent=deflection,
                enable=True,
                joystick_age_s=(k % 7) * 1.5e-3,
                pressure_a_pa=p_a + rng.gauss(0.0, 0.3e5),
                pressure_b_pa=p_b + rng.gauss(0.0, 0.3e5),
                status_a=0,
                status_b=0,
                chamber_age_s=0.02 if k % 5000 == 4999 else 0.0,
                chamber_e2e_error=k % 20011 == 0,
                pressure_s_pa=200e5,
                pressure_t_pa=20e5,
                status_s=0,
                status_t=0,
                supply_age_s=0.004,
            )
        )
    return items


#: Recorded inputs: the paper-parameter scenarios (ideal valves), or bucket_stick (valve map).
RECORDED_SCENARIOS = {
    "ideal": ("compressive", "tensile", "inertia", "sensor_fault", "joystick_loss", "operator"),
    "map": ("bucket_stick",),
}


def recorded_inputs(characteristic: str, steps: int) -> tuple[Any, list[list[Inputs]]]:
    """(config, runs): each run's Inputs (see the module docstring), repeated to ``steps``."""
    from bench_simulate import record_inputs  # tools/ is on sys.path when run as a script
    from cps_controller.sim.runs import load_run

    runs: list[list[Inputs]] = []
    cfg: Any = None
    for name in RECORDED_SCENARIOS[characteristic]:
        scenario, cfg = load_run(name)
        runs.append(record_inputs(scenario, cfg))
    segments: list[list[Inputs]] = []
    total = 0
    while total < steps:  # each segment starts from the controller's initial state
        for run in runs:
            segment = run[: steps - total]
            segments.append(segment)
            total += len(segment)
            if total >= steps:
                break
    return cfg, segments


class _EmptyStep:
    """Baseline: the same timing loop around a step that does nothing (harness overhead)."""

    def initial_state(self) -> object:
        return None

    def step(self, state: object, item: Inputs) -> Any:
        return self

    state = None


def run_once(ctrl: Any, segments: list[list[Inputs]]) -> list[int]:
    """Step durations (ns); each segment starts from the initial state (not timed)."""
    step = ctrl.step
    clock = time.perf_counter_ns
    durations = []
    for inputs in segments:
        state = ctrl.initial_state()
        for item in inputs:
            start = clock()
            result = step(state, item)
            durations.append(clock() - start)
            state = result.state
    return durations


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--characteristic", choices=("ideal", "map"), default="ideal")
    parser.add_argument("--repeat", type=int, default=3, help="runs; the best median is kept")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--inputs", choices=("recorded", "synthetic"), default="recorded")
    args = parser.parse_args(argv)
    data = dict(TABLE_A1A)
    if args.characteristic == "map":
        data["valves"] = {**TABLE_A1A["valves"], "characteristic": "map",
                          "map_file": "valve_maps/seat_valve_fine_notch.csv"}  # fmt: skip
    if args.inputs == "recorded":
        cfg, segments = recorded_inputs(args.characteristic, args.steps)
    else:
        cfg = config_from_dict(data, "bench", REPO / "config")
        segments = [make_inputs(args.steps, args.seed)]
    ctrl = Controller(core_params(cfg), characteristic_from_config(cfg))
    runs = []
    baseline_medians = []
    states: dict[str, int] = {}
    for _ in range(max(1, args.repeat)):
        empty = sorted(run_once(_EmptyStep(), segments))
        baseline_medians.append(empty[len(empty) // 2] / 1000.0)
        durations = sorted(run_once(ctrl, segments))
        n = len(durations)
        runs.append({
            "median_us": durations[n // 2] / 1000.0,
            "p99_us": durations[min(n - 1, int(0.99 * n))] / 1000.0,
            "max_us": durations[-1] / 1000.0,
            "mean_us": statistics.fmean(durations) / 1000.0,
        })  # fmt: skip
    for inputs in segments:
        state = ctrl.initial_state()
        for item in inputs:
            result = ctrl.step(state, item)
            state = result.state
            states[result.outputs.state.name] = states.get(result.outputs.state.name, 0) + 1
    best = min(runs, key=lambda r: r["median_us"])
    print(json.dumps({
        "benchmark": "core_step",
        "steps": args.steps,
        "characteristic": args.characteristic,
        "inputs": args.inputs,
        "build": build_kind(),
        "python": sys.version.split()[0],
        "machine": platform.machine(),
        **best,
        "runs": runs,
        "baseline_empty_step_median_us": statistics.median(baseline_medians),
        "target_median_us": 15.0,
        "target_p99_us": 40.0,
        "states_visited": states,
    }, indent=2))  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
