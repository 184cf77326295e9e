"""`run` discards the frames queued before its first cycle (ControllerService.discard_backlog)."""

from __future__ import annotations

from collections import deque

import can
from structlog.testing import capture_logs

from cps_controller.core.types import Inputs, Outputs
from cps_controller.runtime.clock import SimulatedClock
from cps_controller.runtime.executor import CyclicExecutor
from cps_controller.runtime.service import (
    BACKLOG_LIMIT_CYCLES,
    ControllerService,
    ServiceTiming,
)
from cps_controller.runtime.stats import CycleStats


class QueueBus:
    def __init__(self, frames: int, fail: bool = False) -> None:
        self.rx: deque[can.Message] = deque(
            can.Message(arbitration_id=0x100, data=bytes(8)) for _ in range(frames))
        self.fail = fail
        self.sent: list[can.Message] = []

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self.fail:
            raise can.CanOperationError("Network is down")
        return self.rx.popleft() if self.rx else None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append(msg)

    def shutdown(self) -> None:
        return None


class Port:
    def __init__(self) -> None:
        self.fed = 0

    def feed(self, msg: can.Message, time_s: float) -> None:
        self.fed += 1

    def snapshot(self, cycle: int, time_s: float) -> Inputs:
        return Inputs(cycle=cycle, time_s=time_s)

    def rehearse(self, cycle: int, time_s: float) -> Inputs:
        return Inputs(cycle=cycle, time_s=time_s)


class OutPort:
    def currents_frame(self, outputs: Outputs, timestamp_s: float) -> can.Message:
        return can.Message(arbitration_id=0x110, data=bytes(8))

    def status_frame(self, outputs: Outputs, overruns: int, timestamp_s: float) -> can.Message:
        return can.Message(arbitration_id=0x300, data=bytes(8))

    def rehearse(self, outputs: Outputs, overruns: int, timestamp_s: float) -> int:
        return 0


class Core:
    def initial_state(self) -> int:
        return 0

    def step(self, state: int, inputs: Inputs) -> object:
        from types import SimpleNamespace

        return SimpleNamespace(state=state, outputs=Outputs(), events=())


def make_service(bus: QueueBus, port: Port) -> ControllerService[int]:
    clock = SimulatedClock(start_ns=10**9)
    executor = CyclicExecutor(clock, 1_500_000, 500_000, 10, CycleStats(100), 10**9)
    return ControllerService(executor, Core(), port, OutPort(), lambda: QueueBus(0), bus,
                             ServiceTiming())  # type: ignore[arg-type]


def test_frames_queued_before_the_first_cycle_are_discarded_not_fed() -> None:
    """40 frames waiting at the start are dropped and counted; the first cycle feeds none."""
    bus, port = QueueBus(40), Port()
    service = make_service(bus, port)
    with capture_logs() as logs:
        assert service.discard_backlog() == 40
    assert [e["frames"] for e in logs if e["event"] == "backlog_discarded"] == [40]
    service.run(max_cycles=1)
    assert port.fed == 0 and service.counters.frames_discarded_at_start == 40


def test_a_flooded_bus_does_not_hold_the_start() -> None:
    """At most BACKLOG_LIMIT_CYCLES drain caps are discarded; the rest is the loop's."""
    bus, port = QueueBus(BACKLOG_LIMIT_CYCLES * 64 + 10), Port()
    service = make_service(bus, port)
    assert service.discard_backlog() == BACKLOG_LIMIT_CYCLES * 64
    assert len(bus.rx) == 10


def test_a_receive_error_while_discarding_is_a_bus_fault() -> None:
    """A failing receive counts a bus error and closes the bus for re-opening; no raise."""
    service = make_service(QueueBus(3, fail=True), Port())
    assert service.discard_backlog() == 0
    assert service.counters.bus_errors == 1 and service.bus is None
