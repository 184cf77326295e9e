#!/usr/bin/env python3
"""Timing benchmark of the live loop, side by side with an empty loop and cyclictest.

Runs, at the same time and for the same number of 1.5 ms periods (default 60 s):

1. the controller (``cps-controller run``) on a ``cps-controller hub`` bus, fed by the plant
   (``cps-controller plant``) in another process, with its configured real-time measures;
2. an empty loop: the same executor, clock, spin margin and real-time set-up, doing nothing;
3. ``cyclictest`` (Debian rt-tests) at the same period and SCHED_FIFO priority, if installed.

Lateness is wake-up minus deadline. Missed deadlines are wake-ups later than one period
(comparable with cyclictest's latency > interval). Two figures say how much of the tail the
host caused: ``host.cpu_shares_during_run`` (per CPU, from /proc/stat: idle, irq, softirq and
the hypervisor's steal) and, with ``--source recorded``, ``compute_by_frames_drained`` (the
compute of cycles that drained a normal number of frames, apart from the cycles that drained a
backlog after a stall). Prints one JSON document (and writes it with ``--out``). Usage::

    .venv/bin/python tools/bench_timing.py [--duration 60] [--scenario bucket_stick]

Not a test: the numbers depend on the host (BENCHMARKS.md records them with this command).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

REPO = Path(__file__).resolve().parents[1]
QUANTILES = (("median", 0.5), ("p99", 0.99), ("p99.9", 0.999))
# As in tests/test_bench_processes.py: input time-outs long enough that a VM stall of the plant
# process does not look like a sensor fault, so the controller really controls all along, and
# no plausibility checks (a plant stall longer than its driver timeout really stops the rod,
# which the motion check rightly reports by going SAFE).
BENCH_SET = [
    "timeouts.chamber_pressures_ms=1000", "timeouts.joystick_ms=1000",
    "runtime.safe_after_overruns=1000", "faults.plausibility_checks=false",
    # a VM stall is otherwise a stall fault (SAFE, restart interlock)
    "runtime.stall_ms=1000",
    # each of these weakens a protection (config/safety.py): acknowledged, as run requires
    'unsafe.acknowledge=["timeouts.chamber_pressures_ms", "timeouts.joystick_ms", '
    '"runtime.safe_after_overruns", "faults.plausibility_checks", "runtime.stall_ms"]',
]
#: A cycle's frames when nothing is late: chamber and position every cycle, joystick and
#: supply every 10 ms (one cycle may catch both); more means a backlog after a stall.
NORMAL_FRAMES_PER_CYCLE = 4
HISTOGRAM_US = 200_000  # cyclictest buckets (1 us each) up to 200 ms: VM stalls fit


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


def cli() -> list[str]:
    return [sys.executable, "-m", "cps_controller", "--log-format", "json"]


def lateness_summary(lateness_ns: npt.NDArray[np.int64], period_ns: int,
                     tolerance_ns: int) -> dict[str, Any]:
    from cps_controller.runtime.stats import summarise_ns

    summary: dict[str, Any] = summarise_ns(lateness_ns, QUANTILES)
    summary["samples"] = int(lateness_ns.size)
    summary["missed_deadlines"] = int(np.count_nonzero(lateness_ns > period_ns))
    summary["late_beyond_tolerance"] = int(np.count_nonzero(lateness_ns > tolerance_ns))
    return summary


def run_empty_loop(config: Path, cycles: int, dump: Path) -> int:
    """The baseline: same executor, clock and real-time set-up, an empty body."""
    from cps_controller.config import load_config
    from cps_controller.runtime.build import LoopSettings, make_executor
    from cps_controller.runtime.rtsetup import RealtimeSession
    from cps_controller.runtime.stats import CHANNELS

    cfg = load_config(config, [f"runtime.stats_interval_s={cycles * 0.0015 * 2 + 10}"])
    settings = LoopSettings.from_config(cfg)
    executor = make_executor(cfg)
    session = RealtimeSession(cfg.runtime)
    outcomes = [o.as_fields() for o in session.apply()]
    session.pause_gc()
    try:
        executor.run(lambda tick: None, lambda: False, max_cycles=cycles)
    finally:
        session.release()
    np.save(dump, np.stack([executor.stats.channel(name) for name in CHANNELS]))
    print(json.dumps({"rt_setup": outcomes, "period_ns": settings.period_ns}))
    return 0


class RecordedStream:
    """A bus that hands out a lockstep run's machine-side frames at their recorded times.

    In-process and thread-free: ``recv(0)`` returns the next frame whose time (relative to the
    first ``recv``) has come on the monotonic clock, else None; ``send`` counts and drops. It
    isolates the controller's own compute (drain bookkeeping, decode, step, encode) from a
    transport: no WebSocket, no other process competing for the GIL or the CPU.
    """

    def __init__(self, frames: list[Any], drain_cap: int, cycles: int) -> None:
        self._due_ns = [round(f.timestamp * 1e9) for f in frames]
        self._frames = frames
        self._next = 0
        self._origin_ns: int | None = None
        self.sent = 0
        # Frames handed out per drain (one drain per cycle): recv until None or the cap, as
        # the service's drain does. A cycle after a stall drains the backlog. Preallocated,
        # so that no list grows inside the measured drain.
        self._drained = [0] * (cycles + 1)
        self._drains = 0
        self._drain_cap = drain_cap
        self._in_drain = 0

    @property
    def drained(self) -> list[int]:
        """Frames per drain so far, one entry per cycle."""
        return self._drained[:self._drains]

    def _end_drain(self) -> None:
        if self._drains < len(self._drained):
            self._drained[self._drains] = self._in_drain
            self._drains += 1
        self._in_drain = 0

    def recv(self, timeout: float | None = None) -> Any:
        now = time.monotonic_ns()
        if self._origin_ns is None:
            self._origin_ns = now
        i = self._next
        if i < len(self._frames) and self._due_ns[i] <= now - self._origin_ns:
            self._next = i + 1
            self._in_drain += 1
            if self._in_drain == self._drain_cap:
                self._end_drain()
            return self._frames[i]
        self._end_drain()
        return None

    def send(self, msg: Any, timeout: float | None = None) -> None:
        self.sent += 1

    def shutdown(self) -> None:
        pass


def record_stream(scenario_name: str, cycles: int, path: Path) -> None:
    """Write the machine-side frames of a lockstep run of ``cycles`` cycles to a BLF."""
    import can

    from cps_controller.canio.contract import OUTPUT_GROUPS, Contract
    from cps_controller.sim.lockstep import run_lockstep
    from cps_controller.sim.runs import load_run

    duration_s = cycles * 0.0015 + 2.0
    scenario, cfg = load_run(scenario_name, [
        f"scenario.duration_s={duration_s}", f"scenario.trajectory.stop_s={duration_s - 1}",
        *BENCH_SET])
    result = run_lockstep(scenario, cfg)
    contract = Contract.from_config(cfg)
    own = {contract.message(g).frame_id for g in OUTPUT_GROUPS}
    with can.BLFWriter(path) as writer:
        for frame in result.frames:
            if frame.arbitration_id not in own:
                writer.on_message_received(frame)


def run_recorded_controller(config: Path, stream_path: Path, cycles: int, dump: Path,
                            extra_set: list[str]) -> int:
    """The controller's real service loop fed by a recorded stream (see RecordedStream)."""
    import can

    from cps_controller.cli.commands.run import dump_timing
    from cps_controller.config import load_config
    from cps_controller.runtime.build import build_service
    from cps_controller.runtime.rtsetup import RealtimeSession
    from cps_controller.runtime.service import ServiceTiming

    cfg = load_config(config, [f"runtime.stats_interval_s={cycles * 0.0015 * 2 + 10}",
                               *BENCH_SET, *extra_set])
    with can.BLFReader(stream_path) as reader:
        stream = RecordedStream(list(reader), ServiceTiming().max_frames_per_cycle, cycles)
    service = build_service(cfg, bus=stream)
    session = RealtimeSession(cfg.runtime)
    outcomes = [o.as_fields() for o in session.apply()]
    session.pause_gc()
    try:
        service.run(max_cycles=cycles)
    finally:
        session.release()
    dump_timing(dump, service.executor.stats)
    np.save(frames_dump_path(dump), np.array(stream.drained, dtype=np.int64))
    print(json.dumps({"rt_setup": outcomes, "frames_fed": stream._next, "sent": stream.sent}))
    return 0


