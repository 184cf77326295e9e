"""Fault injection for the lockstep simulation: the spec grammar, bus faults, the run's plan.

Faults act on frames between the nodes (:mod:`.bus`) or inside the machine
(:mod:`cps_controller.plant.machine_faults`), never inside the controller.
"""

from cps_controller.sim.injection.bus import BusFaultCounters, BusFaults
from cps_controller.sim.injection.plan import FaultPlan, build_plan
from cps_controller.sim.injection.spec import GRAMMAR, FaultSpec, parse_fault, parse_faults

__all__ = [
    "GRAMMAR",
    "BusFaultCounters",
    "BusFaults",
    "FaultPlan",
    "FaultSpec",
    "build_plan",
    "parse_fault",
    "parse_faults",
]
