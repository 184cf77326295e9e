#!/usr/bin/env python3
"""Soak: a long lockstep run of random operator commands and loads with random faults.

Usage::

    .venv/bin/python tools/soak.py [--cycles 1000000] [--seed 7] [--fault-every-s 2.0]
                                   [--trace-cycles 50000] [--out soak.json]

1,000,000 cycles of 1.5 ms are 25 min of simulated time. The operator commands a new velocity
(-250..250 mm/s, or a pause) every 0.3-3 s with a ramp; the external load changes every
0.5-5 s (-15..40 kN); a random fault from every family (sensor, dropout, E2E, joystick, send
error, stuck poppet, supply collapse) starts on average every ``--fault-every-s`` and lasts
10 ms..0.5 s, so the drive recovers between faults. Checked: zero invariant violations (every
cycle), memory flat (RSS and tracemalloc growth after warm-up), time and counters without
overflow or drift. Prints one JSON object (and writes it with --out); exit 1 if a check fails.

Memory is watched three ways: RSS and ``sys.getallocatedblocks()`` (free to read) at ten
checkpoints over the whole run, compared with the first after warm-up; and tracemalloc over a
window of ``--trace-cycles`` cycles in the middle of the run (tracemalloc slows this loop about
thirty-fold, so it cannot watch a million cycles): what the window allocated and still holds
at its end must stay under a bound.
Not a test: tests/test_reliability_soak.py runs a short version.
"""

from __future__ import annotations

import argparse
import bisect
import gc
import json
import math
import random
import sys
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path
from typing import Any

from cps_controller.cli.progress import ProgressBar
from cps_controller.core.types import FaultFlag
from cps_controller.sim.lockstep import Lockstep
from cps_controller.sim.runs import load_run

MM_S = 1e-3
KN = 1e3
#: Growth allowed after warm-up: the run keeps a few capped lists (events, transitions, the
#: checker's examples), which may fill up after the warm-up; a leak of one block per cycle
#: would exceed these within a tenth of a million-cycle run.
MAX_TRACEMALLOC_GROWTH_BYTES = 4 * 1024 * 1024
MAX_RSS_GROWTH_BYTES = 16 * 1024 * 1024
MAX_BLOCK_GROWTH = 50_000
CHECKPOINTS = 10


class StepProfile:
    """Piecewise-linear signal over sorted breakpoints, O(log n) to evaluate (SI in, SI out)."""

    def __init__(self, times_s: list[float], values: list[float], ramps_s: list[float]) -> None:
        self.times_s = times_s
        self.values = values
        self.ramps_s = ramps_s

    def __call__(self, time_s: float) -> float:
        i = bisect.bisect_right(self.times_s, time_s) - 1
        if i < 0:
            return 0.0
        start = self.values[i - 1] if i > 0 else 0.0
        ramp = self.ramps_s[i]
        if ramp <= 0.0 or time_s >= self.times_s[i] + ramp:
            return self.values[i]
        return start + (self.values[i] - start) * (time_s - self.times_s[i]) / ramp


def random_profile(rng: random.Random, duration_s: float, dwell_s: tuple[float, float],
                   draw: Callable[[], float], ramp_s: tuple[float, float]) -> StepProfile:
    times, values, ramps = [], [], []
    t = rng.uniform(0.2, 1.0)
    while t < duration_s:
        times.append(t)
        values.append(draw())
        ramps.append(rng.uniform(*ramp_s))
        t += rng.uniform(*dwell_s)
    return StepProfile(times, values, ramps)


SENSOR_FAULTS = ("stuck", "drift={:.0f}bar/s", "spikes={:.0f}bar", "out_of_range",
                 "status_error", "not_available")


