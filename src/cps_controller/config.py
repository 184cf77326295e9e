"""Validated configuration: pydantic models of every parameter file.

Files use engineering units (bar, cm², l/min, mm, ms, mA, kN); field names carry the unit.
Each model offers SI accessors (``*_pa``, ``*_m2``, ``*_m3_s``, ``*_s``) that the core and the
plant read once at construction, never per cycle. Currents stay in mA: that is what valve
drivers and the CAN contract speak.

All models reject unknown keys and are frozen. Physically wrong values fail at load with the
field path, the value and what was expected (:class:`~cps_controller.errors.ConfigError`).

Pressures are absolute (bar a): cavitation is an absolute pressure near zero.
"""

from __future__ import annotations

import tomllib
from enum import StrEnum
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from cps_controller.errors import ConfigError

BAR_TO_PA = 1.0e5
CM2_TO_M2 = 1.0e-4
L_MIN_TO_M3_S = 1.0e-3 / 60.0
L_TO_M3 = 1.0e-3
MM_TO_M = 1.0e-3
MS_TO_S = 1.0e-3
KN_TO_N = 1.0e3


class _Model(BaseModel):
    """Base of every config model: unknown keys rejected, frozen, validated on assignment."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


class CylinderConfig(_Model):
    """Differential cylinder geometry (Table A1)."""

    piston_area_cm2: float = Field(gt=0, le=10_000, description="A_P, piston-side area")
    rod_area_cm2: float = Field(gt=0, le=10_000, description="A_R, rod-side annulus area")
    stroke_mm: float = Field(gt=0, le=20_000, description="l, full stroke")
    dead_volume_a_l: float = Field(gt=0, le=1000, description="V0_A at x = 0")
    dead_volume_b_l: float = Field(gt=0, le=1000, description="V0_B at x = l")

    @model_validator(mode="after")
    def _rod_smaller_than_piston(self) -> CylinderConfig:
        if self.rod_area_cm2 >= self.piston_area_cm2:
            raise ValueError(
                f"rod_area_cm2 = {self.rod_area_cm2} must be smaller than piston_area_cm2 = "
                f"{self.piston_area_cm2} (the annulus is the piston area minus the rod)"
            )
        return self

    @property
    def piston_area_m2(self) -> float:
        return self.piston_area_cm2 * CM2_TO_M2

    @property
    def rod_area_m2(self) -> float:
        return self.rod_area_cm2 * CM2_TO_M2

    @property
    def stroke_m(self) -> float:
        return self.stroke_mm * MM_TO_M

    @property
    def dead_volume_a_m3(self) -> float:
        return self.dead_volume_a_l * L_TO_M3

    @property
    def dead_volume_b_m3(self) -> float:
        return self.dead_volume_b_l * L_TO_M3


class ValveCharacteristic(StrEnum):
    """How the controller inverts (and the plant evaluates) the valve's static characteristic."""

    IDEAL = "ideal"  # square-root orifice, Eq. 3, with the linear current law
    MAP = "map"  # measured map file (Fig. 7b), interpolated


class ValvesConfig(_Model):
    """The four 2/2 seat-type valves (all of one type, as in the paper)."""

    nominal_flow_l_min: float = Field(gt=0, le=10_000, description="Q_N at p_N, fully open")
    nominal_pressure_drop_bar: float = Field(gt=0, le=500, description="p_N")
    opening_current_ma: float = Field(ge=0, le=3000, description="current before the poppet moves")
    max_current_ma: float = Field(gt=0, le=3000, description="I_max, fully open")
    response_time_ms: float = Field(ge=0, le=10_000, description="t_V, valve time constant")
    characteristic: ValveCharacteristic = ValveCharacteristic.IDEAL
    map_file: Path | None = Field(
        default=None, description="CSV map (current_mA, pressure_drop_bar, flow_l_min)"
    )

    @model_validator(mode="after")
    def _currents_ordered(self) -> ValvesConfig:
        if self.opening_current_ma >= self.max_current_ma:
            raise ValueError(
                f"opening_current_ma = {self.opening_current_ma} must be smaller than "
                f"max_current_ma = {self.max_current_ma}"
            )
        if self.characteristic is ValveCharacteristic.MAP and self.map_file is None:
            raise ValueError("characteristic = 'map' needs map_file (a CSV valve map)")
        return self

    @property
    def nominal_flow_m3_s(self) -> float:
        return self.nominal_flow_l_min * L_MIN_TO_M3_S

    @property
    def nominal_pressure_drop_pa(self) -> float:
        return self.nominal_pressure_drop_bar * BAR_TO_PA

    @property
    def response_time_s(self) -> float:
        return self.response_time_ms * MS_TO_S


