"""Ports between the bus and the core: frames -> ``Inputs``, ``Outputs`` -> frames.

The shell drains the bus and calls :meth:`InputPort.feed` for every frame with its own clock
(log timestamp in replay, simulated time in lockstep, monotonic clock live), then
:meth:`InputPort.snapshot` once per cycle. Nothing here raises on bad input: a bad frame is a
counter and an ``*_e2e_error`` flag in the next snapshot. All methods are real-time safe.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import can

from cps_controller.canio.contract import (
    GROUPS,
    OUTPUT_GROUPS,
    Accepted,
    Contract,
    FrameReceiver,
    RejectReason,
)
from cps_controller.config import BAR_TO_PA, KN_TO_N, CpsConfig
from cps_controller.core.types import INF, Inputs, Outputs, SensorStatus

_INPUT_GROUPS: tuple[str, ...] = ("joystick", "chamber", "supply")


@dataclass(slots=True)
class PortCounters:
    """What an input port saw since it was built; every field is a frame count.

    ``accepted`` per group; one counter per rejection kind; frames of our own output groups
    (``own_output``); foreign frames by kind (error, remote, FD, 29-bit ID).
    """

    accepted: dict[str, int] = field(default_factory=lambda: dict.fromkeys(GROUPS, 0))
    wrong_dlc: int = 0
    unknown_id: int = 0
    bad_crc: int = 0
    repeated_counter: int = 0
    counter_jump: int = 0
    decode_error: int = 0
    out_of_range: int = 0
    own_output: int = 0
    error_frame: int = 0
    remote_frame: int = 0
    fd_frame: int = 0
    extended_id: int = 0

    @property
    def rejected(self) -> int:
        """Frames of known groups that failed a check."""
        return sum(getattr(self, reason.value) for reason in RejectReason)

    def as_dict(self) -> dict[str, int]:
        """Flat ``name -> count`` (``accepted_<group>`` for the per-group counts)."""
        result = {f"accepted_{group}": count for group, count in self.accepted.items()}
        for item in fields(self):
            if item.name != "accepted":
                result[item.name] = getattr(self, item.name)
        return result


class InputPort:
    """Classifies, checks and decodes received frames; assembles ``Inputs`` per cycle.

    Values keep the latest accepted frame of each group. Ages count from the time of the last
    accepted frame of that group (``inf`` if none). Position frames are checked and counted but
    are not part of ``Inputs``; frames of our own outputs are counted as ``own_output``.
    """

    def __init__(self, contract: Contract, cfg: CpsConfig | None = None) -> None:
        self.contract = contract
        self.cfg = cfg
        self.counters = PortCounters()
        self._receivers: dict[int, FrameReceiver] = {}
        self._own_ids: set[int] = set()
        for group in GROUPS:
            codec = contract.message(group)
            if group in OUTPUT_GROUPS:
                self._own_ids.add(codec.frame_id)
            else:
                self._receivers[codec.frame_id] = contract.receiver(group)
        self._values: dict[str, dict[str, float]] = {group: {} for group in GROUPS}
        self._time_s: dict[str, float] = {}
        self._rejected_since: dict[str, bool] = dict.fromkeys(GROUPS, False)

    def feed(self, msg: can.Message, time_s: float) -> None:
        """Take one received frame seen at ``time_s`` (s, the shell's clock). Never raises."""
        counters = self.counters
        if msg.is_error_frame:
            counters.error_frame += 1
            return
        if msg.is_remote_frame:
            counters.remote_frame += 1
            return
        if msg.is_fd:
            counters.fd_frame += 1
            return
        if msg.is_extended_id:
            counters.extended_id += 1
            return
        arbitration_id = msg.arbitration_id
        receiver = self._receivers.get(arbitration_id)
        if receiver is None:
            if arbitration_id in self._own_ids:
                counters.own_output += 1
            else:
                counters.unknown_id += 1
            return
        result = receiver.accept(msg, time_s)
        group = receiver.group
        if type(result) is Accepted:
            counters.accepted[group] += 1
            self._values[group] = result.values
            self._time_s[group] = time_s
        else:
            reason = result.reason.value  # type: ignore[union-attr]
            setattr(counters, reason, getattr(counters, reason) + 1)
            self._rejected_since[group] = True

    def age_s(self, group: str, time_s: float) -> float:
        """Seconds since the last accepted frame of ``group`` (inf if none)."""
        last = self._time_s.get(group)
        return INF if last is None else time_s - last

    def latest(self, group: str) -> dict[str, float]:
        """Values by role of the latest accepted frame of ``group`` (empty if none)."""
        return self._values[group]

    def snapshot(self, cycle: int, time_s: float) -> Inputs:
        """The core's inputs at ``time_s``; clears the per-cycle rejection flags. Never raises."""
        joystick = self._values["joystick"]
        chamber = self._values["chamber"]
        supply = self._values["supply"]
        rejected = self._rejected_since
        inputs = Inputs(
            cycle=cycle,
            time_s=time_s,
            deflection_percent=joystick.get("deflection", 0.0),
            enable=joystick.get("enable", 0.0) >= 0.5,
            joystick_age_s=self.age_s("joystick", time_s),
            joystick_e2e_error=rejected["joystick"],
            pressure_a_pa=_pa(chamber.get("pressure_a")),
            pressure_b_pa=_pa(chamber.get("pressure_b")),
            status_a=_status(chamber.get("status_a")),
            status_b=_status(chamber.get("status_b")),
            chamber_age_s=self.age_s("chamber", time_s),
            chamber_e2e_error=rejected["chamber"],
            pressure_s_pa=_pa(supply.get("pressure_s")),
            pressure_t_pa=_pa(supply.get("pressure_t")),
            status_s=_status(supply.get("status_s")),
            status_t=_status(supply.get("status_t")),
            supply_age_s=self.age_s("supply", time_s),
            supply_e2e_error=rejected["supply"],
        )
        for group in rejected:
            rejected[group] = False
        return inputs


def _pa(value_bar: float | None) -> float:
    return math.nan if value_bar is None else value_bar * BAR_TO_PA


def _status(value: float | None) -> int:
    return int(SensorStatus.NOT_AVAILABLE) if value is None else int(value)


class OutputPort:
    """Encodes the core's ``Outputs`` into the currents and status frames. Never raises."""

    def __init__(self, contract: Contract) -> None:
        self.contract = contract
        self._currents = contract.sender("currents")
        self._status = contract.sender("status")

    def currents_frame(self, outputs: Outputs, timestamp_s: float = 0.0) -> can.Message:
        """The four solenoid currents (mA), E2E-protected."""
        return self._currents.frame(
            {
                "current_pa": outputs.current_pa_ma,
                "current_at": outputs.current_at_ma,
                "current_pb": outputs.current_pb_ma,
                "current_bt": outputs.current_bt_ma,
            },
            timestamp_s,
        )

    def status_frame(
        self, outputs: Outputs, overruns: int, timestamp_s: float = 0.0
    ) -> can.Message:
        """State, fault flags (16 bits), load force (kN), metering xi, overruns (saturating)."""
        try:
            state = float(int(outputs.state))
            flags = float(int(outputs.fault_flags) & 0xFFFF)
        except (TypeError, ValueError, OverflowError):
            state, flags = math.nan, math.nan
        return self._status.frame(
            {
                "state": state,
                "fault_flags": flags,
                "load_force": outputs.load_force_n / KN_TO_N,
                "metering": outputs.metering,
                "overruns": overruns,
            },
            timestamp_s,
        )