def cpu_times() -> dict[str, list[int]]:
    """Per-CPU times from /proc/stat (USER_HZ ticks), empty where there is none."""
    try:
        lines = Path("/proc/stat").read_text().splitlines()
    except OSError:
        return {}
    return {fields[0]: [int(v) for v in fields[1:9]] for fields in map(str.split, lines)
            if fields and re.fullmatch(r"cpu\d+", fields[0])}


def cpu_share_delta(before: dict[str, list[int]], after: dict[str, list[int]]) -> dict[str, Any]:
    """What each CPU did during the run, as shares of its time: the guest's idle, irq and
    softirq, and the hypervisor's steal (time this vCPU wanted to run and the host ran
    something else). Coarse (tick-sampled), but measured over the same run."""
    shares: dict[str, Any] = {}
    for cpu, end in after.items():
        start = before.get(cpu)
        if start is None:
            continue
        delta = [b - a for a, b in zip(start, end, strict=True)]
        total = sum(delta) or 1
        shares[cpu] = {name: round(delta[index] / total, 4) for index, name in
                       ((3, "idle"), (5, "irq"), (6, "softirq"), (7, "steal"))}
    return shares


def frames_dump_path(dump: Path) -> Path:
    return dump.with_name(dump.stem + "_frames.npy")


