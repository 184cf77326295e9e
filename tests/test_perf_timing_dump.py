"""`run --timing-dump` records the frames each cycle drained, so backlog cycles show up."""

from __future__ import annotations

from collections import deque
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from cps_controller.cli.commands.run import dump_timing
from cps_controller.core.types import Inputs, Outputs
from cps_controller.errors import CpsError
from cps_controller.runtime.clock import SimulatedClock
from cps_controller.runtime.executor import CyclicExecutor
from cps_controller.runtime.service import ControllerService, ServiceTiming
from cps_controller.runtime.stats import CHANNELS, DUMP_ROWS, CycleStats

PERIOD_NS = 1_500_000


class QueueBus:
    """Hands out what the test queued, one frame per recv; drops what is sent."""

    def __init__(self) -> None:
        self.rx: deque[can.Message] = deque()

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return self.rx.popleft() if self.rx else None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        pass

    def shutdown(self) -> None:
        pass


class NullInputPort:
    def feed(self, msg: can.Message, time_s: float) -> None:
        pass

    def snapshot(self, cycle: int, time_s: float) -> Inputs:
        return Inputs(cycle=cycle, time_s=time_s)


class NullOutputPort:
    def currents_frame(self, outputs: Outputs, timestamp_s: float) -> can.Message:
        return can.Message(arbitration_id=0x100, data=[0] * 8)

    def status_frame(self, outputs: Outputs, overruns: int, timestamp_s: float) -> can.Message:
        return can.Message(arbitration_id=0x101, data=[0] * 8)


class StepResult:
    def __init__(self) -> None:
        self.state = 0
        self.outputs = Outputs()
        self.events: list[Any] = []


class IdleController:
    def initial_state(self) -> int:
        return 0

    def step(self, state: int, inputs: Inputs) -> StepResult:
        return StepResult()


class FeedingClock:
    """A simulated clock that queues ``per_cycle`` frames on the bus at every deadline (a
    wrapper, not a subclass: the compiled build's SimulatedClock cannot be subclassed)."""

    def __init__(self, bus: QueueBus, per_cycle: int) -> None:
        self.clock = SimulatedClock(start_ns=10**9)
        self.bus = bus
        self.per_cycle = per_cycle

    def now_ns(self) -> int:
        return self.clock.now_ns()

    def cpu_ns(self) -> int:
        return self.clock.cpu_ns()

    def sleep_until_ns(self, deadline_ns: int) -> None:
        self.clock.sleep_until_ns(deadline_ns)
        self.bus.rx.extend(can.Message(arbitration_id=0x20, data=[0] * 8)
                           for _ in range(self.per_cycle))


def run_service(backlog: int, per_cycle: int, cycles: int) -> ControllerService[Any]:
    bus = QueueBus()
    bus.rx.extend(can.Message(arbitration_id=0x20, data=[0] * 8) for _ in range(backlog))
    clock = FeedingClock(bus, per_cycle)
    executor = CyclicExecutor(clock, PERIOD_NS, 500_000, 10, CycleStats(100), 10**9)
    service = ControllerService(executor, IdleController(), NullInputPort(), NullOutputPort(),
                                lambda: QueueBus(), bus, ServiceTiming(max_frames_per_cycle=64))
    service.run(max_cycles=cycles)
    return service


def test_each_cycle_records_the_frames_its_drain_took() -> None:
    """A backlog of 100 frames plus 3 a cycle: the cap (64) first, then the rest (36 and the
    cycle's own 3 of each of two deadlines), then 3 a cycle."""
    service = run_service(backlog=100, per_cycle=3, cycles=4)
    drained = service.executor.stats.channel("frames_drained").tolist()
    assert drained == [64, 100 + 3 - 64 + 3, 3, 3]
    assert sum(drained) == service.counters.frames_received


def test_the_dump_has_the_frames_drained_as_its_last_row(tmp_path: Path) -> None:
    service = run_service(backlog=70, per_cycle=2, cycles=5)
    path = tmp_path / "timing.npy"
    dump_timing(path, service.executor.stats)
    rows = np.load(path)
    assert rows.shape == (len(DUMP_ROWS), 5)
    assert DUMP_ROWS[: len(CHANNELS)] == CHANNELS and DUMP_ROWS[-1] == "frames_drained"
    assert rows[-1].tolist() == service.executor.stats.channel("frames_drained").tolist()
    assert rows[-1][0] == 64 and rows[-1].sum() == 70 + 5 * 2


def test_a_dump_that_cannot_be_written_is_a_clear_error(tmp_path: Path) -> None:
    service = run_service(backlog=0, per_cycle=1, cycles=1)
    with pytest.raises(CpsError, match="cannot write the timing dump"):
        dump_timing(tmp_path / "missing" / "timing.npy", service.executor.stats)
