"""An allocation-free steady state: 10^5 live cycles hold no more memory and never wake the
garbage collector.

The real service cycle body (``ControllerService._cycle``: drain, decode, core step, encode,
send) with the real ports and core of ``compressive``'s parameter set, fed from memory with
the machine-side frames of a lockstep run: a window of 320 cycles (480 ms) played again and
again. 320 cycles hold whole numbers of every input frame's alive-counter period (16 frames:
320 chamber and position frames, 48 joystick and supply frames), so the window joins onto
itself and every frame is accepted.

What is checked over 10^5 cycles after a warm-up of two windows, with the collector enabled
as it would be without ``pause_gc`` (objects from before the loop frozen, as ``run`` does):

- ``sys.getallocatedblocks()`` (pymalloc blocks in use) never rises more than
  ``BLOCK_SLACK`` over its value before the loop, sampled every 1000 cycles: the loop's
  temporaries are freed within the cycle and nothing accumulates (a leak of one block a cycle
  would show 100,000);
- no collection starts inside the loop (``gc.callbacks`` counted): the young generation's
  counter grows only with container objects that outlive their cycle, and it never reached
  its threshold;
- every frame was accepted and the core logged no event: the steady state really was steady.

10^5 cycles take about 10-20 s pure on this machine (the suite's slowest test; under load
up to a minute), a few seconds compiled.
"""

from __future__ import annotations

import gc
import sys
from array import array
from typing import Any

import can
from structlog.testing import capture_logs

from cps_controller.canio.contract import OUTPUT_GROUPS, Contract
from cps_controller.config import load_config
from cps_controller.runtime.build import build_service
from cps_controller.runtime.clock import SimulatedClock
from cps_controller.sim.lockstep import run_lockstep
from cps_controller.sim.runs import load_run
from cps_controller.sim.scenario import find_scenario, load_scenario

PERIOD_S = 0.0015
WINDOW_CYCLES = 320  # 480 ms: 16 alive-counter periods of the 1.5 ms frames, 3 of the 10 ms
WINDOW_START = 960  # 1.44 s into the run, past the start-up transitions
CYCLES = 100_000
SAMPLE_EVERY = 1000
BLOCK_SLACK = 64
"""Blocks the loop may hold beyond the start: Python's own caches (a method cache entry, a
free-list refill) settle within a few dozen; a per-cycle leak shows as thousands."""
OVERRIDES = ["faults.plausibility_checks=false"]  # the window's seam is not physical motion


class WindowBus:
    """Hands out the frames queued for this cycle, then None; drops what is sent."""

    def __init__(self) -> None:
        self.frames: list[can.Message] = []
        self.index = 0

    def load(self, frames: list[can.Message]) -> None:
        self.frames = frames
        self.index = 0

    def recv(self, timeout: float | None = None) -> can.Message | None:
        index = self.index
        if index < len(self.frames):
            self.index = index + 1
            return self.frames[index]
        return None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        pass

    def shutdown(self) -> None:
        pass


def machine_frames() -> list[list[can.Message]]:
    """The machine-side frames of the first WINDOW_START + WINDOW_CYCLES cycles of a
    compressive lockstep run, one list per cycle."""
    end = WINDOW_START + WINDOW_CYCLES
    scenario, cfg = load_run("compressive", [f"scenario.duration_s={(end + 2) * PERIOD_S}",
                                             *OVERRIDES])
    result = run_lockstep(scenario, cfg)
    contract = Contract.from_config(cfg)
    own = {contract.message(group).frame_id for group in OUTPUT_GROUPS}
    per_cycle: list[list[can.Message]] = [[] for _ in range(end)]
    start = result.frames[0].timestamp
    for frame in result.frames:
        index = int((frame.timestamp - start) / PERIOD_S + 1e-9)
        if frame.arbitration_id not in own and index < end:
            per_cycle[index].append(frame)
    return per_cycle


def test_steady_cycles_hold_no_memory_and_never_run_the_collector() -> None:
    recorded = machine_frames()
    window = recorded[WINDOW_START:]
    frames_in_window = sum(len(frames) for frames in window)
    assert frames_in_window >= 2 * WINDOW_CYCLES  # chamber and position every cycle at least
    config = load_scenario(find_scenario("compressive")).config_path
    cfg = load_config(config, OVERRIDES)
    bus = WindowBus()
    clock = SimulatedClock(start_ns=10**9)
    service = build_service(cfg, clock=clock, bus=bus, environ={})
    tick = service.executor.tick
    period_ns = cfg.cycle.period_ns
    service.executor.origin_ns = clock.now_ns()
    cycle = service._cycle
    advance = clock.advance_ns

    def run(first: int, count: int, samples: array[int] | None) -> None:
        for slot in range(first, first + count):
            bus.load(recorded[slot] if slot < WINDOW_START else
                     window[(slot - WINDOW_START) % WINDOW_CYCLES])
            tick.slot = slot
            tick.time_s = slot * PERIOD_S
            tick.start_ns = clock.now_ns()
            cycle(tick)
            advance(period_ns)
            if samples is not None and (slot - first) % SAMPLE_EVERY == 0:
                # Into a preallocated array: a list would keep one int object per sample.
                samples[(slot - first) // SAMPLE_EVERY] = sys.getallocatedblocks()

    # Warm-up: the run from its start (the core leaves its start-up states as in the lockstep
    # run: the joystick is neutral at first, so nothing latches), then the window twice.
    warm_up = WINDOW_START + 2 * WINDOW_CYCLES
    run(0, warm_up, None)
    counters = service.input_port.counters
    accepted_before = sum(counters.accepted.values())
    state_before = service.outputs.state
    rejected_before = counters.rejected
    collections: list[dict[str, Any]] = []

    def on_gc(phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            collections.append(info)

    samples = array("q", [0]) * (CYCLES // SAMPLE_EVERY)
    gc.collect()
    gc.freeze()
    gc.callbacks.append(on_gc)
    try:
        with capture_logs() as logged:
            blocks_before = sys.getallocatedblocks()
            run(warm_up, CYCLES, samples)
            blocks_after = sys.getallocatedblocks()
    finally:
        gc.callbacks.remove(on_gc)
        gc.unfreeze()
    growth = max(max(samples), blocks_after) - blocks_before
    assert collections == [], f"{len(collections)} collections inside the loop"
    assert growth <= BLOCK_SLACK, (f"{growth} blocks more than before the loop: "
                                   f"{[b - blocks_before for b in samples]}")
    assert min(samples) > 0  # every sample was taken
    # Steady: every frame of every window accepted, none rejected, no event, no bug caught.
    assert counters.rejected == rejected_before
    assert sum(counters.accepted.values()) - accepted_before == (
        frames_in_window * (CYCLES // WINDOW_CYCLES)
        + sum(len(window[i]) for i in range(CYCLES % WINDOW_CYCLES)))
    assert service.counters.cycle_errors == 0
    assert logged == []  # no core event (state change, fault) and no cycle error logged
    assert service.outputs.state == state_before and service.outputs.fault_flags == 0


def test_the_block_count_sees_a_leak() -> None:
    # The measure can fail: a loop that keeps one small object a cycle grows by one block each.
    kept: list[object] = []
    gc.collect()
    before = sys.getallocatedblocks()
    for index in range(5000):
        kept.append((index, str(index)))
    assert sys.getallocatedblocks() - before > BLOCK_SLACK
