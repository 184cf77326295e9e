"""The arm on a live bus, in lockstep here (runtime/arm_service.py, sim/arm/live_plant.py): the
``run`` body and the ``plant`` body exchange frames over python-can's virtual bus, cycle by cycle
on a simulated clock, and the arm moves as in simulate; a stall stops every axis."""

from __future__ import annotations

import itertools
from pathlib import Path

import can
import pytest

from cps_controller.core.flags import STALL
from cps_controller.core.types import ControlState as S
from cps_controller.cycle.arm_parts import build_arm_parts
from cps_controller.runtime.arm_service import ArmService, build_arm_service
from cps_controller.runtime.clock import SimulatedClock
from cps_controller.runtime.executor import Tick
from cps_controller.sim.arm.live_plant import ArmLivePlant
from cps_controller.sim.arm.machine import build_arm_machine
from cps_controller.sim.arm.scenario import load_arm_scenario

SCENARIO = Path(__file__).resolve().parents[1] / "config" / "scenarios" / "boom_down_stick_in.toml"
_channels = itertools.count()


def _pair(duration_s: float = 3.0) -> tuple[ArmService, ArmLivePlant, list[can.BusABC]]:
    scenario = load_arm_scenario(SCENARIO, [f"duration_s={duration_s}"])
    channel = f"arm-live-{next(_channels)}"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(2)]
    controller_parts = build_arm_parts(scenario.load_arm())
    plant_parts = build_arm_parts(scenario.load_arm())
    service = build_arm_service(controller_parts, bus=buses[0], clock=SimulatedClock())
    plant = ArmLivePlant(build_arm_machine(scenario, plant_parts), plant_parts, buses[1],
                         wait=False, duration_s=duration_s)
    return service, plant, buses


def _run(service: ArmService, plant: ArmLivePlant, cycles: int,
         faults_at: dict[int, int] | None = None) -> list[tuple[S, ...]]:
    states = []
    period = service.parts.axes[0].period.s
    for k in range(cycles):
        tick = Tick(slot=k, cycles=k, time_s=k * period,
                    external_faults=(faults_at or {}).get(k, 0))
        plant(tick)
        service.cycle(tick)
        states.append(tuple(service._last))
    return states


@pytest.fixture
def pair():
    service, plant, buses = _pair()
    yield service, plant
    for bus in buses:
        bus.shutdown()


def test_the_live_bodies_move_the_arm_as_the_scenario_says(pair) -> None:
    service, plant = pair
    start = {a.name: a.plant.position_m for a in plant.machine.axes}
    states = _run(service, plant, 2000)  # 3 s
    boom, stick = plant.machine.axes[0].plant, plant.machine.axes[1].plant
    assert boom.position_m < start["boom"] - 0.2  # lowered, in II
    assert stick.position_m > start["stick"] + 0.3  # crowded
    assert any(s[0] is S.II for s in states)
    assert service.counters.bus_errors == 0
    assert plant.machine.pump_input.accepted > 0 and plant.machine.pump_input.rejected == 0
    assert all(a.node.counters.currents_rejected == 0 for a in plant.machine.axes)


def test_a_stall_holds_every_axis_safe_and_none_restarts_deflected(pair) -> None:
    service, plant = pair
    states = _run(service, plant, 1500, faults_at=dict.fromkeys(range(1000, 1010), STALL))
    assert all(s is S.SAFE for s in states[1005])
    assert all(s is S.O for s in states[-1])  # levers still deflected: the interlock holds


def test_a_failing_bus_is_a_bus_error_and_every_axis_goes_safe(pair) -> None:
    service, plant = pair
    _run(service, plant, 900)
    real = service.bus

    class Broken:
        def send(self, msg: can.Message) -> None:
            raise can.CanOperationError("send failed")

        def recv(self, timeout: float = 0.0) -> can.Message | None:
            return None

        def shutdown(self) -> None:
            pass

    service.bus = Broken()
    service._reopen = lambda: real
    states = _run(service, plant, 3)
    assert service.counters.bus_errors == 1
    assert all(s is S.SAFE for s in states[-1])


def test_frames_queued_before_the_loop_are_dropped_not_taken_as_fresh(pair) -> None:
    """The arm's `run` drops what set-up left queued (runtime/backlog.py), as `run` does for
    one cylinder: those frames are older than the loop. The loop then takes only new ones."""
    service, plant = pair
    period = service.parts.axes[0].period.s
    for k in range(5):  # the machine's frames of five cycles, queued before the loop
        plant(Tick(slot=k, cycles=k, time_s=k * period, external_faults=0))
    queued = service.discard_backlog()
    assert queued > 0
    assert service.counters.frames_discarded_at_start == queued
    assert service.bus.recv(0.0) is None  # nothing left for the first cycle
    assert service.discard_backlog() == 0


def test_a_receive_error_while_dropping_the_backlog_is_a_bus_error(pair) -> None:
    service, _plant = pair

    class Broken:
        def recv(self, timeout: float = 0.0) -> can.Message | None:
            raise can.CanOperationError("recv failed")

        def shutdown(self) -> None:
            pass

    service.bus = Broken()
    assert service.discard_backlog() == 0
    assert service.counters.bus_errors == 1