class SupplySource(StrEnum):
    """Where p_S and p_T come from."""

    FIXED = "fixed"  # the configured constants
    MEASURED = "measured"  # CPS_SupplyPressures from CAN (constants are the plausibility reference)


class SupplyConfig(_Model):
    """Supply and (lifted) tank pressure."""

    source: SupplySource = SupplySource.FIXED
    supply_pressure_bar: float = Field(gt=0, le=500, description="p_S")
    tank_pressure_bar: float = Field(ge=0, le=500, description="p_T (lifted tank)")

    @model_validator(mode="after")
    def _supply_above_tank(self) -> SupplyConfig:
        if self.tank_pressure_bar >= self.supply_pressure_bar:
            raise ValueError(
                f"tank_pressure_bar = {self.tank_pressure_bar} must be below "
                f"supply_pressure_bar = {self.supply_pressure_bar}"
            )
        return self

    @property
    def supply_pressure_pa(self) -> float:
        return self.supply_pressure_bar * BAR_TO_PA

    @property
    def tank_pressure_pa(self) -> float:
        return self.tank_pressure_bar * BAR_TO_PA


class JoystickConfig(_Model):
    """Joystick deflection (%, -100..100) to desired piston velocity v_d.

    v_d = sign(d) * v_max * ((|d| - deadband) / (100 - deadband)) ** curve_exponent for
    |d| > deadband, else 0. Positive deflection extends unless ``invert`` is set.
    """

    max_velocity_mm_s: float = Field(gt=0, le=5000, description="v_max at full deflection")
    deadband_percent: float = Field(default=2.0, ge=0, lt=100)
    curve_exponent: float = Field(default=1.0, ge=0.2, le=5.0, description="1 linear, 2 fine")
    invert: bool = False

    @property
    def max_velocity_m_s(self) -> float:
        return self.max_velocity_mm_s * MM_TO_M


class DitherWaveform(StrEnum):
    SINE = "sine"
    TRIANGLE = "triangle"
    SQUARE = "square"


class DitherConfig(_Model):
    """Zero-mean dither on the current of valves in their proportional range.

    The period is a whole number of control cycles, round(1 / (frequency * cycle period)), at
    least 4 so the waveform is represented; config check prints the effective frequency.
    """

    enabled: bool = True
    waveform: DitherWaveform = DitherWaveform.TRIANGLE
    frequency_hz: float = Field(default=83.3, gt=0, le=10_000)
    amplitude_ma: float = Field(default=60.0, ge=0, le=1000, description="peak, not peak-peak")