def compute_by_frames(compute_ns: npt.NDArray[np.int64],
                      drained: npt.NDArray[np.int64]) -> dict[str, Any]:
    """Compute time of the cycles that drained a normal number of frames, apart from those
    that drained a backlog (the cycle after a stall feeds every frame that arrived in it)."""
    from cps_controller.runtime.stats import summarise_ns

    if drained.size != compute_ns.size:
        return {"error": f"{drained.size} drains for {compute_ns.size} cycles: not aligned"}
    normal = drained <= NORMAL_FRAMES_PER_CYCLE
    result: dict[str, Any] = {"normal_max_frames": NORMAL_FRAMES_PER_CYCLE,
                              "frames_median": float(np.median(drained)),
                              "frames_max": int(drained.max(initial=0))}
    for label, mask in (("normal", normal), ("backlog", ~normal)):
        part: dict[str, Any] = {"cycles": int(np.count_nonzero(mask))}
        if part["cycles"]:
            part.update(summarise_ns(compute_ns[mask], QUANTILES))
        result[label] = part
    return result


def parse_cyclictest(text: str) -> dict[str, Any]:
    """Latency histogram (us buckets) of ``cyclictest -h`` into the same summary figures."""
    counts: dict[int, int] = {}
    for line in text.splitlines():
        match = re.fullmatch(r"(\d{6})\s+(\d+)(\s.*)?", line.strip())
        if match:
            counts[int(match.group(1))] = counts.get(int(match.group(1)), 0) + int(match.group(2))
    overflow_match = re.search(r"# Histogram Overflows:\s+(\d+)", text)
    max_match = re.search(r"# Max Latencies:\s+(\d+)", text)
    overflows = int(overflow_match.group(1)) if overflow_match else 0
    max_us = int(max_match.group(1)) if max_match else (max(counts) if counts else 0)
    buckets = sorted(counts)
    values = np.array([*buckets, max_us], dtype=np.int64)
    weights = np.array([counts[b] for b in buckets] + [overflows], dtype=np.int64)
    total = int(weights.sum())
    result: dict[str, Any] = {"samples": total, "max": float(max_us)}
    if total == 0:
        return result
    cumulative = np.cumsum(weights)
    result["min"] = float(values[np.argmax(weights > 0)])
    for label, q in QUANTILES:
        result[label] = float(values[int(np.searchsorted(cumulative, q * total))])
    return result


def cyclictest_missed(text: str, period_us: int) -> int:
    """Samples above one period, from the histogram lines (and the overflow count)."""
    missed = 0
    for line in text.splitlines():
        match = re.fullmatch(r"(\d{6})\s+(\d+)(\s.*)?", line.strip())
        if match and int(match.group(1)) > period_us:
            missed += int(match.group(2))
    overflow_match = re.search(r"# Histogram Overflows:\s+(\d+)", text)
    return missed + (int(overflow_match.group(1)) if overflow_match else 0)


