"""The live plant's cycle body (``cps-controller plant``) on a fake bus and a simulated clock.

What is checked: frames drained after a stall of the plant process reach the valve drivers at
the time they reached the bus, so a simulator stall is not a silent controller; a controller
that really was silent still lets the drivers time out.
"""

from __future__ import annotations

from pathlib import Path

import can
import pytest

from cps_controller.canio.contract import Contract
from cps_controller.cycle.parts import characteristic_from_config
from cps_controller.runtime.executor import Tick
from cps_controller.sim.live_plant import LivePlant
from cps_controller.sim.machine import build_machine
from cps_controller.sim.scenario import load_scenario

SCENARIOS = Path(__file__).resolve().parents[1] / "config" / "scenarios"
WALL_AT_START_S = 1.7e9  # the wall clock (receive timestamps) at scenario time 0
OPEN_MA = {"current_pa": 600.0, "current_at": 0.0, "current_pb": 0.0, "current_bt": 600.0}
STALL_S = 0.060  # three times the drivers' 20 ms time-out


class FakeBus:
    """Frames queued by the test come out of ``recv``; what the plant sends is kept."""

    def __init__(self) -> None:
        self.queue: list[can.Message] = []
        self.sent: list[can.Message] = []

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return self.queue.pop(0) if self.queue else None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append(msg)


class Rig:
    """A compressive-scenario plant driven tick by tick; the test plays the controller."""

    def __init__(self) -> None:
        scenario = load_scenario(SCENARIOS / "compressive.toml")
        cfg = scenario.load_parameters()
        self.contract = Contract.from_config(cfg)
        machine = build_machine(scenario, cfg, self.contract, characteristic_from_config(cfg))
        self.period_s = cfg.cycle.period_s
        self.driver_timeout_s = cfg.plant.driver_timeout_ms * 1e-3
        self.bus = FakeBus()
        self.now_s = 0.0
        self.plant = LivePlant(machine, self.contract, self.bus, True, 10.0, 1,  # type: ignore[arg-type]
                               wall_clock=lambda: WALL_AT_START_S + self.now_s)
        self.currents = self.contract.sender("currents")
        self.slot = 0

    def command(self, sent_at_s: float, stamped: bool = True) -> None:
        """The controller's currents frame, received at scenario time ``sent_at_s``."""
        msg = self.currents.frame(OPEN_MA)
        msg.timestamp = WALL_AT_START_S + sent_at_s if stamped else 0.0
        self.bus.queue.append(msg)

    def tick(self, time_s: float) -> None:
        self.now_s = time_s
        self.slot = round(time_s / self.period_s)
        self.plant(Tick(slot=self.slot, time_s=time_s))

    def run_normally(self, cycles: int) -> None:
        """Cycles on time, one command per period, received just before each tick."""
        for _ in range(cycles):
            started = self.plant.started_at_s is not None
            time_s = (self.slot + 1) * self.period_s if started else 0.0
            self.command(time_s)
            self.tick(time_s)

    @property
    def timeout_cycles(self) -> int:
        return self.plant.machine.node.counters.driver_timeout_cycles


def stall_with_commands(rig: Rig, stamped: bool) -> float:
    """The plant process misses STALL_S while the controller keeps commanding every period;
    the frames queue up and are drained at once. Returns the last frame's send time (s)."""
    start_s = rig.slot * rig.period_s
    sends = [start_s + k * rig.period_s for k in range(1, round(STALL_S / rig.period_s) + 1)]
    for sent_at_s in sends:
        rig.command(sent_at_s, stamped)
    rig.tick(sends[-1])
    return sends[-1]


def test_a_plant_stall_does_not_time_out_drivers_the_controller_kept_feeding() -> None:
    rig = Rig()
    rig.run_normally(20)
    assert rig.plant.started_at_s == 0.0 and rig.timeout_cycles == 0
    last_sent_s = stall_with_commands(rig, stamped=True)
    assert rig.timeout_cycles == 0
    assert rig.plant.machine.node.counters.driver_timeouts == 0
    assert rig.plant.last_currents_at_s == pytest.approx(last_sent_s)
    assert rig.plant.last_command_ma == tuple(OPEN_MA.values())


