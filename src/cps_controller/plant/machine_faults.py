"""Faults inside the simulated machine: transducers that lie, poppets that stick, a pump that
loses pressure. The plant node applies them; the controller sees only their effect on the bus.

- :class:`SensorFault` changes what a transducer reports (bar, before encoding): stuck at the
  value it had at the start, a linear drift (bar/s), seeded spikes (+-amplitude on one sample
  in ``SPIKE_EVERY`` on average), a fixed out-of-range reading, or a status of 1 (error) /
  2 (not available). The plant's true pressure is not touched.
- :class:`ValveStuck` makes one poppet behave as if fully energised (stuck open, I_max) or not
  energised (stuck closed, 0 mA) whatever its driver commands; the valve's own hysteresis and
  lag still apply, so it moves to the stuck position at its response time.
- :class:`SupplyCollapse` sets the pump's supply pressure p_S to a lower value (Pa).

Each fault acts while ``start_s <= t < end_s`` (s, ``end_s = inf``: to the end of the run).
Real-time safe: the per-cycle methods never raise and allocate at most a small tuple.
This module never imports the controller's core.
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence
from dataclasses import dataclass, field

from cps_controller.plant.valves import VALVE_NAMES, Currents

SPIKE_EVERY = 20
STATUS_ERROR, STATUS_NOT_AVAILABLE = 1, 2
#: Signals of the sensor frames by transducer (role names of the CAN contract).
SENSOR_SIGNALS: dict[str, tuple[tuple[str, str], ...]] = {
    "chamber_a": (("pressure_a", "status_a"),),
    "chamber_b": (("pressure_b", "status_b"),),
    "supply_s": (("pressure_s", "status_s"),),
    "supply_t": (("pressure_t", "status_t"),),
    "supply": (("pressure_s", "status_s"), ("pressure_t", "status_t")),
}
_EPS_S = 1e-9


def _active(start_s: float, end_s: float, time_s: float) -> bool:
    return start_s - _EPS_S <= time_s < end_s - _EPS_S


@dataclass(slots=True)
class SensorFault:
    """A transducer fault; ``sensor`` is a key of :data:`SENSOR_SIGNALS`.

    ``mode``: stuck | drift | spikes | out_of_range | status_error | not_available;
    ``value``: drift rate (bar/s), spike amplitude (bar) or the out-of-range reading (bar).
    """

    sensor: str
    mode: str
    start_s: float
    end_s: float = math.inf
    value: float = math.nan
    seed: int = 0
    _frozen_bar: dict[str, float] = field(default_factory=dict)
    _rng: random.Random = field(default_factory=random.Random)

    def __post_init__(self) -> None:
        if self.sensor not in SENSOR_SIGNALS:
            raise ValueError(f"unknown sensor {self.sensor!r}; known: {sorted(SENSOR_SIGNALS)}")
        self._rng = random.Random(self.seed)

    @property
    def group(self) -> str:
        """The sensor frame it corrupts: ``chamber`` or ``supply``."""
        return "chamber" if self.sensor.startswith("chamber") else "supply"

    def apply(self, values: dict[str, float], time_s: float) -> None:
        """Change the readings in ``values`` (role -> bar / status) in place while active."""
        if not _active(self.start_s, self.end_s, time_s):
            return
        mode = self.mode
        for pressure_role, status_role in SENSOR_SIGNALS[self.sensor]:
            if mode == "stuck":
                values[pressure_role] = self._frozen_bar.setdefault(
                    pressure_role, values[pressure_role])
            elif mode == "drift":
                values[pressure_role] += self.value * (time_s - self.start_s)
            elif mode == "spikes":
                if self._rng.randrange(SPIKE_EVERY) == 0:
                    sign = 1.0 if self._rng.random() < 0.5 else -1.0
                    values[pressure_role] += sign * self.value
            elif mode == "out_of_range":
                values[pressure_role] = self.value
            elif mode == "status_error":
                values[status_role] = STATUS_ERROR
            elif mode == "not_available":
                values[status_role] = STATUS_NOT_AVAILABLE


@dataclass(frozen=True, slots=True)
class ValveStuck:
    """Poppet ``valve`` (PA, AT, PB or BT) stuck open (``stuck_open``) or closed."""

    valve: str
    stuck_open: bool
    start_s: float
    end_s: float = math.inf

    @property
    def index(self) -> int:
        return VALVE_NAMES.index(self.valve)


@dataclass(frozen=True, slots=True)
class SupplyCollapse:
    """The pump's supply pressure is ``pressure_pa`` (Pa, absolute) while active."""

    pressure_pa: float
    start_s: float
    end_s: float = math.inf


@dataclass(slots=True)
class PlantFaults:
    """Every plant-side fault of one run, applied by :class:`~cps_controller.plant.node.PlantNode`.

    ``max_current_ma`` is the current a stuck-open poppet behaves as if it had (I_max).
    """

    sensors: Sequence[SensorFault] = ()
    valves: Sequence[ValveStuck] = ()
    supply: Sequence[SupplyCollapse] = ()
    max_current_ma: float = 0.0
    _all_sensors: list[SensorFault] = field(default_factory=list, repr=False)
    _live_sensors: list[SensorFault] = field(default_factory=list, repr=False)

    def __post_init__(self) -> None:
        self._all_sensors = sorted(self.sensors, key=lambda f: f.start_s, reverse=True)
        self._live_sensors: list[SensorFault] = []

    def __bool__(self) -> bool:
        return bool(self.sensors or self.valves or self.supply)

    def advance(self, time_s: float) -> None:
        """Start the sensor faults due by ``time_s`` and retire those over (once per cycle),
        so the per-frame work is proportional to the faults acting now."""
        pending = self._all_sensors
        live = self._live_sensors
        while pending and pending[-1].start_s <= time_s + _EPS_S:
            live.append(pending.pop())
        if live and any(f.end_s <= time_s - _EPS_S for f in live):
            live[:] = [f for f in live if f.end_s > time_s - _EPS_S]

    def apply_sensors(self, group: str, values: dict[str, float], time_s: float) -> None:
        """Corrupt one sensor frame's readings (``group`` chamber or supply) in place."""
        for fault in self._live_sensors:
            if fault.group == group:
                fault.apply(values, time_s)

    def currents(self, commanded_ma: Currents, time_s: float) -> Currents:
        """What the poppets act on: the drivers' currents with stuck valves overridden."""
        if not self.valves:
            return commanded_ma
        out = list(commanded_ma)
        for stuck in self.valves:
            if _active(stuck.start_s, stuck.end_s, time_s):
                out[stuck.index] = self.max_current_ma if stuck.stuck_open else 0.0
        return (out[0], out[1], out[2], out[3])

    def supply_pa(self, nominal_pa: float, time_s: float) -> float:
        """The pump's supply pressure at ``time_s``: the lowest active collapse, else nominal."""
        pressure = nominal_pa
        for collapse in self.supply:
            if _active(collapse.start_s, collapse.end_s, time_s):
                pressure = min(pressure, collapse.pressure_pa)
        return pressure
