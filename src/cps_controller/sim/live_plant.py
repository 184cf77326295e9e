"""The simulated machine in real time on a live bus: the body of the ``plant`` command.

The plant node (valve drivers, cylinder, sensors) and the scenario's operator run on the same
cyclic executor as the controller, one cycle per period: drain the bus (the controller's
currents reach the drivers), send the sensor frames and the joystick frame due, then integrate
one period. Scenario time starts at the first frame seen from the controller (``wait``) so the
bench does not depend on which process starts first; :meth:`LivePlant.report` is what it
observed: samples of position and driver currents, the controller states seen in CPS_Status
with their times, driver time-outs and frame counters.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import can
import structlog

from cps_controller.canio.contract import Contract
from cps_controller.canio.endpoints import Accepted
from cps_controller.config import CpsConfig, load_config
from cps_controller.core.types import ControlState
from cps_controller.runtime.executor import Tick
from cps_controller.sim.machine import Machine
from cps_controller.sim.scenario import Scenario

log = structlog.get_logger("cps_controller.plant")

CLOSED_OPENING = 0.01  # a poppet below 1 % opening counts as closed in the report


MAX_CATCH_UP_STEPS = 200  # integrate at most 0.3 s of missed slots at once (a long VM stall)


FEED_EPS_S = 1e-6  # fed before the slot it is stamped at; > the 0.24 us resolution of time.time()


class LivePlant:
    """The per-cycle body of the plant process; records observations for the report."""

    def __init__(self, machine: Machine, contract: Contract, bus: can.BusABC, wait: bool,
                 duration_s: float, sample_every: int,
                 wall_clock: Callable[[], float] = time.time) -> None:
        self.machine = machine
        self.wall_clock = wall_clock  # the clock of the frames' receive timestamps (s)
        self.bus = bus
        self.wait = wait
        self.duration_s = duration_s
        self.sample_every = max(1, sample_every)
        self.period_s = machine.node.period_s
        # None: the machine's DBC has no status message (no frame is classified as one)
        self._status_rx = (contract.receiver("status") if "status" in contract.groups
                           else None)
        self._contract = contract  # group_of: 11-bit, 29-bit and J1939 IDs alike
        self.started_at_s: float | None = None  # executor time when scenario time began
        self.plant_time_s = 0.0
        self.stop_reason: str | None = None
        self.samples: list[list[float]] = []
        self.states: list[list[float]] = []  # [scenario time, state] at each change
        self.status_times_s: list[float] = []
        self.status_rejected = 0
        self.last_state: int | None = None
        self.send_errors = 0
        self.recv_errors = 0
        self.cycles = 0
        self._closed = False
        self.closed_at_s: float | None = None
        self.position_at_closed_m: float | None = None
        self.last_currents_at_s: float | None = None
        self.last_command_ma: tuple[float, float, float, float] | None = None
        self.last_command_position_m: float | None = None

    def scenario_time(self, tick_time_s: float) -> float:
        return 0.0 if self.started_at_s is None else tick_time_s - self.started_at_s

    def request_stop(self, reason: str) -> None:
        """Stop at the next cycle (a signal handler's call); the first reason stands."""
        if self.stop_reason is None:
            self.stop_reason = reason

    def __call__(self, tick: Tick) -> None:
        node = self.machine.node
        frames: list[can.Message] = []
        try:
            while True:
                msg = self.bus.recv(0.0)
                if msg is None:
                    break
                frames.append(msg)
        except Exception as err:  # the bench must keep simulating; counted and logged
            self.recv_errors += 1
            log.error("plant_bus_error", operation="recv", error=repr(err))
        if self.started_at_s is None:
            if self.wait and not any(
                    self._group(m) in ("currents", "status") for m in frames):
                self._pre_roll(tick)
                return
            self.started_at_s = tick.time_s
            log.info("scenario_started", scenario=self.machine.scenario.name,
                     waited_s=round(tick.time_s, 3))
        now_s = self.scenario_time(tick.time_s)
        # Frames drained now reached the bus while this process was not running: within the
        # last period normally, over the whole stall after a stall of this process. Each reaches the
        # drivers at the time it reached the bus (its receive timestamp), fed in between the
        # catch-up steps of the missed slots, so a stall of the *simulator* does not look like
        # a silent controller to the drivers' 20 ms time-out. A silent controller (or a stall
        # of every process at once) still leaves no frames, and the drivers time out.
        arrivals_s = self._arrival_times(frames, now_s, min(self.plant_time_s, now_s))
        fed = 0
        # Slots the executor skipped (a stall) still pass in the machine: integrate them.
        steps = 0
        while self.plant_time_s + 0.5 * self.period_s < now_s and steps < MAX_CATCH_UP_STEPS:
            fed = self._feed(frames, arrivals_s, fed, self.plant_time_s)
            node.advance(self.plant_time_s)
            # Per step: a stalled cycle can hold a command and the time-out after it.
            self._note_closed(self.plant_time_s)
            self.plant_time_s += self.period_s
            steps += 1
        self.plant_time_s = now_s
        self._feed(frames, arrivals_s, fed, now_s)
        plant = self.machine.plant
        out = node.sense(now_s)
        out.extend(self.machine.operator.frames(now_s, plant.position_m))
        for msg in out:
            try:
                self.bus.send(msg)
            except Exception as err:  # counted; the next cycle tries again
                self.send_errors += 1
                if self.send_errors == 1:
                    log.error("plant_bus_error", operation="send", error=repr(err))
        node.advance(now_s)
        self.plant_time_s = now_s + self.period_s
        self._note_closed(now_s)
        if self.cycles % self.sample_every == 0:
            currents = node.driver_currents_ma
            self.samples.append([round(now_s, 6), plant.position_m, plant.velocity_m_s,
                                 *currents])
        self.cycles += 1
        if now_s >= self.duration_s:
            self.stop_reason = "duration"

    def _note_closed(self, time_s: float) -> None:
        """Record when the valves closed (``closed_at_s``), after the step at ``time_s``.

        Valves closed: no driver current and every poppet below 1 % opening (they close with
        the valve's response time after the current goes).
        """
        node, plant = self.machine.node, self.machine.plant
        closed = not any(node.driver_currents_ma) and max(plant.openings()) < CLOSED_OPENING
        if closed and not self._closed:
            self.closed_at_s = time_s
            self.position_at_closed_m = plant.position_m
        self._closed = closed

    def _arrival_times(self, frames: list[can.Message], now_s: float,
                       earliest_s: float) -> list[float]:
        """The scenario time (s) each drained frame reached the bus, in drain order.

        From the frame's receive timestamp (wall clock: python-can's virtual bus in the hub,
        the kernel on SocketCAN), mapped onto scenario time through the wall clock read now.
        Clamped to [earliest_s, now_s] and kept non-decreasing, so a frame without a usable
        timestamp (0, or another clock) falls back to ``earliest_s``, the time the machine's
        physics had reached when the drain began.
        """
        if not frames:
            return []
        offset_s = now_s - self.wall_clock()
        times: list[float] = []
        previous_s = earliest_s
        for msg in frames:
            arrival_s = min(max(msg.timestamp + offset_s, previous_s), now_s)
            times.append(arrival_s)
            previous_s = arrival_s
        return times

    def _feed(self, frames: list[can.Message], arrivals_s: list[float], start: int,
              until_s: float) -> int:
        """Give the drivers (and the status monitor) the frames from ``start`` on that reached
        the bus by ``until_s``; returns the index of the first frame not fed."""
        node = self.machine.node
        index = start
        while index < len(frames) and arrivals_s[index] <= until_s + FEED_EPS_S:
            msg, arrival_s = frames[index], arrivals_s[index]
            node.on_frame(msg, arrival_s)
            group = self._group(msg)
            if group == "currents":
                # The time the drivers got it (their time-out counts from there), not the
                # wall time of this drain: after a plant stall the two differ by the stall.
                self.last_currents_at_s = arrival_s
                self.last_command_ma = node.currents_at(arrival_s)
                self.last_command_position_m = self.machine.plant.position_m
            elif group == "status":
                self._on_status(msg, arrival_s)
            index += 1
        return index

    def _group(self, msg: can.Message) -> str | None:
        return self._contract.group_of(msg.arbitration_id, msg.is_extended_id)

    def _pre_roll(self, tick: Tick) -> None:
        """While waiting: the sensors at scenario time 0 and a neutral, enabled joystick.

        So the controller's first cycle already sees fresh inputs, as in a lockstep run where
        the machine's frames of cycle 0 precede the controller's first step.
        """
        out = self.machine.node.sense(0.0)
        if tick.slot % round(self.machine.operator.period_s / self.period_s) == 0:
            out.extend(sender.frame({"deflection": 0.0, "enable": 1.0}, 0.0)
                       for sender in self.machine.operator.senders)
        for msg in out:
            try:
                self.bus.send(msg)
            except Exception:  # counted; the bench may not be up yet
                self.send_errors += 1

    def _on_status(self, msg: can.Message, now_s: float) -> None:
        if self._status_rx is None:
            return
        result = self._status_rx.accept(msg, now_s)
        if not isinstance(result, Accepted):
            self.status_rejected += 1
            return
        self.status_times_s.append(round(now_s, 6))
        value = result.values.get("state", math.nan)
        state = int(value) if value == value else -1
        if state != self.last_state:
            self.last_state = state
            self.states.append([round(now_s, 6), state])

    def report(self) -> dict[str, Any]:
        node = self.machine.node
        plant = self.machine.plant
        names = {int(s): s.name for s in ControlState}
        return {
            "scenario": self.machine.scenario.name,
            "pid": os.getpid(),
            "stop_reason": self.stop_reason,
            "started": self.started_at_s is not None,
            "duration_s": round(self.plant_time_s, 6),
            "cycles": self.cycles,
            "final_position_m": plant.position_m,
            "final_velocity_m_s": plant.velocity_m_s,
            "driver_timeout_at_s": node.last_timeout_at_s,
            "driver_timeouts": node.counters.driver_timeouts,
            "valves_closed_at_s": self.closed_at_s,
            "position_at_closed_m": self.position_at_closed_m,
            "position_at_timeout_m": node.position_at_last_timeout_m,
            "last_currents_at_s": self.last_currents_at_s,
            "last_command_ma": None if self.last_command_ma is None else list(
                self.last_command_ma),
            "position_at_last_command_m": self.last_command_position_m,
            "driver_currents_ma": list(node.driver_currents_ma),
            "node_counters": asdict(node.counters),
            "status_rejected": self.status_rejected,
            "status_times_s": self.status_times_s,
            "states": [[t, names.get(int(s), str(int(s)))] for t, s in self.states],
            "send_errors": self.send_errors,
            "recv_errors": self.recv_errors,
            "sample_columns": ["t_s", "position_m", "velocity_m_s", "pa_ma", "at_ma", "pb_ma",
                               "bt_ma"],
            "samples": self.samples,
        }


def load_machine_config(scenario: Scenario, config: Path | None,
                        overrides: list[str]) -> CpsConfig:
    if config is None:
        return scenario.load_parameters(overrides)
    return load_config(config, scenario.parameter_overrides(overrides))


def write_report(path: Path, report: dict[str, Any]) -> None:
    # Write then rename, so a reader never sees half a file.
    temporary = path.with_suffix(path.suffix + ".tmp")
    temporary.write_text(json.dumps(report), encoding="utf-8")
    temporary.replace(path)