class TimeoutsConfig(_Model):
    """Staleness limits per input message: older than this, its values are not used."""

    joystick_ms: float = Field(default=50.0, gt=0, le=10_000)
    chamber_pressures_ms: float = Field(default=10.0, gt=0, le=10_000)
    supply_pressures_ms: float = Field(default=50.0, gt=0, le=10_000)
    position_ms: float = Field(
        default=10.0, gt=0, le=10_000,
        description="CPS_Position older than this: the motion checks do not run",
    )
    chamber_first_frame_ms: float = Field(
        default=500.0, ge=0, le=60_000,
        description="start-up: for this long after the first cycle, a CPS_ChamberPressures "
        "that has never arrived is awaited (drive held in O, CHAMBER_STALE shown), not a "
        "sensor fault; 0 = a fault from the first cycle",
    )

    @property
    def joystick_s(self) -> float:
        return self.joystick_ms * MS_TO_S

    @property
    def chamber_pressures_s(self) -> float:
        return self.chamber_pressures_ms * MS_TO_S

    @property
    def supply_pressures_s(self) -> float:
        return self.supply_pressures_ms * MS_TO_S

    @property
    def position_s(self) -> float:
        return self.position_ms * MS_TO_S

    @property
    def chamber_first_frame_s(self) -> float:
        return self.chamber_first_frame_ms * MS_TO_S


class E2EConfig(_Model):
    """End-to-end protection checks on received frames."""

    enabled: bool = True
    max_counter_jump: int = Field(
        default=3, ge=1, le=14,
        description="largest accepted alive-counter increment (1 = none lost)",
    )


class SensorFaultPolicy(StrEnum):
    FALLBACK = "fallback"  # coupled edges, Eqs. 4-5
    SAFE = "safe"  # all valves closed


class FaultExit(StrEnum):
    AUTO = "auto"  # leave after recovery_cycles good readings
    LATCHED = "latched"  # leave only after joystick neutral and enable pressed again


