"""The controller service on a simulated clock with fake ports, core and bus."""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field

import can
import pytest
from structlog.testing import capture_logs

from cps_controller.core.types import ControlState, Event, FaultFlag, Inputs, Outputs
from cps_controller.errors import BusError
from cps_controller.runtime.clock import SimulatedClock
from cps_controller.runtime.executor import CyclicExecutor
from cps_controller.runtime.service import ControllerService, SdNotifier, ServiceTiming
from cps_controller.runtime.stats import CycleStats

PERIOD_NS = 1_500_000
CURRENTS_ID = 0x100
STATUS_ID = 0x101


class FakeBus:
    """A bus whose receive queue and failures the test scripts."""

    def __init__(self) -> None:
        self.rx: deque[can.Message] = deque()
        self.sent: list[can.Message] = []
        self.fail_send = False
        self.fail_recv = False
        self.closed = False

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self.fail_recv:
            raise can.CanOperationError("bus off")
        return self.rx.popleft() if self.rx else None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.fail_send:
            raise OSError("No buffer space available")
        self.sent.append(msg)

    def shutdown(self) -> None:
        self.closed = True


class FakeInputPort:
    def __init__(self) -> None:
        self.fed: list[tuple[int, float]] = []
        self.snapshots = 0

    def feed(self, msg: can.Message, time_s: float) -> None:
        self.fed.append((msg.arbitration_id, time_s))

    def snapshot(self, cycle: int, time_s: float) -> Inputs:
        self.snapshots += 1
        return Inputs(cycle=cycle, time_s=time_s)


class FakeOutputPort:
    def currents_frame(self, outputs: Outputs, timestamp_s: float) -> can.Message:
        data = [int(c) & 0xFF for c in outputs.currents_ma()]
        return can.Message(arbitration_id=CURRENTS_ID, data=data, timestamp=timestamp_s,
                           is_extended_id=False)

    def status_frame(self, outputs: Outputs, overruns: int, timestamp_s: float) -> can.Message:
        return can.Message(arbitration_id=STATUS_ID, data=[int(outputs.state), overruns & 0xFF],
                           timestamp=timestamp_s, is_extended_id=False)


@dataclass
class Result:
    state: int
    outputs: Outputs
    events: list[Event] = field(default_factory=list)


class FakeController:
    """Opens PA at 100 mA unless an external fault asks for SAFE; records its inputs."""

    def __init__(self, clock: SimulatedClock) -> None:
        self.clock = clock
        self.inputs: list[Inputs] = []
        self.raise_at: set[int] = set()

    def initial_state(self) -> int:
        return 0

    def step(self, state: int, inputs: Inputs) -> Result:
        self.inputs.append(inputs)
        self.clock.advance_ns(50_000)
        if len(self.inputs) - 1 in self.raise_at:
            raise ZeroDivisionError("bug in the core")
        if inputs.external_faults:
            return Result(state + 1, Outputs(state=ControlState.SAFE,
                                             fault_flags=inputs.external_faults))
        events = [Event(inputs.cycle, "state_changed", {"to": "I_R"})] if state == 0 else []
        return Result(state + 1, Outputs(current_pa_ma=100.0, state=ControlState.I_R), events)


@dataclass
class Rig:
    clock: SimulatedClock
    bus: FakeBus
    buses: list[FakeBus]
    controller: FakeController
    input_port: FakeInputPort
    service: ControllerService[int]
    open_failures: list[bool]


@pytest.fixture
def rig() -> Iterator[Rig]:
    clock = SimulatedClock(start_ns=10**9)
    bus = FakeBus()
    buses = [bus]
    open_failures: list[bool] = []

    def open_bus() -> FakeBus:
        if open_failures and open_failures.pop(0):
            raise BusError("can0: no such device")
        new = FakeBus()
        buses.append(new)
        return new

    executor = CyclicExecutor(clock, PERIOD_NS, 500_000, 10, CycleStats(1000), 10**9)
    controller = FakeController(clock)
    input_port = FakeInputPort()
    timing = ServiceTiming(status_period_ns=10_000_000, reopen_delay_ns=100_000_000)
    service = ControllerService(executor, controller, input_port, FakeOutputPort(), open_bus,
                                bus, timing)
    yield Rig(clock, bus, buses, controller, input_port, service, open_failures)
    service.shutdown()


def sent_ids(bus: FakeBus, arbitration_id: int) -> list[can.Message]:
    return [m for m in bus.sent if m.arbitration_id == arbitration_id]


def test_every_cycle_drains_all_waiting_frames_before_the_snapshot(rig: Rig) -> None:
    """All frames queued before a cycle are fed to the input port in that cycle, in order."""
    for index in range(5):
        rig.bus.rx.append(can.Message(arbitration_id=0x10 + index, data=[0] * 8))
    rig.service.run(max_cycles=1)
    assert [fid for fid, _ in rig.input_port.fed] == [0x10, 0x11, 0x12, 0x13, 0x14]
    assert rig.input_port.snapshots == 1