def stop(process: subprocess.Popen[Any], timeout_s: float = 10.0) -> None:
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def start_remote(args: argparse.Namespace, cycles: int, config: Path, work: Path,
                 logs: dict[str, Any], env: dict[str, str],
                 processes: list[subprocess.Popen[Any]], url: str,
                 port: int) -> subprocess.Popen[Any]:
    """Hub, plant and controller processes on 127.0.0.1; returns the controller."""
    hub = subprocess.Popen([*cli(), "hub", "--host", "127.0.0.1", "--port", str(port)],
                           stderr=logs["hub"], stdout=logs["hub"], env=env)
    processes.append(hub)
    time.sleep(1.5)
    run_s = args.duration + 15
    plant = subprocess.Popen(
        [*cli(), "plant", "--scenario", args.scenario, "--interface", "remote",
         "--channel", url, "--scenario-set", f"duration_s={run_s}",
         "--scenario-set", f"trajectory.stop_s={run_s - 1}",
         "--sample-every", "100", "--report", str(work / "plant.json"), "--rt",
         *[a for item in BENCH_SET for a in ("--set", item)]],
        stderr=logs["plant"], stdout=logs["plant"], env=env)
    processes.append(plant)
    time.sleep(1.0)
    controller = subprocess.Popen(
        [*cli(), "run", "--config", str(config), "--interface", "remote", "--channel", url,
         "--max-cycles", str(cycles), "--set", f"runtime.stats_interval_s={run_s * 2}",
         "--timing-dump", str(work / "controller.npy"),
         *[a for item in [*BENCH_SET, *args.set] for a in ("--set", item)]],
        stderr=logs["controller"], stdout=logs["controller"], env=env)
    processes.append(controller)
    return controller


def phase_summary(samples: npt.NDArray[np.int64]) -> dict[str, Any]:
    """Every channel but lateness, plus ``warm_up_plus_compute``: the work the controller does
    per period (the warm-up before the deadline and the cycle after it), spinning left out."""
    from cps_controller.runtime.stats import CHANNELS, summarise_ns

    summary: dict[str, Any] = {name: summarise_ns(samples[index], QUANTILES)
                               for index, name in enumerate(CHANNELS) if name != "lateness"}
    work = samples[CHANNELS.index("warm_up")] + samples[CHANNELS.index("compute")]
    summary["warm_up_plus_compute"] = summarise_ns(work, QUANTILES)
    summary["warm_ups_run"] = int(np.count_nonzero(samples[CHANNELS.index("warm_up")]))
    return summary