class FaultsConfig(_Model):
    """Sensor supervision, hydraulic plausibility and the reaction to their faults.

    Chamber readings: range ``[pressure_min_bar, pressure_max_bar]``, frozen readings
    (``frozen_*``), the median-of-3 spike filter. Hydraulic plausibility (``valve_check_*``,
    ``motion_*``; docs in core/plausibility.py): a persistent excess raises
    HYDRAULIC_PLAUSIBILITY, and the drive goes SAFE until the joystick is seen neutral.
    """

    chamber_sensor_policy: SensorFaultPolicy = SensorFaultPolicy.FALLBACK
    exit: FaultExit = FaultExit.AUTO
    recovery_cycles: int = Field(default=200, ge=1, le=1_000_000)
    fallback_alpha: float = Field(default=1.0, gt=0, le=10, description="xi_PA = alpha * xi_BT")
    fallback_beta: float = Field(default=1.0, gt=0, le=10, description="xi_PB = beta * xi_AT")
    fallback_max_velocity_mm_s: float = Field(
        default=100.0, gt=0, le=5000, description="speed limit while in fallback"
    )
    neutral_at_start: bool = Field(
        default=True,
        description="after power-up, stay in O until a valid joystick frame shows neutral",
    )
    chamber_e2e_fault_frames: int = Field(
        default=3, ge=1, le=1000,
        description="consecutive rejected chamber frames that mark both chamber sensors faulty",
    )
    pressure_min_bar: float = Field(
        default=0.02, ge=0, le=500,
        description="plausible minimum (absolute), below one 0.05 bar LSB: the sender clamps a "
        "transducer failing low to 0 bar, which no chamber reaches; a cavitating chamber reads "
        "0.05..0.5 bar a and is the state machine's business, not a sensor fault",
    )
    pressure_max_bar: float = Field(default=450.0, gt=0, le=500, description="sensor range top")
    spike_filter: bool = Field(
        default=True,
        description="median of the last three in-range chamber readings feeds force and "
        "metering, so a single spike never changes the state (one cycle of delay)",
    )
    frozen_reading_ms: float = Field(
        default=400.0, gt=0, le=60_000,
        description="a chamber reading bit-identical for this long, counted only in a moving "
        "state while v_d differs by frozen_excitation_mm_s from, or the state differs from, "
        "those at the start of the run -> SENSOR_A / SENSOR_B (healthy runs: <= 165 ms)",
    )
    frozen_line_band_bar: float = Field(
        default=1.0, ge=0, le=500,
        description="readings this close to p_S or p_T are not counted as frozen: a chamber "
        "open to a line without flow (rod at an end stop) sits exactly at it",
    )
    frozen_excitation_mm_s: float = Field(
        default=30.0, gt=0, le=5000,
        description="change of v_d since a reading froze that must change a real pressure",
    )
    plausibility_checks: bool = Field(
        default=True,
        description="valve-line and motion checks (HYDRAULIC_PLAUSIBILITY -> SAFE until the "
        "joystick is neutral)",
    )
    plausibility_settle_t_v: float = Field(
        default=3.0, ge=0, le=1000,
        description="settling after a state change before the valve-line and motion-error "
        "checks count, in valve response times t_V",
    )
    valve_check_threshold_bar: float = Field(
        default=20.0, gt=0, le=500,
        description="fully open valve: |p_chamber - p_line| minus the open valve's loss at the "
        "expected speed beyond this is an excess (healthy max 8.3 bar, stuck valves 27-73 bar)",
    )
    valve_check_persist_ms: float = Field(
        default=30.0, ge=0, le=60_000, description="excess lasting this long -> fault",
    )
    motion_against_allowance_mm_s: float = Field(
        default=20.0, ge=0, le=5000,
        description="speed against the commanded direction not counted as travel",
    )
    motion_against_travel_mm: float = Field(
        default=20.0, gt=0, le=10_000,
        description="travel against the commanded direction (beyond the allowance, since the "
        "direction was entered) -> fault (healthy max 8.8 mm at IV -> I_R with 500 kg)",
    )
    motion_error_abs_mm_s: float = Field(
        default=30.0, ge=0, le=5000,
        description="speed error tolerated, fixed part, against v_d through the valve lag t_V",
    )
    motion_error_rel_percent: float = Field(
        default=30.0, ge=0, le=1000, description="speed error tolerated, part of |v_d| (lagged)",
    )
    motion_error_travel_mm: float = Field(
        default=10.0, gt=0, le=10_000,
        description="travel beyond the tolerated speed error (settled Table 1 state, metering "
        "in reach) -> fault: overspeed or stall",
    )
    motion_end_margin_mm: float = Field(
        default=5.0, ge=0, le=10_000,
        description="no speed-error check this close to an end stop (the rod stops there)",
    )

    @model_validator(mode="after")
    def _range_ordered(self) -> FaultsConfig:
        if self.pressure_min_bar >= self.pressure_max_bar:
            raise ValueError(
                f"pressure_min_bar = {self.pressure_min_bar} must be below "
                f"pressure_max_bar = {self.pressure_max_bar}"
            )
        return self


class TransitionsConfig(_Model):
    """Transition management against pressure transients and toggling (Sec. 3.3).

    ``enabled = false`` reproduces the paper's unmanaged switching.
    """

    enabled: bool = True
    rapid_mode_enabled: bool = True
    force_hysteresis_kn: float = Field(default=1.0, ge=0, le=1000)
    min_dwell_ms: float = Field(
        default=100.0, ge=0, le=10_000,
        description="no change between moving states before this long in the present one",
    )
    crossover_ms: float = Field(
        default=9.0, ge=0, le=1000, description="both valves of a chamber open"
    )
    opening_ramp_ms: float = Field(default=30.0, ge=0, le=10_000, description="metering ramp-in")

    @property
    def force_hysteresis_n(self) -> float:
        return self.force_hysteresis_kn * KN_TO_N


class BusConfig(_Model):
    """Which python-can backend to open."""

    interface: str = Field(default="virtual", min_length=1)
    channel: str = Field(default="cps", min_length=1)
    bitrate: int = Field(default=1_000_000, ge=10_000, le=8_000_000)
    allow_non_loopback: bool = Field(
        default=False, description="remote: permit a hub address outside 127.0.0.0/8"
    )
    reopen_delay_ms: float = Field(default=100.0, gt=0, le=60_000)
    kwargs: dict[str, Any] = Field(default_factory=dict, description="extra backend arguments")