def test_a_flooded_bus_is_drained_up_to_the_cap_and_the_rest_waits(rig: Rig) -> None:
    """More frames than the drain cap are taken over several cycles, none lost."""
    for _ in range(100):
        rig.bus.rx.append(can.Message(arbitration_id=0x20, data=[0] * 8))
    rig.service.run(max_cycles=2)
    assert len(rig.input_port.fed) == 100
    assert rig.service.counters.drain_limit_hits == 1


def test_currents_go_out_every_cycle_and_status_every_status_period(rig: Rig) -> None:
    """Over 1.5 s: one currents frame per cycle and one status frame per 10 ms of grid time."""
    rig.service.run(max_cycles=1000)
    assert len(sent_ids(rig.bus, CURRENTS_ID)) == 1000
    assert len(sent_ids(rig.bus, STATUS_ID)) == pytest.approx(150, abs=1)


def test_a_send_error_raises_bus_error_and_the_bus_is_reopened_after_the_delay(rig: Rig) -> None:
    """A failing send is counted, the core sees BUS_ERROR, the bus re-opens after 100 ms."""
    rig.service.run(max_cycles=10)
    rig.bus.fail_send = True
    rig.service.run(max_cycles=200)  # the executor's counters carry on: 200 cycles in total
    assert rig.service.counters.bus_errors == 1
    assert rig.bus.closed
    flagged = [i for i, inputs in enumerate(rig.controller.inputs)
               if inputs.external_faults & FaultFlag.RUNTIME_FAULT]
    # 100 ms at 1.5 ms per cycle: the fault lasts 66-68 cycles, then the new bus takes over.
    assert 66 <= len(flagged) <= 68
    assert flagged == list(range(flagged[0], flagged[-1] + 1))
    assert rig.service.counters.bus_reopens == 1
    assert len(rig.buses) == 2 and rig.service.bus is rig.buses[1]
    assert sent_ids(rig.buses[1], CURRENTS_ID)


def test_a_receive_error_is_counted_like_a_send_error(rig: Rig) -> None:
    """A failing recv (python-can's CanOperationError) raises BUS_ERROR and is counted."""
    rig.bus.fail_recv = True
    rig.service.run(max_cycles=3)
    assert rig.service.counters.bus_errors == 1
    assert rig.controller.inputs[0].external_faults & FaultFlag.RUNTIME_FAULT


def test_a_bus_that_fails_to_reopen_is_retried_at_the_delay_and_the_loop_goes_on(
        rig: Rig) -> None:
    """Re-open failures are counted and retried every reopen delay; cycles keep running."""
    rig.open_failures.extend([True, True])
    rig.bus.fail_send = True
    rig.service.run(max_cycles=400)
    assert rig.service.counters.bus_reopen_failures == 2
    assert rig.service.counters.bus_reopens == 1
    assert len(rig.controller.inputs) == 400
    assert not rig.controller.inputs[-1].external_faults & FaultFlag.RUNTIME_FAULT


def test_an_exception_in_the_core_sends_zero_currents_and_the_loop_continues(rig: Rig) -> None:
    """A bug raising in step is counted, that cycle sends 0 mA on all valves, the next is normal."""
    rig.controller.raise_at = {3}
    with capture_logs() as logs:
        rig.service.run(max_cycles=6)
    currents = sent_ids(rig.bus, CURRENTS_ID)
    assert len(currents) == 6
    assert list(currents[3].data) == [0, 0, 0, 0]
    assert currents[4].data[0] == 100
    assert rig.service.counters.cycle_errors == 1
    assert any(entry["event"] == "cycle_error" for entry in logs)


def test_overrun_fault_reaches_the_core_as_an_external_fault() -> None:
    """After safe_after consecutive stalls the core's inputs carry FaultFlag.RUNTIME_FAULT."""
    clock = SimulatedClock()
    bus = FakeBus()
    executor = CyclicExecutor(clock, PERIOD_NS, 500_000, 2, CycleStats(100), 10**9)
    controller = FakeController(clock)
    service = ControllerService(executor, controller, FakeInputPort(), FakeOutputPort(),
                                lambda: FakeBus(), bus, ServiceTiming())
    for stall_ns in (0, 0, 3 * PERIOD_NS, 3 * PERIOD_NS):
        clock.inject_stall_ns(stall_ns)
    service.run(max_cycles=6)
    faults = [inputs.external_faults for inputs in controller.inputs]
    assert faults[:3] == [0, 0, 0]
    assert faults[3] == FaultFlag.RUNTIME_FAULT
    service.shutdown()