def random_fault(rng: random.Random, start_s: float) -> str:
    """One time-bounded fault spec of a random family, starting at ``start_s``."""
    duration = f"+{rng.uniform(0.01, 0.5):.3f}"
    at = f"@{start_s:.4f}{duration}"
    family = rng.choice(["sensor", "sensor", "drop", "e2e", "e2e", "joystick", "send_error",
                         "valve", "supply"])
    if family == "sensor":
        sensor = rng.choice(["chamber_a", "chamber_b", "supply"])
        pattern = rng.choice(SENSOR_FAULTS)
        mode = pattern.format(rng.uniform(-300, 300) if pattern.startswith("drift")
                              else rng.uniform(10, 300))
        return f"{sensor}:{mode}{at}"
    if family == "drop":
        return f"drop:{rng.choice(['joystick', 'chamber', 'supply', 'currents', 'position'])}{at}"
    if family == "e2e":
        group = rng.choice(["joystick", "chamber", "supply", "currents"])
        mode = rng.choice(["bad_crc", "repeat", f"skip={rng.randint(1, 15)}"])
        return f"e2e:{group}:{mode}{at}"
    if family == "joystick":
        return f"drop:joystick{at}"
    if family == "send_error":
        return f"send_error:{rng.choice(['currents', 'status'])}{at}"
    if family == "valve":
        return f"valve:{rng.choice(['PA', 'AT', 'PB', 'BT'])}:" \
               f"{rng.choice(['stuck_open', 'stuck_closed'])}{at}"
    return f"supply_collapse={rng.uniform(30, 150):.0f}bar{at}"


def rss_bytes() -> int:
    """Resident set size now (Linux /proc), 0 where unavailable."""
    try:
        pages = int(Path("/proc/self/statm").read_text().split()[1])
    except (OSError, ValueError, IndexError):
        return 0
    import os

    return pages * os.sysconf("SC_PAGE_SIZE")


