"""One parameter file as a whole (:class:`CpsConfig`): its sections and the checks across them.

The sections live in :mod:`.control` (the control law's) and :mod:`.shell` (bus, CAN roles,
runtime, logging, the simulated plant).
"""

from __future__ import annotations

from pathlib import Path

from pydantic import Field, model_validator

from cps_controller.config.control import (
    CycleConfig,
    CylinderConfig,
    DitherConfig,
    E2EConfig,
    FaultsConfig,
    JoystickConfig,
    SupplyConfig,
    TimeoutsConfig,
    TransitionsConfig,
    ValvesConfig,
    _Model,
)
from cps_controller.config.shell import (
    BusConfig,
    CanConfig,
    LoggingConfig,
    PlantConfig,
    RuntimeConfig,
    UnsafeConfig,
)


class CpsConfig(_Model):
    """One parameter file: everything the controller (and, in simulation, the plant) needs."""

    name: str = Field(default="unnamed", min_length=1)
    cylinder: CylinderConfig
    valves: ValvesConfig
    supply: SupplyConfig
    joystick: JoystickConfig
    dither: DitherConfig = Field(default_factory=DitherConfig)
    timeouts: TimeoutsConfig = Field(default_factory=TimeoutsConfig)
    e2e: E2EConfig = Field(default_factory=E2EConfig)
    faults: FaultsConfig = Field(default_factory=FaultsConfig)
    transitions: TransitionsConfig = Field(default_factory=TransitionsConfig)
    bus: BusConfig = Field(default_factory=BusConfig)
    can: CanConfig = Field(default_factory=CanConfig)
    cycle: CycleConfig = Field(default_factory=CycleConfig)
    runtime: RuntimeConfig = Field(default_factory=RuntimeConfig)
    logging: LoggingConfig = Field(default_factory=LoggingConfig)
    unsafe: UnsafeConfig = Field(default_factory=UnsafeConfig)
    plant: PlantConfig | None = None
    base_dir: Path = Field(default=Path("."), exclude=True, description="set by the loader")

    @model_validator(mode="after")
    def _cross_checks(self) -> CpsConfig:
        period_s = self.cycle.period_s
        if self.dither.enabled:
            cycles = dither_period_cycles(self.dither.frequency_hz, period_s)
            if cycles < 4:
                raise ValueError(
                    f"dither.frequency_hz = {self.dither.frequency_hz}: at cycle.period_ms = "
                    f"{self.cycle.period_ms} the cycle can represent at most "
                    f"{1.0 / (4.0 * period_s):.1f} Hz (4 samples per period)"
                )
            span_ma = self.valves.max_current_ma - self.valves.opening_current_ma
            if self.dither.amplitude_ma > 0.5 * span_ma:
                raise ValueError(
                    f"dither.amplitude_ma = {self.dither.amplitude_ma} exceeds half the "
                    f"proportional range ({0.5 * span_ma:.0f} mA)"
                )
        if self.runtime.stall_ms < 2.0 * self.cycle.period_ms:
            raise ValueError(
                f"runtime.stall_ms = {self.runtime.stall_ms} must be at least two cycles "
                f"({2.0 * self.cycle.period_ms:g} ms): a normal cycle's gap is up to one")
        if self.runtime.warm_up_us * 1e-3 >= self.cycle.period_ms:
            raise ValueError(
                f"runtime.warm_up_us = {self.runtime.warm_up_us} must be shorter than one cycle "
                f"({self.cycle.period_ms * 1e3:g} us)"
            )
        for field in ("joystick_ms", "chamber_pressures_ms", "supply_pressures_ms", "position_ms"):
            timeout_ms = getattr(self.timeouts, field)
            if timeout_ms < self.cycle.period_ms:
                raise ValueError(
                    f"timeouts.{field} = {timeout_ms} is shorter than one cycle "
                    f"({self.cycle.period_ms} ms)"
                )
        transitions = self.transitions
        if transitions.enabled and transitions.crossover_ms > transitions.min_dwell_ms:
            raise ValueError(
                f"transitions.crossover_ms = {self.transitions.crossover_ms} must not exceed "
                f"transitions.min_dwell_ms = {self.transitions.min_dwell_ms}"
            )
        if self.faults.pressure_max_bar <= self.supply.supply_pressure_bar:
            raise ValueError(
                f"faults.pressure_max_bar = {self.faults.pressure_max_bar} must be above "
                f"supply.supply_pressure_bar = {self.supply.supply_pressure_bar}"
            )
        return self

    def resolve_path(self, path: Path) -> Path:
        """A path from the file, resolved relative to the file's folder."""
        return path if path.is_absolute() else (self.base_dir / path).resolve()

    @property
    def dbc_path(self) -> Path:
        return self.resolve_path(self.can.dbc_file)

    @property
    def valve_map_path(self) -> Path | None:
        return None if self.valves.map_file is None else self.resolve_path(self.valves.map_file)


def dither_period_cycles(frequency_hz: float, period_s: float) -> int:
    """Dither period as a whole number of control cycles (>= 1)."""
    return max(1, round(1.0 / (frequency_hz * period_s)))

