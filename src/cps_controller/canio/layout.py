"""The input port's general layout: a machine's messages, not our one-message-per-group.

:class:`InputLayout` says, for any resolved contract, which input message fills which slot of
the port and where every role's value sits (slot, index), and assembles the core's ``Inputs``
from the slots. What it adds to the one-message case (``port.InputPort``'s own fast path):

- a group may come in several messages (A and B pressures apart): its age is the oldest of its
  messages' ages, each scaled by the group's configured timeout over the message's own
  (``[can.messages.<Name>] timeout_ms``), so the core's one staleness limit per group trips
  when any message is older than its own limit; a rejection in any message flags the group;
- a sensor-status role the DBC does not have reads OK while its pressure's message has
  arrived (not available before); no position message: position and velocity NaN, age inf;
- a pressure that is an invalid reading of an accepted J1939 frame (:mod:`.resolve`) is NaN
  with its sensor status ERROR (NOT_AVAILABLE for J1939's "not available"), whatever a
  status signal says: the core flags that one sensor, the frame's other readings are used.

Real-time safe: :meth:`InputLayout.assemble` never raises and builds no dict.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from cps_controller.canio.contract import GROUPS, OUTPUT_GROUPS, Contract
from cps_controller.canio.endpoints import FrameReceiver, ReadingFault
from cps_controller.core.types import INF, Inputs, SensorStatus
from cps_controller.units import BAR_TO_PA, MM_TO_M

_NAN = math.nan
_OK = int(SensorStatus.OK)
_ERROR = int(SensorStatus.ERROR)
_NOT_AVAILABLE = int(SensorStatus.NOT_AVAILABLE)
_NO_SLOT = (-1, 0)
# The supply's fields of Inputs are 12..17 (pressure_s_pa .. supply_e2e_error): a literal
# slice, which the type checker follows field by field.
assert Inputs._fields[12:18] == ("pressure_s_pa", "pressure_t_pa", "status_s", "status_t",
                                 "supply_age_s", "supply_e2e_error")
_PRESSURES = (("pressure_a", "status_a"), ("pressure_b", "status_b"),
              ("pressure_s", "status_s"), ("pressure_t", "status_t"))


class InputLayout:
    """Slots (one per input message), role locations and group ages of a contract."""

    def __init__(self, contract: Contract) -> None:
        self.receivers: list[FrameReceiver] = []
        self.slot_groups: list[str] = []
        self.slot_names: list[str] = []
        self.slot_keys: list[int] = []
        self._loc: dict[str, tuple[int, int]] = {}
        self._group_slots: dict[str, tuple[tuple[int, float], ...]] = {}
        keys = {codec.name: key for key, (_g, codec) in contract.messages_by_key().items()}
        for group in GROUPS:
            if group in OUTPUT_GROUPS or group not in contract.groups:
                self._group_slots[group] = ()
                continue
            slots: list[tuple[int, float]] = []
            configured = contract.timeouts_s[group]
            for receiver in contract.receivers(group):
                slot = len(self.receivers)
                self.receivers.append(receiver)
                self.slot_groups.append(group)
                self.slot_names.append(receiver.codec.name)
                self.slot_keys.append(keys[receiver.codec.name])
                for index, role in enumerate(receiver.roles):
                    self._loc[role] = (slot, index)
                slots.append((slot, configured / receiver.timeout_s))
            self._group_slots[group] = tuple(slots)
        self._joystick = self._group_slots["joystick"]
        self._chamber = self._group_slots["chamber"]
        self._supply = self._group_slots["supply"]
        self._position = self._group_slots["position"]
        self._driver = self._group_slots["driver"]
        loc = self._loc.get
        self._deflection = loc("deflection", _NO_SLOT)
        self._enable = loc("enable", _NO_SLOT)
        self._pressures = tuple((loc(p, _NO_SLOT), loc(s, _NO_SLOT)) for p, s in _PRESSURES)
        # Per pressure: (its receiver, its index) where it may be an invalid reading, else None.
        self._readings: tuple[tuple[FrameReceiver, int] | None, ...] = tuple(
            self._reading_at(loc(p, _NO_SLOT)) for p, _s in _PRESSURES)
        self._x = loc("position", _NO_SLOT)
        self._v = loc("velocity", _NO_SLOT)
        self._driver_at = tuple(loc(role, _NO_SLOT) for role in GROUPS["driver"])

    def _reading_at(self, where: tuple[int, int]) -> tuple[FrameReceiver, int] | None:
        if where[0] < 0:
            return None
        receiver = self.receivers[where[0]]
        return (receiver, where[1]) if where[1] in receiver.readings else None

    @property
    def has_readings(self) -> bool:
        """True when some pressure may be an invalid reading of its own (a J1939 message)."""
        return any(reading is not None for reading in self._readings)

    @property
    def uniform_ages(self) -> bool:
        """True when every message's timeout is its group's (ages need no scaling)."""
        return all(scale == 1.0 for slots in self._group_slots.values() for _s, scale in slots)

    def supply_source(self) -> tuple[tuple[int, int, float], ...] | None:
        """What the supply's part of the inputs is made of: per supply slot (the identity of its
        receiver, 0, its age scale), then where p_S, p_T and their statuses sit (the identity
        of the receiver, the index in its roles, 0.0; (-1, 0, 0.0) where the DBC has none);
        None when a supply pressure may be an invalid J1939 reading. Two layouts with equal
        sources over shared receivers fed the same frames give the same supply part
        (:meth:`assemble`'s ``supply_from``)."""
        if self._readings[2] is not None or self._readings[3] is not None:
            return None
        receivers = self.receivers

        def at(where: tuple[int, int]) -> tuple[int, int, float]:
            return (-1, 0, 0.0) if where[0] < 0 else (id(receivers[where[0]]), where[1], 0.0)

        return (*((id(receivers[slot]), 0, scale) for slot, scale in self._supply),
                *(at(where) for pair in self._pressures[2:] for where in pair))

    @staticmethod
    def _age(slots: tuple[tuple[int, float], ...], times: Sequence[float | None],
             time_s: float) -> float:
        if not slots:
            return INF
        age = 0.0
        for slot, scale in slots:
            t = times[slot]
            if t is None:
                return INF
            scaled = (time_s - t) * scale
            if scaled > age:
                age = scaled
        return age

    @staticmethod
    def _flag(slots: tuple[tuple[int, float], ...], rejected: Sequence[bool]) -> bool:
        return any(rejected[slot] for slot, _scale in slots)

    def assemble(self, latest: Sequence[tuple[float, ...] | None],
                 times: Sequence[float | None], rejected: Sequence[bool], cycle: int,
                 time_s: float, supply_from: Inputs | None = None) -> Inputs:
        """The core's inputs from the slots (values in the controller's units).

        ``supply_from``: inputs assembled by a layout of the same :meth:`supply_source` in
        this cycle; their supply part (p_S, p_T, statuses, age, flag) is taken as it is.
        """

        def value(where: tuple[int, int]) -> float | None:
            if where[0] < 0:
                return None
            row = latest[where[0]]
            return None if row is None else row[where[1]]

        deflection = value(self._deflection)
        enable = value(self._enable)
        readings: list[float] = []
        statuses: list[int] = []
        pressures = self._pressures if supply_from is None else self._pressures[:2]
        for (pressure_at, status_at), reading in zip(pressures, self._readings, strict=False):
            pressure = value(pressure_at)
            readings.append(_NAN if pressure is None else pressure * BAR_TO_PA)
            faults = None if reading is None else reading[0].last_faults
            if faults is not None and reading is not None and reading[1] in faults:
                # an invalid reading: that sensor's status, as a status signal would say
                statuses.append(_NOT_AVAILABLE if faults[reading[1]]
                                is ReadingFault.J1939_NOT_AVAILABLE else _ERROR)
            elif status_at[0] >= 0:
                status = value(status_at)
                statuses.append(_NOT_AVAILABLE if status is None else int(status))
            else:
                statuses.append(_NOT_AVAILABLE if pressure is None else _OK)
        x_mm = value(self._x)
        v_mm_s = value(self._v)
        driver = [value(where) for where in self._driver_at]
        age, flag = self._age, self._flag
        if supply_from is None:
            supply = (readings[2], readings[3], statuses[2], statuses[3],
                      age(self._supply, times, time_s), flag(self._supply, rejected))
        else:
            supply = supply_from[12:18]
        inputs: Inputs = tuple.__new__(Inputs, (
            cycle, time_s, 0.0 if deflection is None else deflection,
            False if enable is None else enable >= 0.5,
            age(self._joystick, times, time_s), flag(self._joystick, rejected),
            readings[0], readings[1], statuses[0], statuses[1],
            age(self._chamber, times, time_s), flag(self._chamber, rejected),
            *supply,
            0,
            _NAN if x_mm is None else x_mm * MM_TO_M, _NAN if v_mm_s is None else v_mm_s * MM_TO_M,
            age(self._position, times, time_s),
            *(_NAN if d is None else d for d in driver[:4]),
            0 if driver[4] is None else int(driver[4]),
            age(self._driver, times, time_s), flag(self._driver, rejected), 1.0,
        ))
        return inputs