DEFAULT_ROLES: dict[str, str] = {
    "pressure_a": "CPS_ChamberPressures.PressureA",
    "pressure_b": "CPS_ChamberPressures.PressureB",
    "status_a": "CPS_ChamberPressures.StatusA",
    "status_b": "CPS_ChamberPressures.StatusB",
    "pressure_s": "CPS_SupplyPressures.PressureS",
    "pressure_t": "CPS_SupplyPressures.PressureT",
    "status_s": "CPS_SupplyPressures.StatusS",
    "status_t": "CPS_SupplyPressures.StatusT",
    "deflection": "CPS_Joystick.Deflection",
    "enable": "CPS_Joystick.Enable",
    "current_pa": "CPS_ValveCurrents.CurrentPA",
    "current_at": "CPS_ValveCurrents.CurrentAT",
    "current_pb": "CPS_ValveCurrents.CurrentPB",
    "current_bt": "CPS_ValveCurrents.CurrentBT",
    "state": "CPS_Status.State",
    "fault_flags": "CPS_Status.FaultFlags",
    "load_force": "CPS_Status.LoadForce",
    "metering": "CPS_Status.Metering",
    "overruns": "CPS_Status.Overruns",
    "position": "CPS_Position.Position",
    "velocity": "CPS_Position.Velocity",
}


class CanConfig(_Model):
    """The CAN contract: which DBC, and which message/signal plays which role."""

    dbc_file: Path = Field(
        default=Path("../dbc/cps.dbc"), description="relative to the config file"
    )
    roles: dict[str, str] = Field(default_factory=lambda: dict(DEFAULT_ROLES))
    status_period_ms: float = Field(default=10.0, gt=0, le=10_000)

    @model_validator(mode="after")
    def _roles_complete(self) -> CanConfig:
        unknown = sorted(set(self.roles) - set(DEFAULT_ROLES))
        if unknown:
            raise ValueError(f"unknown roles {unknown}; known roles: {sorted(DEFAULT_ROLES)}")
        for role, target in self.roles.items():
            if target.count(".") != 1 or target.startswith(".") or target.endswith("."):
                raise ValueError(f"role {role!r} = {target!r}: expected 'Message.Signal'")
        return self

    def role(self, name: str) -> tuple[str, str]:
        """(message name, signal name) for a role, falling back to the default contract."""
        target = self.roles.get(name, DEFAULT_ROLES[name])
        message, signal = target.split(".")
        return message, signal


class CycleConfig(_Model):
    """The control cycle."""

    period_ms: float = Field(default=1.5, gt=0.1, le=1000)

    @property
    def period_s(self) -> float:
        return self.period_ms * MS_TO_S

    @property
    def period_ns(self) -> int:
        return round(self.period_ms * 1_000_000)


class RuntimeConfig(_Model):
    """Real-time loop settings (used by ``run``; ignored by lockstep simulation and replay)."""

    spin_margin_us: float = Field(default=200.0, ge=0, le=100_000)
    # Rehearse decode, step and encode this long before each deadline, so that the cycle
    # finds its code and data in the CPU caches; 0 = off, < one period. The loop then spins up
    # to this much longer per period (runtime/executor.py).
    warm_up_us: float = Field(default=150.0, ge=0, le=100_000)
    late_tolerance_us: float = Field(default=500.0, ge=0, le=1_000_000)
    safe_after_overruns: int = Field(default=10, ge=1, le=1_000_000, description="consecutive")
    sched_fifo_priority: int = Field(default=80, ge=0, le=99, description="0 = do not ask")
    cpu_affinity: list[int] = Field(default_factory=list)
    lock_memory: bool = True
    stats_interval_s: float = Field(default=10.0, gt=0, le=86_400)


