"""Validated configuration: pydantic models of every parameter file, and their loading.

Files use engineering units (bar, cm², l/min, mm, ms, mA, kN); field names carry the unit.
Each model offers SI accessors (``*_pa``, ``*_m2``, ``*_m3_s``, ``*_s``) that the drivers' build
functions read once, never per cycle. Currents stay in mA: that is what valve drivers and the
CAN contract speak. All models reject unknown keys and are frozen; physically wrong values fail
at load with the field path, the value and what was expected (``ConfigError``). Pressures are
absolute (bar a): cavitation is an absolute pressure near zero.

- :mod:`.models`: the sections (``CpsConfig`` and its parts);
- :mod:`.loading`: TOML, ``--set`` overrides, validation (``load_config``);
- :mod:`.diagnostics`: errors that name the override or the file's line, and suggest keys.
"""

from cps_controller.config.control import (
    CycleConfig,
    CylinderConfig,
    DitherConfig,
    DitherWaveform,
    E2EConfig,
    FaultExit,
    FaultsConfig,
    JoystickConfig,
    SensorFaultPolicy,
    SupplyConfig,
    SupplySource,
    TimeoutsConfig,
    TransitionsConfig,
    ValveCharacteristic,
    ValvesConfig,
)
from cps_controller.config.diagnostics import Override, describe_validation_error
from cps_controller.config.loading import (
    apply_overrides,
    config_from_dict,
    load_config,
    parse_override,
    read_toml,
    read_toml_text,
)
from cps_controller.config.models import CpsConfig, dither_period_cycles
from cps_controller.config.shell import (
    DEFAULT_ROLES,
    BusConfig,
    CanConfig,
    LoggingConfig,
    MessageConfig,
    PlantConfig,
    RuntimeConfig,
)

__all__ = [
    "DEFAULT_ROLES",
    "BusConfig",
    "CanConfig",
    "CpsConfig",
    "CycleConfig",
    "CylinderConfig",
    "DitherConfig",
    "DitherWaveform",
    "E2EConfig",
    "FaultExit",
    "FaultsConfig",
    "JoystickConfig",
    "LoggingConfig",
    "MessageConfig",
    "Override",
    "PlantConfig",
    "RuntimeConfig",
    "SensorFaultPolicy",
    "SupplyConfig",
    "SupplySource",
    "TimeoutsConfig",
    "TransitionsConfig",
    "ValveCharacteristic",
    "ValvesConfig",
    "apply_overrides",
    "config_from_dict",
    "describe_validation_error",
    "dither_period_cycles",
    "load_config",
    "parse_override",
    "read_toml",
    "read_toml_text",
]