def test_frames_without_a_usable_timestamp_are_fed_when_the_stall_began() -> None:
    """The fallback (timestamp 0): every frame at the start of the drain, as if the
    controller had fallen silent for the stall; the drivers time out. This is the failure the
    timestamps prevent, so this test also shows the first one can fail."""
    rig = Rig()
    rig.run_normally(20)
    stall_with_commands(rig, stamped=False)
    assert rig.timeout_cycles > 0
    assert rig.plant.machine.node.counters.driver_timeouts == 1


def test_a_silent_controller_during_a_plant_stall_still_times_out_the_drivers() -> None:
    """Only one frame in the whole stall, at its end: the drivers were without a command for
    longer than their time-out, and they must have let the valves close."""
    rig = Rig()
    rig.run_normally(20)
    end_s = rig.slot * rig.period_s + STALL_S
    rig.command(end_s)
    rig.tick(end_s)
    missed_slots = round((STALL_S - rig.driver_timeout_s) / rig.period_s)
    assert rig.timeout_cycles >= missed_slots - 1
    assert rig.plant.machine.node.counters.driver_timeouts == 1


def test_receive_timestamps_out_of_range_are_clamped_into_the_drain_window() -> None:
    """A timestamp from another clock (far future or past) cannot put a frame outside the
    stretch the drain covers, and the feed order stays the drain order."""
    rig = Rig()
    rig.run_normally(5)
    earliest_s = rig.slot * rig.period_s
    now_s = earliest_s + 0.010
    rig.now_s = now_s
    frames = [rig.currents.frame(OPEN_MA) for _ in range(4)]
    for msg, stamp in zip(frames, (0.0, WALL_AT_START_S + earliest_s + 0.006,
                                   WALL_AT_START_S + earliest_s + 0.003, 4e9), strict=True):
        msg.timestamp = stamp
    times = rig.plant._arrival_times(frames, now_s, earliest_s)
    # abs=1 us: a float near 1.7e9 s resolves 0.24 us.
    assert times == pytest.approx([earliest_s, earliest_s + 0.006, earliest_s + 0.006, now_s],
                                  abs=1e-6)


def test_two_time_out_episodes_inside_one_stalled_cycle_are_both_reported() -> None:
    """One drain after a 100 ms plant stall holds: 40 ms of controller silence, one command,
    silence again. The drivers timed out twice, and the report's latest time-out is the one
    after that command (the SIGKILL bench test's "timed out >= 20 ms after the last command")."""
    rig = Rig()
    rig.run_normally(20)
    start_s = rig.slot * rig.period_s
    command_s = start_s + 0.040
    rig.command(command_s)
    rig.tick(start_s + 0.100)
    report = rig.plant.report()
    assert report["driver_timeouts"] == 2
    assert report["node_counters"]["driver_timeouts"] == 2
    assert report["last_currents_at_s"] == pytest.approx(command_s, abs=1e-6)
    timeout_after_s = report["driver_timeout_at_s"] - command_s
    assert rig.driver_timeout_s <= timeout_after_s <= rig.driver_timeout_s + 2 * rig.period_s
    assert report["position_at_timeout_m"] is not None


def test_valves_closing_again_inside_one_stalled_cycle_are_reported_after_that_time_out() -> None:
    """Valves already closed by a silent controller; then one drain after a 100 ms plant stall
    holds one command and the silence after it: the report's closing time is the one after
    that command's time-out (the SIGKILL socketcan test's "closed after the time-out"), not
    the earlier closing."""
    rig = Rig()
    rig.run_normally(20)
    for _ in range(round(0.100 / rig.period_s)):  # silence: time-out, the valves close
        rig.tick((rig.slot + 1) * rig.period_s)
    first_closed_s = rig.plant.closed_at_s
    assert first_closed_s is not None
    start_s = rig.slot * rig.period_s
    command_s = start_s + 0.040
    rig.command(command_s)
    rig.tick(start_s + 0.100)
    report = rig.plant.report()
    assert report["driver_timeout_at_s"] > command_s
    assert report["valves_closed_at_s"] >= report["driver_timeout_at_s"] > first_closed_s
    assert report["position_at_closed_m"] is not None
