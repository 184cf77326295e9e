"""Composition of the simulated machine from a scenario: plant, node, operator, energy meter.

The lockstep simulator (:mod:`.lockstep`) and the live plant (:mod:`.live_plant`) call
:func:`build_machine` once, then per cycle the node's and
operator's methods (see :mod:`.node`). Nothing here runs in the cycle.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from cps_controller.canio.contract import Contract
from cps_controller.config import CpsConfig
from cps_controller.plant.energy import EnergyAccumulator
from cps_controller.plant.loads import Breakpoint, RampProfile
from cps_controller.plant.model import Plant
from cps_controller.plant.node import PlantNode
from cps_controller.plant.operator import PositionOperator, ScriptedOperator
from cps_controller.plant.params import plant_params
from cps_controller.sim.scenario import (
    PositionTrajectory,
    Scenario,
    SinusoidTrajectory,
    VelocityTrajectory,
)
from cps_controller.units import MM_TO_M

if TYPE_CHECKING:
    from cps_controller.hydraulics.valve_map import ValveCharacteristicModel


def velocity_profile(scenario: Scenario) -> Callable[[float], float] | None:
    """Desired velocity v_d(t) (m/s) of a velocity or sinusoid trajectory; None for targets."""
    traj = scenario.trajectory
    if isinstance(traj, VelocityTrajectory):
        profile = RampProfile(
            [Breakpoint(p.t_s, p.value * MM_TO_M, p.ramp_s) for p in traj.segments]
        )
        return profile
    if isinstance(traj, SinusoidTrajectory):
        amplitude = traj.amplitude_mm_s * MM_TO_M
        omega = 2.0 * math.pi / traj.period_s
        phase = math.radians(traj.phase_deg)
        start, stop = traj.start_s, traj.stop_s

        def sinusoid(time_s: float) -> float:
            if time_s < start or time_s >= stop:
                return 0.0
            return amplitude * math.sin(omega * (time_s - start) + phase)

        return sinusoid
    return None


def position_targets(scenario: Scenario) -> RampProfile | None:
    """Target position x(t) (m) of a position trajectory; None otherwise."""
    traj = scenario.trajectory
    if not isinstance(traj, PositionTrajectory):
        return None
    return RampProfile(
        [Breakpoint(p.t_s, p.value * MM_TO_M, p.ramp_s) for p in traj.targets],
        initial=scenario.initial_position_m,
    )


@dataclass(slots=True)
class Machine:
    """The simulated excavator of one scenario, ready to be stepped."""

    scenario: Scenario
    cfg: CpsConfig
    plant: Plant
    node: PlantNode
    operator: ScriptedOperator | PositionOperator
    energy: EnergyAccumulator
    load_at: Callable[[float], float]
    velocity_desired_at: Callable[[float], float] | None
    target_position_at: Callable[[float], float] | None


def build_machine(
    scenario: Scenario,
    cfg: CpsConfig,
    contract: Contract,
    characteristic: ValveCharacteristicModel,
) -> Machine:
    """Plant, node, operator and energy meter for ``scenario`` under parameter set ``cfg``
    (normally ``scenario.load_parameters(...)``) with the valves' static ``characteristic``."""
    pa0, pb0 = scenario.initial_pressures_pa()
    plant = Plant(
        plant_params(cfg),
        characteristic,
        position_m=scenario.initial_position_m,
        pressure_a_pa=pa0,
        pressure_b_pa=pb0,
        gravity=scenario.gravity_load(cfg),
        initial_load_n=scenario.load_profile_n()(0.0),
    )
    load_at = scenario.load_profile_n()
    node = PlantNode(cfg, contract, plant, cfg.cycle.period.s, load_at=load_at,
                     sensor_faults=scenario.sensor_faults())
    loss = scenario.joystick_loss()
    loss_time = None if loss is None else loss.t_s
    loss_mode = "drop" if loss is None else loss.mode
    velocity_at = velocity_profile(scenario)
    targets = position_targets(scenario)
    operator: ScriptedOperator | PositionOperator
    traj = scenario.trajectory
    if isinstance(traj, PositionTrajectory) and targets is not None:
        operator = PositionOperator(
            cfg.joystick,
            contract,
            targets,
            traj.reaction_delay_s,
            traj.gain_per_s,
            traj.deflection_limit_percent,
            loss_time,
            loss_mode,
        )
    else:
        assert velocity_at is not None
        operator = ScriptedOperator(cfg.joystick, contract, velocity_at, loss_time, loss_mode)
    return Machine(
        scenario=scenario,
        cfg=cfg,
        plant=plant,
        node=node,
        operator=operator,
        energy=EnergyAccumulator.from_config(cfg),
        load_at=load_at,
        velocity_desired_at=velocity_at,
        target_position_at=targets,
    )
