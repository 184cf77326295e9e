#!/usr/bin/env python3
"""How much slower the controller's cycle runs paced than back to back (cold caches).

The real service's cycle body (drain, decode, step, encode, send) over the machine-side frames
of a lockstep run, fed one recorded cycle at a time, in four modes, one after another:

- ``back_to_back``: cycle after cycle, nothing in between (the caches stay warm);
- ``spin_gap``: a busy-wait of ``--gap-us`` between cycles (the CPU stays ours);
- ``sleep_gap``: a sleep of ``--gap-us`` between cycles (as the live loop does);
- ``sleep_gap_warm_up``: the sleep, then the service's warm-up right before the cycle.

No real-time set-up, no other loop: this isolates what the time between cycles does to the
cycle itself. Prints one JSON document (median and p99 per mode and phase, µs). Usage::

    .venv/bin/python tools/bench_cycle_cache.py [--cycles 4000] [--gap-us 1400]

Not a test: the numbers depend on the host (BENCHMARKS.md records them with this command).
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tools"))

MODES = ("back_to_back", "spin_gap", "sleep_gap", "sleep_gap_warm_up")


class CycleFeed:
    """A bus that hands out one recorded cycle's frames, then None; drops what is sent."""

    def __init__(self) -> None:
        self.frames: list[Any] = []
        self.index = 0

    def load(self, frames: list[Any]) -> None:
        self.frames = frames
        self.index = 0

    def recv(self, timeout: float | None = None) -> Any:
        if self.index < len(self.frames):
            self.index += 1
            return self.frames[self.index - 1]
        return None

    def send(self, msg: Any, timeout: float | None = None) -> None:
        pass

    def shutdown(self) -> None:
        pass


def recorded_cycles(scenario: str, cycles: int, period_s: float) -> list[list[Any]]:
    """The machine-side frames of a lockstep run, grouped by the cycle they arrive in."""
    from bench_timing import BENCH_SET
    from cps_controller.canio.contract import OUTPUT_GROUPS, Contract
    from cps_controller.sim.lockstep import run_lockstep
    from cps_controller.sim.runs import load_run

    run_scenario, cfg = load_run(scenario, [f"scenario.duration_s={cycles * period_s + 1.0}",
                                            *BENCH_SET])
    result = run_lockstep(run_scenario, cfg)
    contract = Contract.from_config(cfg)
    own = {contract.message(group).frame_id for group in OUTPUT_GROUPS}
    per_cycle: list[list[Any]] = [[] for _ in range(cycles)]
    start = result.frames[0].timestamp if result.frames else 0.0
    for frame in result.frames:
        index = int((frame.timestamp - start) / period_s)
        if frame.arbitration_id not in own and index < cycles:
            per_cycle[index].append(frame)
    return per_cycle


def run_mode(mode: str, per_cycle: list[list[Any]], gap_ns: int, scenario: str) -> dict[str, Any]:
    from bench_timing import BENCH_SET
    from cps_controller.config import load_config
    from cps_controller.runtime.build import build_service
    from cps_controller.runtime.stats import PHASES, summarise_ns
    from cps_controller.sim.scenario import find_scenario, load_scenario

    config = load_scenario(find_scenario(scenario)).config_path
    cfg = load_config(config, BENCH_SET)
    feed = CycleFeed()
    service = build_service(cfg, bus=feed, environ={})
    tick = service.executor.tick
    phase_ns = service.executor.stats.phase_ns
    period_ns = cfg.cycle.period_ns
    samples = np.zeros((1 + len(PHASES), len(per_cycle)), dtype=np.int64)
    now = time.monotonic_ns
    service.executor.origin_ns = now()  # the port's ages count from the start of this mode
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        for slot, frames in enumerate(per_cycle):
            if mode == "spin_gap":
                until = now() + gap_ns
                while now() < until:
                    pass
            elif mode in ("sleep_gap", "sleep_gap_warm_up"):
                time.sleep(gap_ns * 1e-9)
                if mode == "sleep_gap_warm_up" and slot:
                    service._warm_up(slot, now() + period_ns)
            feed.load(frames)
            tick.slot = slot
            tick.time_s = slot * period_ns * 1e-9
            start = tick.start_ns = now()
            service._cycle(tick)
            samples[0, slot] = now() - start
            samples[1:, slot] = phase_ns
    finally:
        gc.enable()
        gc.unfreeze()
    names = ("compute", *PHASES)
    return {name: summarise_ns(samples[index][1:], (("median", 0.5), ("p99", 0.99)))
            for index, name in enumerate(names)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=4000)
    parser.add_argument("--gap-us", type=float, default=1400.0,
                        help="time between cycles in the gap modes, µs")
    parser.add_argument("--scenario", default="bucket_stick")
    parser.add_argument("--out", type=Path, help="also write the JSON here")
    args = parser.parse_args()
    from cps_controller.cli.buildinfo import build_kind
    from cps_controller.cli.logsetup import configure_logging

    configure_logging("warning", "json")  # core events to stderr: stdout carries the JSON

    load_before = os.getloadavg()[0]
    per_cycle = recorded_cycles(args.scenario, args.cycles, 0.0015)
    gap_ns = round(args.gap_us * 1e3)
    result: dict[str, Any] = {
        "command": " ".join(["tools/bench_cycle_cache.py", *sys.argv[1:]]),
        "build": build_kind(),
        "host": {"cpus": os.cpu_count(), "kernel": os.uname().release},
        "cycles": args.cycles,
        "gap_us": args.gap_us,
        "modes_us": {mode: run_mode(mode, per_cycle, gap_ns, args.scenario) for mode in MODES},
    }
    baseline = result["modes_us"]["back_to_back"]["compute"]["median"]
    result["median_vs_back_to_back"] = {
        mode: round(summary["compute"]["median"] / baseline, 2) if baseline else None
        for mode, summary in result["modes_us"].items()}
    result["load_average"] = [load_before, os.getloadavg()[0]]
    text = json.dumps(result, indent=2)
    print(text)
    if args.out is not None:
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