def soak(cycles: int, seed: int, fault_every_s: float, *, trace_cycles: int = 50_000,
         clock: Callable[[], float] = time.perf_counter,
         progress: Callable[[float], None] | None = None) -> dict[str, Any]:
    """Run the soak and return its report (JSON-ready); ``report["ok"]`` is the verdict.

    ``progress`` (if given) gets the fraction of cycles done, every PROGRESS_EVERY cycles.
    """
    rng = random.Random(seed)
    _probe, cfg = load_run("joystick_loss", ["scenario.events=[]"])
    duration_s = cycles * cfg.cycle.period_s
    faults: list[str] = []
    t = rng.expovariate(1.0 / fault_every_s)
    while t < duration_s - 0.5:
        faults.append(random_fault(rng, t))
        t += rng.expovariate(1.0 / fault_every_s)
    scenario, cfg = load_run("joystick_loss", ["scenario.events=[]",
                                               f"scenario.duration_s={duration_s}"])
    run = Lockstep(scenario, cfg, faults=faults, record_frames=False, record_series=False,
                   meter_energy=False)
    velocity = random_profile(
        rng, duration_s, (0.3, 3.0),
        lambda: 0.0 if rng.random() < 0.2 else rng.uniform(-250, 250) * MM_S, (0.0, 0.4))
    load = random_profile(rng, duration_s, (0.5, 5.0), lambda: rng.uniform(-15, 40) * KN,
                          (0.0, 1.0))
    machine = run.machine
    operator: Any = machine.operator
    operator.velocity_at = velocity  # the scripted operator's command, O(log n) per call
    machine.node.load_at = load
    warmup = max(1, cycles // CHECKPOINTS)
    trace_cycles = max(0, min(trace_cycles, cycles - warmup - 1))
    trace_from = max(warmup, cycles // 2 - trace_cycles // 2)
    trace_to = trace_from + trace_cycles
    memory: list[dict[str, float]] = []
    state_cycles: dict[str, int] = {}
    fault_union = 0
    min_position_mm, max_position_mm = math.inf, -math.inf
    wall_start = clock()
    rss_start = blocks_start = 0
    traced_growth = 0
    try:
        for k in range(cycles):
            if trace_cycles and k == trace_from:
                gc.collect()
                tracemalloc.start()
            elif trace_cycles and k == trace_to:
                gc.collect()
                traced_growth = tracemalloc.get_traced_memory()[0]
                tracemalloc.stop()
            if progress is not None and k % PROGRESS_EVERY == 0:
                progress(k / cycles)
            outputs = run.step()
            name = outputs.state.name
            state_cycles[name] = state_cycles.get(name, 0) + 1
            fault_union |= outputs.fault_flags
            x_mm = machine.plant.position_m * 1e3
            min_position_mm = min(min_position_mm, x_mm)
            max_position_mm = max(max_position_mm, x_mm)
            if (k + 1) % warmup == 0 or k + 1 == cycles:
                gc.collect()
                if k + 1 == warmup:
                    rss_start = rss_bytes()
                    blocks_start = sys.getallocatedblocks()
                memory.append({
                    "cycle": k + 1,
                    "rss_mib": round(rss_bytes() / 2**20, 3),
                    "allocated_blocks": sys.getallocatedblocks(),
                    "wall_s": round(clock() - wall_start, 3),
                })
        run.check_counters()
    finally:
        if tracemalloc.is_tracing():
            tracemalloc.stop()
        run.close()
    wall_s = clock() - wall_start
    gc.collect()
    rss_growth = rss_bytes() - rss_start
    block_growth = sys.getallocatedblocks() - blocks_start
    t_last = (cycles - 1) * cfg.cycle.period_ns * 1e-9
    rx = run.in_port.counters.as_dict()
    checks = {
        "zero_invariant_violations": run.checker.violation_count == 0,
        "tracemalloc_growth_bounded": traced_growth <= MAX_TRACEMALLOC_GROWTH_BYTES,
        "rss_growth_bounded": rss_growth <= MAX_RSS_GROWTH_BYTES,
        "allocated_blocks_bounded": block_growth <= MAX_BLOCK_GROWTH,
        "time_grid_exact": abs(t_last - (cycles - 1) * cfg.cycle.period_s) < 1e-9 * max(1, t_last),
        "cycles_complete": run.cycle == cycles,
        "counters_non_negative": all(v >= 0 for v in rx.values()),
    }
    return {
        "ok": all(checks.values()),
        "checks": checks,
        "cycles": run.cycle,
        "simulated_s": cycles * cfg.cycle.period_s,
        "wall_s": wall_s,
        "speed_factor": cycles * cfg.cycle.period_s / wall_s if wall_s > 0 else math.inf,
        "seed": seed,
        "faults_injected": len(faults),
        "fault_families": _families(faults),
        "invariant_violations": run.checker.violation_count,
        "invariant_by_rule": run.checker.by_rule,
        "invariant_examples": run.checker.examples[:5],
        "bus_errors": run.bus_errors,
        "bus_down_cycles": run.bus_down_cycles,
        "bus_faults": {k: dict(v) for k, v in vars_of(run.bus_faults.counters).items()},
        "controller_rx": rx,
        "plant_driver_timeout_cycles": machine.node.counters.driver_timeout_cycles,
        "plant_currents_rejected": machine.node.counters.currents_rejected,
        "state_cycles": state_cycles,
        "transitions": run.transition_count,
        "faults_seen": [f.name for f in FaultFlag if f.value and fault_union & f.value],
        "position_range_mm": [min_position_mm, max_position_mm],
        "cavitation_events": machine.plant.cavitation_events,
        "last_time_s": t_last,
        "memory": memory,
        "tracemalloc_window_cycles": [trace_from, trace_to],
        "tracemalloc_growth_bytes": traced_growth,
        "rss_growth_bytes": rss_growth,
        "allocated_block_growth": block_growth,
        "python": sys.version.split()[0],
    }


def vars_of(counters: Any) -> dict[str, dict[str, int]]:
    return {"dropped": counters.dropped, "corrupted": counters.corrupted,
            "send_failed": counters.send_failed}


def _families(faults: list[str]) -> dict[str, int]:
    counts: dict[str, int] = {}
    for spec in faults:
        head = spec.split("@")[0]
        key = head.split(":")[0].split("=")[0]
        if key in ("chamber_a", "chamber_b", "supply"):
            key = "sensor:" + head.split(":")[1].split("=")[0]
        elif key in ("e2e", "valve"):
            key = key + ":" + head.split(":")[2].split("=")[0]
        counts[key] = counts.get(key, 0) + 1
    return dict(sorted(counts.items()))


#: How often (cycles) the soak reports its progress: cheap against ~100 us per cycle.
PROGRESS_EVERY = 1000


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cycles", type=int, default=1_000_000)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--fault-every-s", type=float, default=2.0,
                        help="mean interval between fault starts (s of simulated time)")
    parser.add_argument("--trace-cycles", type=int, default=50_000,
                        help="cycles watched by tracemalloc mid-run (0: none)")
    parser.add_argument("--out", type=Path, help="also write the JSON report here")
    args = parser.parse_args(argv)
    bar = ProgressBar(1.0, f"soak {args.cycles} cycles")  # on a terminal (stderr) only
    report = soak(args.cycles, args.seed, args.fault_every_s, trace_cycles=args.trace_cycles,
                  progress=bar.update)
    bar.close()
    text = json.dumps(report, indent=2, default=str)
    print(text)
    if args.out is not None:
        args.out.write_text(text + "\n", encoding="utf-8")
    return 0 if report["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
