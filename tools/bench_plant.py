#!/usr/bin/env python3
"""Benchmark: cost of one plant step (1.5 ms cycle) in pure Python, printed as JSON.

Runs the paper's Table A1a plant (ideal valves) over a Fig. 4-like current sequence, and the
bucket stick (measured map if loadable, else ideal) for comparison; reports the median of
several repeats in microseconds per step and the real-time factor of the plant alone.

    .venv/bin/python tools/bench_plant.py [--repeats 5] [--seconds 4]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

from cps_controller.config import CpsConfig, load_config
from cps_controller.errors import CpsError
from cps_controller.hydraulics.valve_map import IdealValve, ValveCharacteristicModel
from cps_controller.plant.model import Plant
from cps_controller.plant.params import plant_params
from cps_controller.plant.valves import Currents

ROOT = Path(__file__).resolve().parents[1]

SEQUENCE: list[tuple[float, Currents]] = [
    (0.0, (0.0, 0.0, 0.0, 0.0)),
    (0.3, (750.0, 0.0, 1600.0, 0.0)),
    (1.2, (750.0, 0.0, 0.0, 1600.0)),
    (2.0, (0.0, 0.0, 0.0, 0.0)),
    (2.3, (0.0, 700.0, 0.0, 1600.0)),
    (3.2, (0.0, 1600.0, 750.0, 0.0)),
]


def characteristic(cfg: CpsConfig) -> tuple[ValveCharacteristicModel, str]:
    try:
        from cps_controller.cycle.parts import characteristic_from_config

        return characteristic_from_config(cfg), str(cfg.valves.characteristic)
    except (ImportError, CpsError):  # no map support yet: fall back to the ideal law
        v = cfg.valves
        ideal = IdealValve(
            v.nominal_flow_m3_s, v.nominal_pressure_drop_pa, v.opening_current_ma,
            v.max_current_ma,
        )
        return ideal, "ideal"


def run(cfg: CpsConfig, seconds: float) -> tuple[float, str]:
    ch, kind = characteristic(cfg)
    plant = Plant(plant_params(cfg), ch, position_m=0.1)
    dt = cfg.cycle.period_s
    steps = round(seconds / dt)
    # Precompute commands so the timing holds the plant step alone.
    commands = []
    for k in range(steps):
        t = k * dt
        c = SEQUENCE[0][1]
        for start, value in SEQUENCE:
            if t >= start:
                c = value
        commands.append(c)
    step = plant.step
    t0 = time.perf_counter()
    for c in commands:
        step(dt, c, 20e3)
    return (time.perf_counter() - t0) / steps, kind


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seconds", type=float, default=4.0, help="simulated seconds per run")
    args = parser.parse_args()
    result: dict[str, object] = {"benchmark": "plant_step", "repeats": args.repeats}
    for name in ("paper_simulation", "bucket_stick"):
        cfg = load_config(ROOT / "config" / f"{name}.toml")
        costs = []
        kind = ""
        for _ in range(args.repeats):
            cost, kind = run(cfg, args.seconds)
            costs.append(cost)
        median = statistics.median(costs)
        assert cfg.plant is not None
        result[name] = {
            "characteristic": kind,
            "substeps": cfg.plant.integration_substeps,
            "step_us_median": round(median * 1e6, 2),
            "step_us_min": round(min(costs) * 1e6, 2),
            "realtime_factor_plant_only": round(cfg.cycle.period_s / median, 1),
        }
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
