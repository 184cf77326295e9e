#!/usr/bin/env python3
"""Benchmark of the arm (issue #19): the controller's cycle with 3 axes against 1 axis, and the
whole ``simulate`` loop's speed against real time. Prints JSON.

    python tools/bench_arm.py --repeats 5                  # per-cycle compute, 3 axes vs 1
    python tools/bench_arm.py --repeats 5 --scenario flow_saturation
    python tools/bench_arm.py --repeats 1 --instructions   # + instructions per cycle (exact)

The frames of one lockstep run of the scenario (default ``dig_cycle``) are recorded once; each
repetition then replays them through fresh parts cycle by cycle, timing each cycle's
controller side with ``time.perf_counter_ns``: decode the cycle's frames into the ports,
snapshot, step, encode the currents. "3 axes": every axis's port, the arm controller (flow
sharing, stops, LS demand) and every axis's currents frame. "1 axis": the first axis (boom)
alone - its frames, its port, its core, its currents frame - over the same cycles; and each
other axis alone the same way (``single_axis_median_us``: the axes' cores do different work in
a cycle, so the mean single axis is the fairer "1 axis", and the sum of the three shows what the
arm adds). They run alternately, ``--repeats`` times each; the medians of the per-cycle times
and their ratios are reported, with the load average before and after (a shared machine's
timing is noisy: the ratio from the same run is the figure, not the absolute times).
``speed_factor`` is the lockstep run's simulated time over its wall time (plant included).

``--instructions`` also runs the same loops over the same cycles under valgrind's callgrind
(``--dump-before`` at ``os.getppid``, as tools/callgrind_cycle.py) and reports the
instructions and pymalloc calls per cycle from cycle ``--warm-up`` to the end: exact and
repeatable, where the wall-clock medians move with the machine's load.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]


def _load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def _cycles(frames: list[Any], period_s: float, n_cycles: int) -> list[list[Any]]:
    """The controller's received frames (the machine's: sensors, joystick) per cycle."""
    by_cycle: list[list[Any]] = [[] for _ in range(n_cycles)]
    for msg in frames:
        k = round(msg.timestamp / period_s)
        if 0 <= k < n_cycles:
            by_cycle[k].append(msg)
    return by_cycle


def _time_arm(parts: Any, cycles: list[list[Any]],
              clock: Callable[[], int] = time.perf_counter_ns) -> list[int]:
    from cps_controller.canio.ids import frame_key

    outs = [p.output_port for p in parts.axes]
    arm_inputs = parts.input_ports()
    feeders = arm_inputs.feeders
    arm = parts.controller
    states = arm.initial_states()
    period = parts.axes[0].period.s
    times = []
    for k, frames in enumerate(cycles):
        t = k * period
        start = clock()
        for msg in frames:  # one lookup per frame, as the 1-axis loop's and the service's
            feeder = feeders.get(frame_key(msg.arbitration_id, msg.is_extended_id))
            if feeder is not None:
                feeder(msg, t)
        inputs = arm_inputs.snapshot(k, t)
        result = arm.step(states, inputs)
        states = result.states
        for i, out in enumerate(result.outputs):
            outs[i].currents_frame(out, t)
        times.append(clock() - start)
    return times


def _time_one(parts: Any, cycles: list[list[Any]], index: int,
              clock: Callable[[], int] = time.perf_counter_ns) -> list[int]:
    from cps_controller.canio.ids import frame_key

    axis = parts.axes[index]
    port, out, core = axis.input_port, axis.output_port, axis.controller
    mine = {key for key, axes in parts.input_routes().items() if index in axes}
    state = core.initial_state()
    period = axis.period.s
    times = []
    for k, frames in enumerate(cycles):
        t = k * period
        start = clock()
        for msg in frames:
            if frame_key(msg.arbitration_id, msg.is_extended_id) in mine:
                port.feed(msg, t)
        result = core.step(state, port.snapshot(k, t))
        state = result.state
        out.currents_frame(result.outputs, t)
        times.append(clock() - start)
    return times


class _Marker:
    """The instruction mode's clock: ``os.getppid()`` (a callgrind dump, ``--dump-before``) at
    the start of cycle ``first`` and at the end of the last cycle, a counter otherwise; called
    twice per cycle (start, end), as the timing clock is."""

    def __init__(self, first: int, n_cycles: int) -> None:
        self.calls = 0
        self.marks = (2 * first, 2 * n_cycles - 1)

    def __call__(self) -> int:
        if self.calls in self.marks:
            os.getppid()
        self.calls += 1
        return 0


def _frames_of(plan: list[list[list[Any]]]) -> list[list[Any]]:
    import can

    return [[can.Message(arbitration_id=f[0], data=bytes.fromhex(f[1]), is_extended_id=f[2],
                         dlc=f[3], timestamp=f[4]) for f in cycle] for cycle in plan]


def _inner(plan_path: str, scenario_name: str, warm_up: int) -> int:
    """Under callgrind: the 3-axis loop, then each axis alone, each over the recorded cycles
    with a dump at the start of cycle ``warm_up`` and after the last cycle."""
    import gc

    from cps_controller.cycle.arm_parts import build_arm_parts
    from cps_controller.sim.arm.scenario import load_arm_scenario
    from cps_controller.sim.scenario import find_scenario

    loaded = load_arm_scenario(find_scenario(scenario_name)).load_arm()
    cycles = _frames_of(json.loads(Path(plan_path).read_text()))
    gc.freeze()
    gc.disable()  # as the live loop (RealtimeSession.pause_gc): no collection in a window
    _time_arm(build_arm_parts(loaded), cycles, _Marker(warm_up, len(cycles)))
    for index in range(len(loaded.axes)):
        _time_one(build_arm_parts(loaded), cycles, index, _Marker(warm_up, len(cycles)))
    return 0


def _instructions(cycles: list[list[Any]], names: tuple[str, ...], scenario_name: str,
                  warm_up: int) -> dict[str, Any]:
    """Instructions per cycle (callgrind, exact), 3 axes and each axis alone."""
    import shutil
    import subprocess
    import tempfile

    sys.path.insert(0, str(ROOT / "tools"))
    from callgrind_cycle import MARKER_FUNCTION, read_dumps

    folder = Path(tempfile.mkdtemp(prefix="bench_arm_"))
    try:
        plan = [[[m.arbitration_id, bytes(m.data).hex(), m.is_extended_id, m.dlc, m.timestamp]
                 for m in cycle] for cycle in cycles]
        (folder / "plan.json").write_text(json.dumps(plan))
        command = ["valgrind", "--tool=callgrind", f"--dump-before={MARKER_FUNCTION}",
                   "--dump-instr=no", "--dump-line=no", "--compress-strings=no",
                   f"--callgrind-out-file={folder}/callgrind.out", "--", sys.executable,
                   str(Path(__file__).resolve()), "--inner", str(folder / "plan.json"),
                   "--scenario", scenario_name, "--warm-up", str(warm_up)]
        env = {**os.environ, "PYTHONHASHSEED": "0", "PYTHONDONTWRITEBYTECODE": "1"}
        done = subprocess.run(command, env=env, capture_output=True, text=True, check=False)
        if done.returncode != 0:
            raise SystemExit(f"bench_arm: callgrind run failed ({done.returncode}):\n"
                             f"{done.stderr[-3000:]}")
        counts = read_dumps(folder)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    runs = 1 + len(names)
    # Dumps: before each run's first mark (set-up or the previous run's tail), its window.
    if len(counts) != 2 * runs + 1:
        raise SystemExit(f"bench_arm: {len(counts)} callgrind dumps, expected {2 * runs + 1}")
    window = len(cycles) - warm_up
    per_cycle = [counts[2 * i + 1][0] / window for i in range(runs)]
    allocs = [counts[2 * i + 1][1] / window for i in range(runs)]
    three, singles = per_cycle[0], per_cycle[1:]
    return {
        "window_cycles": window,
        "ir_per_cycle": {"3_axes": round(three), **{n: round(x) for n, x in
                                                     zip(names, singles, strict=True)}},
        "pymalloc_calls_per_cycle": {"3_axes": round(allocs[0], 1), **{
            n: round(x, 1) for n, x in zip(names, allocs[1:], strict=True)}},
        "ir_ratio_3_to_1": round(three / singles[0], 3),
        "ir_ratio_3_to_mean_single": round(three / statistics.fmean(singles), 3),
        "ir_ratio_3_to_sum_of_singles": round(three / sum(singles), 3),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="dig_cycle")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--instructions", action="store_true",
                        help="also count instructions per cycle under valgrind's callgrind "
                             "(exact; a few minutes)")
    parser.add_argument("--warm-up", type=int, default=1000,
                        help="cycles before the counted window (--instructions)")
    parser.add_argument("--inner", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.inner:
        return _inner(args.inner, args.scenario, args.warm_up)
    from cps_controller.canio.ids import frame_key
    from cps_controller.cycle.arm_parts import build_arm_parts
    from cps_controller.sim.arm.lockstep import run_arm
    from cps_controller.sim.arm.scenario import load_arm_scenario
    from cps_controller.sim.scenario import find_scenario

    load_before = _load()
    scenario = load_arm_scenario(find_scenario(args.scenario))
    loaded = scenario.load_arm()
    started = time.perf_counter()
    result = run_arm(scenario, build_arm_parts(loaded))
    loop_s = time.perf_counter() - started
    simulated_s = result.n_cycles * result.period_s
    inbound = {frame_key(m.arbitration_id, m.is_extended_id) for m in result.frames}
    inbound -= result.parts.own_keys()
    cycles = _cycles([m for m in result.frames
                      if frame_key(m.arbitration_id, m.is_extended_id) in inbound],
                     result.period_s, result.n_cycles)
    counted = (_instructions(cycles, loaded.names, scenario.name, args.warm_up)
               if args.instructions else None)
    three: list[float] = []
    singles: list[list[float]] = [[] for _ in loaded.axes]
    for _ in range(args.repeats):
        three.append(statistics.median(_time_arm(build_arm_parts(loaded), cycles)))
        for index, runs in enumerate(singles):
            runs.append(statistics.median(_time_one(build_arm_parts(loaded), cycles, index)))
    one = singles[0]
    three_us = statistics.median(three) / 1e3
    one_us = statistics.median(one) / 1e3
    single_us = [statistics.median(runs) / 1e3 for runs in singles]
    mean_single_us = statistics.fmean(single_us)
    compiled = not str(sys.modules["cps_controller.core.controller"].__file__).endswith(".py")
    print(json.dumps({
        "scenario": scenario.name,
        "build": "compiled" if compiled else "pure",
        "cycles": result.n_cycles,
        "repeats": args.repeats,
        "cycle_median_us": {"3_axes": round(three_us, 2), "1_axis": round(one_us, 2)},
        "cycle_medians_per_repeat_us": {"3_axes": [round(x / 1e3, 2) for x in three],
                                        "1_axis": [round(x / 1e3, 2) for x in one]},
        "ratio_3_to_1": round(three_us / one_us, 3),
        "single_axis_median_us": dict(zip(loaded.names, [round(x, 2) for x in single_us],
                                          strict=True)),
        "ratio_3_to_mean_single": round(three_us / mean_single_us, 3),
        "ratio_3_to_sum_of_singles": round(three_us / sum(single_us), 3),
        "lockstep_loop_s": round(loop_s, 3),
        "simulated_s": round(simulated_s, 3),
        "speed_factor": round(simulated_s / loop_s, 2),
        "instructions": counted,
        "load_average_before_after": [load_before, _load()],
        "python": sys.version.split()[0],
    }, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
