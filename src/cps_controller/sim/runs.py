"""What one simulated run is made of: a scenario found by name, its parameter set with the
``--set`` overrides applied, and its faults (the file's ``faults`` plus ``--inject``).

Set-up only; every problem raises ScenarioError or ConfigError naming the file or the override.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

from cps_controller.config import CpsConfig
from cps_controller.errors import ScenarioError
from cps_controller.sim.injection.spec import FaultSpec, parse_fault, parse_faults
from cps_controller.sim.scenario import Scenario, find_scenario, load_scenario


def split_overrides(overrides: list[str]) -> tuple[list[str], list[str]]:
    """``scenario.*`` overrides go to the scenario file, all others to the parameter file."""
    scenario_part = [o.removeprefix("scenario.") for o in overrides if o.startswith("scenario.")]
    config_part = [o for o in overrides if not o.startswith("scenario.")]
    return scenario_part, config_part


def load_run(
    scenario_ref: str, overrides: list[str] | None = None, config_path: Path | None = None
) -> tuple[Scenario, CpsConfig]:
    """The scenario and its parameter set with every override applied and validated."""
    scenario_overrides, config_overrides = split_overrides(list(overrides or []))
    if config_path is not None:
        config_ref = json.dumps(str(config_path.resolve()))
        scenario_overrides = [*scenario_overrides, f"config={config_ref}"]
    scenario = load_scenario(find_scenario(scenario_ref), scenario_overrides)
    scenario_faults(scenario)  # a bad fault spec in the file fails here, naming the file
    cfg = scenario.load_parameters(config_overrides)
    return scenario, cfg


def scenario_faults(scenario: Scenario, extra: Sequence[str | FaultSpec] = ()) -> list[FaultSpec]:
    """The scenario file's ``faults`` and ``extra`` (``--inject``), parsed. Raises ScenarioError."""
    specs = parse_faults(list(scenario.faults), source=str(scenario.source_path))
    for item in extra:
        specs.append(item if isinstance(item, FaultSpec) else parse_fault(item))
    for spec in specs:
        if spec.start_s >= scenario.duration_s:
            raise ScenarioError(
                f"fault {spec.text!r} starts at {spec.start_s:g} s, not before the end of "
                f"scenario {scenario.name} ({scenario.duration_s:g} s): it would never act; "
                f"start it earlier or lengthen the run (--set scenario.duration_s=...)")
    return specs

