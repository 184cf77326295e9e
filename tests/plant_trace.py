"""Test helper: run a :class:`Plant` on a current sequence and keep its trace.

No CAN, no controller: the currents come from a function of time (the command held over each
step), the external load from another. Returns the sampled trajectory as plain lists.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from cps_controller.plant.model import Plant, PlantSample
from cps_controller.plant.valves import Currents


@dataclass(slots=True)
class PlantTrace:
    """Samples after each step, plus the play outputs (the lag targets, mA) held in each step."""

    samples: list[PlantSample] = field(default_factory=list)
    played_ma: list[Currents] = field(default_factory=list)
    commanded_ma: list[Currents] = field(default_factory=list)


def run_currents(
    plant: Plant,
    period_s: float,
    steps: int,
    currents_at: Callable[[float], Currents],
    load_at: Callable[[float], float] | None = None,
) -> PlantTrace:
    """Step ``plant`` ``steps`` times by ``period_s`` (s).

    ``currents_at(t)`` gives the command (mA, PA AT PB BT) held over [t, t + period); the load
    (N, compressive positive) is evaluated at mid-step.
    """
    trace = PlantTrace()
    for _ in range(steps):
        t = plant.time_s
        command = currents_at(t)
        load_n = 0.0 if load_at is None else load_at(t + 0.5 * period_s)
        plant.step(period_s, command, load_n)
        played = plant.valves.played_ma
        trace.commanded_ma.append(command)
        trace.played_ma.append((played[0], played[1], played[2], played[3]))
        trace.samples.append(plant.sample())
    return trace
