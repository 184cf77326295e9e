"""Shared builders for the core tests (Table A1a parameters); holds no tests itself."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

from cps_controller.config import CpsConfig, config_from_dict
from cps_controller.core.controller import Controller
from cps_controller.core.state import CoreState, StepResult
from cps_controller.core.types import Inputs, SensorStatus
from cps_controller.cycle.core_params import core_params
from cps_controller.cycle.parts import characteristic_from_config
from cps_controller.units import BAR_TO_PA

REPO = Path(__file__).resolve().parent.parent
MAP_PATH = REPO / "config" / "valve_maps" / "seat_valve_fine_notch.csv"

TABLE_A1A: dict[str, Any] = {
    "name": "paper-table-a1a",
    "cylinder": {
        "piston_area_cm2": 31.0,
        "rod_area_cm2": 15.0,
        "stroke_mm": 800.0,
        "dead_volume_a_l": 0.1,
        "dead_volume_b_l": 0.1,
    },
    "valves": {
        "nominal_flow_l_min": 20.0,
        "nominal_pressure_drop_bar": 5.0,
        "opening_current_ma": 500.0,
        "max_current_ma": 1600.0,
        "response_time_ms": 100.0,
    },
    "supply": {"supply_pressure_bar": 200.0, "tank_pressure_bar": 20.0},
    "joystick": {"max_velocity_mm_s": 200.0, "deadband_percent": 2.0},
}

A_P = 31e-4
A_R = 15e-4
P_S = 200.0 * BAR_TO_PA
P_T = 20.0 * BAR_TO_PA
F_0 = P_T * (A_P - A_R)
F_RAPID = P_S * (A_P - A_R)
F_FORCE = P_S * A_P - P_T * A_R
F_MIN = P_T * A_P - P_S * A_R


#: The configured defaults of the reading filters and hydraulic checks, and their test-off values.
CHECKS_ON: dict[str, Any] = {"spike_filter": True, "plausibility_checks": True,
                             "frozen_reading_ms": 400.0}
CHECKS_OFF: dict[str, Any] = {"spike_filter": False, "plausibility_checks": False,
                              "frozen_reading_ms": 60_000.0}


def make_config(**sections: dict[str, Any]) -> CpsConfig:
    """Table A1a with the given sections merged in (section -> {key: value}).

    The power-up neutral lock is off unless a test asks for it: most tests deflect the joystick
    from the first cycle (the lock has its own tests). So are the spike filter, the
    frozen-reading detector and the hydraulic plausibility checks (:data:`CHECKS_ON` turns them
    back on): most tests feed constant, physically inconsistent readings in single-cycle steps
    (tests/test_core_plausibility.py tests them, the lockstep tests run them as shipped).
    The restart interlock needs one cycle of neutral with enable (``restart_neutral_ms = 0``)
    unless a test asks for more (tests/test_core_restart.py tests the configured time).
    """
    data = copy.deepcopy(TABLE_A1A)
    faults = data.setdefault("faults", {})
    faults.setdefault("neutral_at_start", False)
    faults.setdefault("restart_neutral_ms", 0.0)
    faults.update(CHECKS_OFF)
    for name, values in sections.items():
        data.setdefault(name, {}).update(values)
    return config_from_dict(data, "test", REPO / "config")


def unmanaged(**sections: dict[str, Any]) -> CpsConfig:
    """Table A1a with transition management off and no dither (the paper's switching)."""
    sections.setdefault("transitions", {})["enabled"] = False
    sections.setdefault("dither", {})["enabled"] = False
    return make_config(**sections)


def make_controller(cfg: CpsConfig | None = None) -> Controller:
    cfg = make_config() if cfg is None else cfg
    return Controller(core_params(cfg), characteristic_from_config(cfg))


def pressures_for_force(force_n: float, p_b_pa: float | None = None) -> tuple[float, float]:
    """(p_A, p_B) giving load force ``force_n``: the unloaded chamber at tank pressure.

    With ``p_b_pa`` given, p_B is that and p_A follows.
    """
    if p_b_pa is None and force_n <= F_0:
        return P_T, (P_T * A_P - force_n) / A_R
    p_b = P_T if p_b_pa is None else p_b_pa
    return (force_n + p_b * A_R) / A_P, p_b


def good_inputs(
    cycle: int,
    deflection: float = 0.0,
    force_n: float = F_0,
    p_b_pa: float | None = None,
    **overrides: Any,
) -> Inputs:
    """Fresh, valid frames: enable pressed, chamber pressures giving ``force_n``."""
    p_a, p_b = pressures_for_force(force_n, p_b_pa)
    fields: dict[str, Any] = {
        "cycle": cycle,
        "time_s": cycle * 1.5e-3,
        "deflection_percent": deflection,
        "enable": True,
        "joystick_age_s": 0.001,
        "pressure_a_pa": p_a,
        "pressure_b_pa": p_b,
        "status_a": SensorStatus.OK,
        "status_b": SensorStatus.OK,
        "chamber_age_s": 0.0005,
        "pressure_s_pa": P_S,
        "pressure_t_pa": P_T,
        "status_s": SensorStatus.OK,
        "status_t": SensorStatus.OK,
        "supply_age_s": 0.002,
    }
    fields.update(overrides)
    return Inputs(**fields)


def run(ctrl: Controller, inputs: list[Inputs], state: CoreState | None = None) -> list[StepResult]:
    """Step through ``inputs``; return every result."""
    state = ctrl.initial_state() if state is None else state
    results = []
    for item in inputs:
        result = ctrl.step(state, item)
        results.append(result)
        state = result.state
    return results