def test_shutdown_sends_zero_currents_and_a_final_safe_status(rig: Rig) -> None:
    """After a stop request the loop ends; shutdown sends 0 mA and a SAFE status, then closes."""
    rig.service.run(max_cycles=5)
    rig.service.request_stop("SIGTERM")
    rig.service.run()
    assert len(sent_ids(rig.bus, CURRENTS_ID)) == 5
    assert rig.service.shutdown()
    last_two = rig.bus.sent[-2:]
    assert last_two[0].arbitration_id == CURRENTS_ID
    assert list(last_two[0].data) == [0, 0, 0, 0]
    assert last_two[1].arbitration_id == STATUS_ID
    assert last_two[1].data[0] == ControlState.SAFE
    assert rig.bus.closed


def test_shutdown_with_the_bus_down_reopens_it_once_to_close_the_valves(rig: Rig) -> None:
    """If the bus is down at stop, shutdown re-opens it to send the zero currents."""
    rig.bus.fail_send = True
    rig.service.run(max_cycles=2)
    assert rig.service.bus is None
    assert rig.service.shutdown()
    assert list(sent_ids(rig.buses[-1], CURRENTS_ID)[-1].data) == [0, 0, 0, 0]


def test_one_stats_line_per_interval_with_timing_and_counters(rig: Rig) -> None:
    """The service logs one cycle_stats line per stats interval with lateness and compute."""
    with capture_logs() as logs:
        rig.service.run(max_cycles=2000)  # 3 s at a 1 s interval
    lines = [entry for entry in logs if entry["event"] == "cycle_stats"]
    assert len(lines) == 3
    first = lines[0]
    for key in ("lateness_us_median", "lateness_us_p99", "compute_us_min", "compute_us_max",
                "overruns", "bus_errors"):
        assert key in first
    assert first["compute_us_median"] >= 50.0  # the fake core's simulated compute
    # On the simulated clock all compute is CPU time: the cpu channel equals compute.
    assert first["cpu_us_median"] == first["compute_us_median"]


def test_core_events_are_logged_as_structlog_events(rig: Rig) -> None:
    """An Event from the core becomes one structlog line named by its kind."""
    with capture_logs() as logs:
        rig.service.run(max_cycles=3)
    changes = [entry for entry in logs if entry["event"] == "state_changed"]
    assert len(changes) == 1 and changes[0]["to"] == "I_R"


def test_sd_notifier_without_a_socket_is_a_no_op() -> None:
    """With no NOTIFY_SOCKET the notifier is disabled and notify returns False."""
    notifier = SdNotifier(None)
    assert not notifier.enabled
    assert not notifier.notify("READY=1")


def test_sd_notifier_sends_datagrams_to_the_notify_socket(tmp_path: object) -> None:
    """READY=1 and WATCHDOG=1 arrive as datagrams on the NOTIFY_SOCKET path."""
    import socket
    from pathlib import Path

    path = Path(str(tmp_path)) / "notify.sock"
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind(str(path))
    try:
        notifier = SdNotifier(str(path))
        assert notifier.notify("READY=1")
        assert notifier.notify("WATCHDOG=1")
        assert server.recv(64) == b"READY=1"
        assert server.recv(64) == b"WATCHDOG=1"
        notifier.close()
    finally:
        server.close()


def test_after_a_stall_one_status_goes_out_not_a_burst() -> None:
    """A 50 ms stall skips slots: one CPS_Status per 10 ms slot of the grid that ran, no burst."""
    clock = SimulatedClock()
    bus = FakeBus()
    executor = CyclicExecutor(clock, PERIOD_NS, 500_000, 10, CycleStats(200), 10**9)
    controller = FakeController(clock)
    service = ControllerService(executor, controller, FakeInputPort(), FakeOutputPort(),
                                lambda: FakeBus(), bus, ServiceTiming(status_period_ns=10_000_000))
    for stall_ns in [0] * 20 + [50_000_000]:
        clock.inject_stall_ns(stall_ns)
    service.run(max_cycles=60)
    slots = [inputs.cycle for inputs in controller.inputs]
    buckets = {slot * PERIOD_NS // 10_000_000 for slot in slots}
    assert len(sent_ids(bus, STATUS_ID)) == len(buckets)
    assert executor.counters.missed_slots > 0
    service.shutdown()


def test_shutdown_twice_sends_the_zero_currents_once(rig: Rig) -> None:
    """A second shutdown neither re-opens the bus nor sends again."""
    rig.service.run(max_cycles=2)
    assert rig.service.shutdown()
    sent = len(rig.bus.sent)
    assert rig.service.shutdown()
    assert len(rig.bus.sent) == sent and len(rig.buses) == 1