class LoggingConfig(_Model):
    level: Literal["debug", "info", "warning", "error"] = "info"
    format: Literal["auto", "console", "json"] = "auto"


class PlantConfig(_Model):
    """Parameters only the simulated excavator uses (the controller never reads these)."""

    mass_kg: float = Field(gt=0, le=1_000_000)
    viscous_damping_ns_mm: float = Field(ge=0, le=1_000_000, description="d_v")
    bulk_modulus_bar: float = Field(gt=0, le=100_000, description="E")
    valve_hysteresis_ma: float = Field(default=80.0, ge=0, le=1000, description="full width")
    driver_timeout_ms: float = Field(default=20.0, gt=0, le=10_000)
    cavitation_pressure_bar: float = Field(default=0.05, ge=0, le=5)
    orifice_regularisation_bar: float = Field(default=0.2, gt=0, le=50, description="Gamma")
    sensor_noise_bar: float = Field(default=0.0, ge=0, le=50, description="1 sigma")
    sensor_offset_bar: float = Field(default=0.0, ge=-50, le=50)
    seed: int = Field(default=1, ge=0)
    integration_substeps: int = Field(default=6, ge=1, le=1000, description="per 1.5 ms cycle")

    @property
    def viscous_damping_ns_m(self) -> float:
        return self.viscous_damping_ns_mm * 1000.0

    @property
    def bulk_modulus_pa(self) -> float:
        return self.bulk_modulus_bar * BAR_TO_PA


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


# --- loading ------------------------------------------------------------------------------------


def parse_override(text: str) -> tuple[list[str], Any]:
    """Split ``a.b.c=value`` into a key path and a TOML-typed value (bare words are strings)."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key or any(not part for part in key.split(".")):
        raise ConfigError(
            f"--set {text!r}: expected key.path=value, for example cycle.period_ms=1.5"
        )
    raw = raw.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key.split("."), value


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Return a copy of ``data`` with each ``key.path=value`` override set."""
    result: dict[str, Any] = _deep_copy(data)
    for text in overrides:
        path, value = parse_override(text)
        node = result
        for part in path[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError(f"--set {text!r}: {part!r} is a value, not a section")
            node = child
        node[path[-1]] = value
    return result


def _deep_copy(data: dict[str, Any]) -> dict[str, Any]:
    return {k: _deep_copy(v) if isinstance(v, dict) else v for k, v in data.items()}


def format_validation_error(source: str, err: ValidationError) -> str:
    """One line per problem: ``source: field.path = value: what was expected``."""
    lines = []
    for item in err.errors():
        where = ".".join(str(p) for p in item["loc"]) or "(top level)"
        value = item.get("input")
        shown = "" if isinstance(value, dict) else f" = {value!r}"
        message = item["msg"].removeprefix("Value error, ")
        lines.append(f"{source}: {where}{shown}: {message}")
    return "\n".join(lines)


def read_toml(path: Path) -> dict[str, Any]:
    """Read a TOML file, wrapping every failure in ConfigError naming the file."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(f"{path}: cannot read: {err.strerror or err}") from err
    except UnicodeDecodeError as err:
        raise ConfigError(f"{path}: not UTF-8 text: {err}") from err
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from err


def config_from_dict(data: dict[str, Any], source: str, base_dir: Path) -> CpsConfig:
    """Validate a parsed parameter dictionary."""
    try:
        return CpsConfig.model_validate({**data, "base_dir": base_dir})
    except ValidationError as err:
        raise ConfigError(format_validation_error(source, err)) from err


def load_config(path: Path | str, overrides: list[str] | None = None) -> CpsConfig:
    """Load, override and validate a parameter file; relative paths resolve against its folder."""
    path = Path(path)
    data = apply_overrides(read_toml(path), overrides or [])
    return config_from_dict(data, str(path), path.resolve().parent)