def benchmark(args: argparse.Namespace) -> dict[str, Any]:
    from cps_controller.config import load_config
    from cps_controller.sim.scenario import find_scenario, load_scenario

    scenario = load_scenario(find_scenario(args.scenario))
    config = scenario.config_path
    cfg = load_config(config)
    period_ns = cfg.cycle.period_ns
    tolerance_ns = round(cfg.runtime.late_tolerance_us * 1e3)
    cycles = int(args.duration * 1e9 // period_ns)
    work = Path(tempfile.mkdtemp(prefix="cps-bench-"))
    port = free_port()
    url = f"ws://127.0.0.1:{port}/"
    logs = {name: open(work / f"{name}.log", "w") for name in  # noqa: SIM115
            ("hub", "plant", "controller", "empty", "cyclictest")}
    processes: list[subprocess.Popen[Any]] = []
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    times_before: dict[str, list[int]] = {}
    try:
        if args.source == "recorded":
            record_stream(args.scenario, cycles, work / "stream.blf")
            controller = subprocess.Popen(
                [sys.executable, __file__, "--recorded-controller", "--config", str(config),
                 "--stream", str(work / "stream.blf"), "--cycles", str(cycles),
                 "--dump", str(work / "controller.npy"),
                 *[a for item in args.set for a in ("--set", item)]],
                stderr=logs["controller"], stdout=logs["controller"], env=env)
            processes.append(controller)
        else:
            controller = start_remote(args, cycles, config, work, logs, env, processes, url, port)
        times_before = cpu_times()  # the loops' run, not the recording of the stream
        empty = subprocess.Popen(
            [sys.executable, __file__, "--empty-loop", "--config", str(config),
             "--cycles", str(cycles), "--dump", str(work / "empty.npy")],
            stdout=logs["empty"], stderr=logs["empty"], env=env)
        processes.append(empty)
        cyclictest_path = shutil.which("cyclictest")
        cyclictest = None
        if cyclictest_path and not args.no_cyclictest:
            cyclictest = subprocess.Popen(
                [cyclictest_path, "-m", "-q", f"--priority={cfg.runtime.sched_fifo_priority}",
                 "--policy=fifo", f"--interval={period_ns // 1000}", f"--loops={cycles}",
                 f"--histogram={HISTOGRAM_US}"],
                stdout=subprocess.PIPE, stderr=logs["cyclictest"], text=True)
            processes.append(cyclictest)
        controller.wait(args.duration * 3 + 60)
        empty.wait(args.duration * 3 + 60)
        cyclic_text = cyclictest.communicate(timeout=args.duration * 3 + 60)[0] if cyclictest \
            else ""
        cpu_shares = cpu_share_delta(times_before, cpu_times())
    finally:
        for process in reversed(processes):
            stop(process)
        for handle in logs.values():
            handle.close()
    ctrl = np.load(work / "controller.npy")
    base = np.load(work / "empty.npy")
    result: dict[str, Any] = {
        "command": " ".join(["tools/bench_timing.py", *sys.argv[1:]]),
        "host": {"cpus": os.cpu_count(), "kernel": os.uname().release,
                 "load_average": os.getloadavg(), "cpu_shares_during_run": cpu_shares},
        "period_us": period_ns / 1e3,
        "duration_s": args.duration,
        "scenario": args.scenario,
        "source": args.source,
        "controller_set": args.set,
        "work_dir": str(work),
        "controller": {"lateness_us": lateness_summary(ctrl[0], period_ns, tolerance_ns),
                       "compute_us": phase_summary(ctrl)},
        "empty_loop": {"lateness_us": lateness_summary(base[0], period_ns, tolerance_ns)},
    }
    if cyclic_text:
        result["cyclictest"] = {"lateness_us": parse_cyclictest(cyclic_text)}
        result["cyclictest"]["lateness_us"]["missed_deadlines"] = cyclictest_missed(
            cyclic_text, period_ns // 1000)
    c, e = result["controller"]["lateness_us"], result["empty_loop"]["lateness_us"]
    ratios: dict[str, Any] = {}
    for key in ("median", "p99", "p99.9", "max"):
        ratios[f"controller_vs_empty_{key}"] = round(c[key] / e[key], 3) if e[key] else None
    compute = result["controller"]["compute_us"]["compute"]
    ratios["compute_median_share_of_period"] = round(compute["median"] / (period_ns / 1e3), 4)
    ratios["compute_p99_share_of_period"] = round(compute["p99"] / (period_ns / 1e3), 4)
    cpu = result["controller"]["compute_us"].get("cpu")
    if cpu is not None:  # CPU time: the compute that was the thread's own, stalls left out
        ratios["cpu_p99_share_of_period"] = round(cpu["p99"] / (period_ns / 1e3), 4)
    if "cyclictest" in result:
        ratios["missed_controller_minus_cyclictest"] = (
            c["missed_deadlines"] - result["cyclictest"]["lateness_us"]["missed_deadlines"])
    result["ratios"] = ratios
    frames_dump = frames_dump_path(work / "controller.npy")
    if frames_dump.exists():
        from cps_controller.runtime.stats import CHANNELS

        result["controller"]["compute_by_frames_drained"] = compute_by_frames(
            ctrl[CHANNELS.index("compute")], np.load(frames_dump))
    plant_report = work / "plant.json"
    if plant_report.exists():
        report = json.loads(plant_report.read_text())
        result["plant"] = {"states_seen": sorted({s for _, s in report["states"]}),
                           "state_changes": len(report["states"]),
                           "executor": report.get("executor")}
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="seconds (>= 60 to report)")
    parser.add_argument("--scenario", default="bucket_stick", help="plant scenario")
    parser.add_argument("--no-cyclictest", action="store_true")
    parser.add_argument("--out", type=Path, help="also write the JSON here")
    parser.add_argument("--empty-loop", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--config", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--cycles", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--dump", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--source", choices=("remote", "recorded"), default="remote",
                        help="remote: plant process over a hub (default); recorded: the "
                             "controller fed in-process by a recorded stream")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="config override for the controller only (repeatable), e.g. "
                             "runtime.warm_up_us=0")
    parser.add_argument("--recorded-controller", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--stream", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.empty_loop:
        return run_empty_loop(args.config, args.cycles, args.dump)
    if args.recorded_controller:
        return run_recorded_controller(args.config, args.stream, args.cycles, args.dump,
                                       args.set)
    from cps_controller.cli.buildinfo import build_kind

    load_before = os.getloadavg()[0]
    result = benchmark(args)
    result["build"] = build_kind()  # the controller process runs the same interpreter and build
    result["load_average"] = [load_before, os.getloadavg()[0]]
    text = json.dumps(result, indent=2)
    print(text)
    if args.out is not None:
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
