#!/usr/bin/env python3
"""Instructions per live cycle and per stage, counted exactly by valgrind's callgrind.

Wall-clock tails on a shared VM measure the host; instruction counts measure the code. This
runs the real controller service's cycle body (``ControllerService._cycle``: drain, decode, core
step, encode, send) on a python-can ``virtual`` bus, fed each cycle with the machine-side frames
of a lockstep run of ``--scenario`` (chamber pressures and position every cycle, joystick and
supply every 10 ms), under ``valgrind --tool=callgrind``, and reports the instructions (Ir) of
each stage:

- **steady**: ``--cycles`` consecutive cycles after ``--warm-up`` unmeasured ones; per stage the
  mean over the window (it spans whole 10 ms periods, so the mix of 2-4 frames a cycle and the
  status frame every 10 ms is the same in every run), min and max;
- **backlog**: the cycle after a stall of ``--stall-cycles`` periods (every frame of the stall
  queued, more than the drain cap of 64), which drains the cap, and the cycle after it, which
  drains the rest; ``--stalls`` of them, each after ``--settle`` steady cycles.

How the stages are cut: the service reads its clock between stages (t1 after drain, t2 after
decode, ...). The injected clock calls ``os.getppid()`` there, and callgrind runs with
``--dump-before=getppid``: each call writes the instructions since the previous one to a dump
file of its own, so every stage of every measured cycle gets its exact count. A marker's own
cost (the clock's Python call and the builtin, a few hundred Ir) is in each stage's count; it
is measured apart (``marker_ir``: two markers back to back) and reported, not subtracted.
Garbage collection is frozen and disabled as in ``run`` (``RealtimeSession.pause_gc``);
``PYTHONHASHSEED=0``. Run to run the counts agree to well under 1 %.

Usage::

    tools/callgrind_cycle.py [--python pure=.venv/bin/python --python compiled=PY ...]
                             [--out FILE] [--check BASELINE [--tolerance 0.10]]

``--check`` compares each build's steady and backlog stage means with the committed baseline
(tools/callgrind_baseline.json) and exits 1 when one grew more than the tolerance (the CI gate);
update the baseline only with a reason in the commit (``--out tools/callgrind_baseline.json``).
Prints one JSON document. Not a test: it takes about a minute per build under callgrind.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
STAGES = ("drain", "decode", "step", "encode", "send")
MARKER_FUNCTION = "getppid"  # glibc's getppid (exact: "*getppid" also matches posix_getppid)
PERIOD_S = 0.0015
GATED = ("steady", "backlog_cap", "backlog_rest")

# --- inside valgrind ------------------------------------------------------------------------


class MarkerClock:
    """The service's clock under callgrind: each reading is a stage boundary (a dump).

    Time is simulated (the cycle's grid time plus 1 µs per reading); ``marking`` off turns the
    markers off for the unmeasured warm-up cycles.
    """

    def __init__(self) -> None:
        self.time_ns = 0
        self.marking = False
        self.readings = 0

    def now_ns(self) -> int:
        if self.marking:
            os.getppid()
        self.readings += 1
        self.time_ns += 1000
        return self.time_ns

    def cpu_ns(self) -> int:
        return 0

    def sleep_until_ns(self, deadline_ns: int) -> None:
        self.time_ns = max(self.time_ns, deadline_ns)


def inner(args: argparse.Namespace) -> int:
    """The measured program (run under callgrind); writes the dump labels as JSON."""
    import can

    from cps_controller.cli.logsetup import configure_logging
    from cps_controller.config import load_config
    from cps_controller.runtime.build import build_service

    configure_logging("error", "json")
    plan = json.loads(Path(args.inner).read_text())
    cycles = [[can.Message(arbitration_id=ident, data=bytes.fromhex(data), is_extended_id=ext,
                           dlc=dlc) for ident, data, ext, dlc in frames]
              for frames in plan["cycles"]]
    cfg = load_config(Path(plan["config"]), plan["overrides"])
    channel = f"callgrind-{os.getpid()}"
    controller_bus = can.Bus(interface="virtual", channel=channel)
    machine_bus = can.Bus(interface="virtual", channel=channel)
    clock = MarkerClock()
    service = build_service(cfg, clock=clock, bus=controller_bus, environ={})
    tick = service.executor.tick
    period_ns = cfg.cycle.period_ns
    labels: list[str] = []  # one per dump, in order: the stage that ended at that marker
    drained: list[int] = []
    state = {"slot": 0, "source": 0}

    def feed(count: int) -> None:
        for _ in range(count):
            for frame in cycles[state["source"] % len(cycles)]:
                machine_bus.send(frame)
            state["source"] += 1
        while machine_bus.recv(0.0) is not None:  # the controller's frames: keep the queue flat
            pass

    def one_cycle(label: str | None) -> None:
        slot = state["slot"]
        clock.time_ns = slot * period_ns
        tick.slot = slot
        tick.cycles = slot
        tick.deadline_ns = tick.start_ns = clock.time_ns
        tick.time_s = slot * period_ns * 1e-9
        received = service.counters.frames_received
        readings = clock.readings
        if label is not None:
            os.getppid()  # ends the stage before the cycle (feed, loop)
            labels.append("outside")
        service._cycle(tick)
        state["slot"] = slot + 1
        drained.append(service.counters.frames_received - received)
        if label is not None:
            stages = list(STAGES)
            if clock.readings - readings == len(STAGES) + 1:  # the core logged an event
                stages.insert(3, "events")
            elif clock.readings - readings != len(STAGES):
                raise SystemExit(f"callgrind_cycle: {clock.readings - readings} clock readings "
                                 f"in one cycle, expected {len(STAGES)}")
            labels.extend(f"{label}.{stage}" for stage in stages)

    for _ in range(args.warm_up):
        feed(1)
        one_cycle(None)
    gc.collect()
    gc.freeze()
    gc.disable()
    clock.marking = True
    os.getppid()
    labels.append("setup")  # start-up, imports and the warm-up cycles
    for _ in range(8):  # what one marker costs on its own
        clock.now_ns()
        labels.append("marker")
    first = len(drained)
    for _ in range(args.cycles):
        feed(1)
        one_cycle("steady")
    for _ in range(args.stalls):
        for _ in range(args.settle):
            feed(1)
            one_cycle("settle")
        feed(args.stall_cycles)
        state["slot"] += args.stall_cycles - 1
        one_cycle("backlog_cap")
        feed(1)
        one_cycle("backlog_rest")
    os.getppid()
    labels.append("outside")
    clock.marking = False
    Path(args.labels).write_text(json.dumps({
        "labels": labels, "drained": drained[first:],
        "drain_limit_hits": service.counters.drain_limit_hits,
        "cycle_errors": service.counters.cycle_errors,
        "state": service.outputs.state.name}))
    return 0


# --- outside valgrind -----------------------------------------------------------------------


def record_plan(scenario_name: str, cycles: int, path: Path) -> dict[str, Any]:
    """The machine-side frames of a lockstep run, one list per cycle, and the run's config."""
    from cps_controller.canio.contract import OUTPUT_GROUPS, Contract
    from cps_controller.sim.lockstep import run_lockstep
    from cps_controller.sim.runs import load_run
    from cps_controller.sim.scenario import find_scenario, load_scenario

    duration_s = cycles * PERIOD_S + 0.1
    scenario, cfg = load_run(scenario_name, [f"scenario.duration_s={duration_s}"])
    result = run_lockstep(scenario, cfg)
    contract = Contract.from_config(cfg)
    own = {contract.message(group).frame_id for group in OUTPUT_GROUPS}
    per_cycle: list[list[Any]] = [[] for _ in range(cycles)]
    start = result.frames[0].timestamp if result.frames else 0.0
    for frame in result.frames:
        index = int((frame.timestamp - start) / PERIOD_S + 1e-9)
        if frame.arbitration_id not in own and index < cycles:
            per_cycle[index].append([frame.arbitration_id, bytes(frame.data).hex(),
                                     frame.is_extended_id, frame.dlc])
    config = load_scenario(find_scenario(scenario_name)).config_path
    plan = {"scenario": scenario_name, "config": str(config), "overrides": [],
            "cycles": per_cycle}
    path.write_text(json.dumps(plan))
    return plan


_TOTALS = re.compile(rb"^(?:totals|summary):\s+(\d+)", re.MULTILINE)
_PART = re.compile(rb"^part:\s+(\d+)", re.MULTILINE)
# Calls into CPython's small-object allocator (pymalloc: objects and PyMem_Malloc alike) and
# into the C library's allocator; with --compress-strings=no every call site names its callee.
_PYMALLOC = re.compile(rb"^cfn=_PyObject_(?:Malloc|Calloc|Realloc)\ncalls=(\d+)", re.MULTILINE)
_LIBC_MALLOC = re.compile(rb"^cfn=(?:malloc|calloc|realloc)\ncalls=(\d+)", re.MULTILINE)


def read_dumps(folder: Path) -> list[tuple[int, int, int]]:
    """(Ir, pymalloc calls, libc malloc calls) of each callgrind dump in ``folder``, in dump
    order (part 1, 2, ...)."""
    parts: dict[int, tuple[int, int, int]] = {}
    for path in folder.glob("callgrind.out*"):
        text = path.read_bytes()
        part = _PART.search(text)
        totals = _TOTALS.search(text)
        if totals is None:
            raise SystemExit(f"callgrind_cycle: {path}: no totals line")
        pymalloc = sum(int(n) for n in _PYMALLOC.findall(text))
        libc = sum(int(n) for n in _LIBC_MALLOC.findall(text))
        parts[int(part.group(1)) if part else 0] = (int(totals.group(1)), pymalloc, libc)
    return [parts[key] for key in sorted(parts)]


def measure(python: str, plan_path: Path, args: argparse.Namespace) -> dict[str, Any]:
    """Run the inner program under callgrind with ``python``; per-stage counts."""
    folder = Path(tempfile.mkdtemp(prefix="callgrind_cycle_"))
    try:
        labels_path = folder / "labels.json"
        command = [
            "valgrind", "--tool=callgrind", f"--dump-before={MARKER_FUNCTION}",
            "--dump-instr=no", "--dump-line=no", "--compress-strings=no",
            f"--callgrind-out-file={folder}/callgrind.out", "--",
            python, str(Path(__file__).resolve()), "--inner", str(plan_path),
            "--labels", str(labels_path),
            "--warm-up", str(args.warm_up), "--cycles", str(args.cycles),
            "--stalls", str(args.stalls), "--settle", str(args.settle),
            "--stall-cycles", str(args.stall_cycles)]
        env = {**os.environ, "PYTHONHASHSEED": "0", "PYTHONDONTWRITEBYTECODE": "1"}
        done = subprocess.run(command, cwd=REPO, env=env, capture_output=True, text=True,
                              check=False)
        if done.returncode != 0:
            raise SystemExit(f"callgrind_cycle: {python} failed ({done.returncode}):\n"
                             f"{done.stderr[-3000:]}")
        inner_report = json.loads(labels_path.read_text())
        counts = read_dumps(folder)
        if inner_report["drain_limit_hits"] != args.stalls:
            raise SystemExit(f"callgrind_cycle: the drain cap was reached "
                             f"{inner_report['drain_limit_hits']} times, not once per stall "
                             f"({args.stalls}): make --stall-cycles longer")
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    labels = inner_report["labels"]
    # The last dump is the one at exit (teardown), after the last label's marker.
    if len(counts) != len(labels) + 1:
        raise SystemExit(f"callgrind_cycle: {len(counts)} dumps for {len(labels)} markers")
    per_label: dict[str, list[int]] = {}
    allocs: dict[str, list[tuple[int, int]]] = {}
    for label, (count, pymalloc, libc) in zip(labels, counts, strict=False):
        per_label.setdefault(label, []).append(count)
        allocs.setdefault(label, []).append((pymalloc, libc))
    result = summarise(per_label, inner_report, python)
    for kind in GATED:
        cycles = len(per_label.get(f"{kind}.drain", [])) or 1
        result[kind]["allocator_calls_per_cycle"] = {
            stage: {"pymalloc": round(sum(a for a, _ in calls) / cycles, 2),
                    "libc_malloc": round(sum(b for _, b in calls) / cycles, 2)}
            for label, calls in allocs.items()
            if label.startswith(f"{kind}.")
            for stage in (label.split(".", 1)[1],)}
        total = [sum(a for label, calls in allocs.items() if label.startswith(f"{kind}.")
                     for a, _ in calls),
                 sum(b for label, calls in allocs.items() if label.startswith(f"{kind}.")
                     for _, b in calls)]
        result[kind]["allocator_calls_per_cycle"]["cycle"] = {
            "pymalloc": round(total[0] / cycles, 2), "libc_malloc": round(total[1] / cycles, 2)}
    marker_allocs = allocs.get("marker", [(0, 0)])
    result["marker_allocator_calls"] = {"pymalloc": max(a for a, _ in marker_allocs),
                                        "libc_malloc": max(b for _, b in marker_allocs)}
    return result


def stage_summary(per_label: dict[str, list[int]], kind: str) -> dict[str, Any]:
    stages: dict[str, Any] = {}
    cycle_total = 0.0
    for stage in (*STAGES[:3], "events", *STAGES[3:]):
        values = per_label.get(f"{kind}.{stage}", [])
        if not values:
            continue
        mean = sum(values) / len(values)
        stages[stage] = {"mean": round(mean), "min": min(values), "max": max(values),
                         "n": len(values)}
        cycle_total += sum(values)
    n = len(per_label.get(f"{kind}.drain", []))
    stages["cycle"] = {"mean": round(cycle_total / n) if n else 0, "n": n}
    return stages


def summarise(per_label: dict[str, list[int]], report: dict[str, Any],
              python: str) -> dict[str, Any]:
    drained = report["drained"]
    steady_drained = drained[: len(per_label.get("steady.drain", []))]
    marker = per_label.get("marker", [0])
    result: dict[str, Any] = {
        "python": python,
        "marker_ir": {"mean": round(sum(marker) / len(marker)), "min": min(marker),
                      "max": max(marker)},
        "steady_frames_drained_mean": round(sum(steady_drained) / max(1, len(steady_drained)),
                                            3),
        "drain_limit_hits": report["drain_limit_hits"],
        "cycle_errors": report["cycle_errors"],
        "final_state": report["state"],
        "setup_ir": sum(per_label.get("setup", [])),
    }
    for kind in GATED:
        result[kind] = stage_summary(per_label, kind)
    backlog_drained = [d for d in drained if d > 8]
    result["backlog_frames_drained"] = backlog_drained
    steady_cycle = result["steady"]["cycle"]["mean"]
    if steady_cycle:
        result["backlog_cap_vs_steady"] = round(result["backlog_cap"]["cycle"]["mean"]
                                                / steady_cycle, 2)
        result["backlog_rest_vs_steady"] = round(result["backlog_rest"]["cycle"]["mean"]
                                                 / steady_cycle, 2)
    return result


def build_of(python: str) -> str:
    done = subprocess.run([python, "-c", "from cps_controller.cli.buildinfo import build_kind;"
                           "print(build_kind())"], capture_output=True, text=True, check=False,
                          cwd=REPO)
    return done.stdout.strip() or "unknown"


def check(results: dict[str, Any], baseline: dict[str, Any], tolerance: float) -> list[str]:
    """Every gated stage mean (and cycle total) more than ``tolerance`` over the baseline."""
    failures = []
    for build, measured in results.items():
        base = baseline.get("builds", {}).get(build)
        if base is None:
            failures.append(f"{build}: no baseline for this build")
            continue
        for kind in GATED:
            for stage, figures in base[kind].items():
                if "mean" not in figures:
                    continue
                now = measured[kind].get(stage, {}).get("mean")
                if now is None:
                    continue
                limit = figures["mean"] * (1.0 + tolerance)
                if now > limit:
                    failures.append(f"{build} {kind}.{stage}: {now} Ir > {figures['mean']} "
                                    f"+{tolerance:.0%} ({round(limit)})")
    return failures


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--python", action="append", default=[], metavar="BUILD=PYTHON",
                        help="interpreter to measure, named by build (repeatable; default: "
                        "this one, named by its build)")
    parser.add_argument("--scenario", default="compressive")
    parser.add_argument("--warm-up", type=int, default=960,
                        help="unmeasured cycles first (960: compressive is in I_R by then)")
    parser.add_argument("--cycles", type=int, default=40, help="measured steady cycles")
    parser.add_argument("--stalls", type=int, default=3)
    parser.add_argument("--settle", type=int, default=8, help="steady cycles before a stall")
    parser.add_argument("--stall-cycles", type=int, default=40,
                        help="periods one stall lasts (their frames all queue up)")
    parser.add_argument("--out", type=Path, help="also write the JSON here")
    parser.add_argument("--check", type=Path, metavar="BASELINE",
                        help="exit 1 if a stage grew more than --tolerance over this")
    parser.add_argument("--tolerance", type=float, default=0.10)
    parser.add_argument("--inner", help=argparse.SUPPRESS)
    parser.add_argument("--labels", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.inner:
        return inner(args)
    if shutil.which("valgrind") is None:
        raise SystemExit("callgrind_cycle: valgrind not found (Debian package valgrind)")
    pythons = args.python or [f"{build_of(sys.executable)}={sys.executable}"]
    total_cycles = args.warm_up + args.cycles + args.stalls * (args.settle + args.stall_cycles + 1)
    folder = Path(tempfile.mkdtemp(prefix="callgrind_plan_"))
    try:
        plan_path = folder / "plan.json"
        record_plan(args.scenario, total_cycles, plan_path)
        results: dict[str, Any] = {}
        for item in pythons:
            build, _, python = item.partition("=")
            if not python:
                raise SystemExit(f"callgrind_cycle: --python {item}: expected BUILD=PYTHON")
            actual = build_of(python)
            if actual != build:
                raise SystemExit(f"callgrind_cycle: {python} is a {actual} build, not {build}")
            results[build] = measure(python, plan_path, args)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    document: dict[str, Any] = {
        "command": " ".join(["tools/callgrind_cycle.py", *sys.argv[1:]]),
        "unit": "instructions (callgrind Ir)",
        "scenario": args.scenario,
        "warm_up": args.warm_up, "cycles": args.cycles, "stalls": args.stalls,
        "stall_cycles": args.stall_cycles,
        "valgrind": subprocess.run(["valgrind", "--version"], capture_output=True, text=True,
                                   check=False).stdout.strip(),
        "builds": results,
    }
    status = 0
    if args.check is not None:
        baseline = json.loads(args.check.read_text())
        failures = check(results, baseline, args.tolerance)
        document["check"] = {"baseline": str(args.check), "tolerance": args.tolerance,
                             "failures": failures}
        status = 1 if failures else 0
        for failure in failures:
            print(f"callgrind_cycle: grew: {failure}", file=sys.stderr)
    text = json.dumps(document, indent=2)
    print(text)
    if args.out is not None:
        args.out.write_text(text + "\n")
    return status


if __name__ == "__main__":
    sys.exit(main())
