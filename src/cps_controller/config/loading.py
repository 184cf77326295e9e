"""Loading a parameter file: TOML, ``--set`` overrides, validation into :class:`CpsConfig`.

Every failure is a :class:`~cps_controller.errors.ConfigError` naming the file (or the override)
and the field, with the value and what was expected.
"""

from __future__ import annotations

import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from cps_controller.config.diagnostics import Override, as_overrides, describe_validation_error
from cps_controller.config.models import CpsConfig
from cps_controller.errors import ConfigError


def parse_override(text: str, origin: str = "--set") -> tuple[list[str], Any]:
    """Split ``a.b.c=value`` into a key path and a TOML-typed value (bare words are strings)."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key or any(not part for part in key.split(".")):
        raise ConfigError(
            f"{origin} {text!r}: expected key.path=value, for example cycle.period_ms=1.5"
        )
    raw = raw.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key.split("."), value


def apply_overrides(data: dict[str, Any],
                    overrides: Sequence[str | Override] | None) -> dict[str, Any]:
    """Return a copy of ``data`` with each ``key.path=value`` override set."""
    result: dict[str, Any] = _deep_copy(data)
    for override in as_overrides(overrides):
        path, value = parse_override(override.text, override.origin)
        node = result
        for part in path[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError(
                    f"{override.describe()}: {part!r} is a value, not a section")
            node = child
        node[path[-1]] = value
    return result


def _deep_copy(data: dict[str, Any]) -> dict[str, Any]:
    return {k: _deep_copy(v) if isinstance(v, dict) else v for k, v in data.items()}


def read_toml_text(path: Path) -> tuple[str, dict[str, Any]]:
    """A TOML file's text and its parsed content; ConfigError naming the file on any failure."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(f"{path}: cannot read: {err.strerror or err}") from err
    except UnicodeDecodeError as err:
        raise ConfigError(f"{path}: not UTF-8 text: {err}") from err
    try:
        return text, tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from err


def read_toml(path: Path) -> dict[str, Any]:
    """Read a TOML file, wrapping every failure in ConfigError naming the file."""
    return read_toml_text(path)[1]


def config_from_dict(data: dict[str, Any], source: str, base_dir: Path, *,
                     overrides: Sequence[Override] = (), text: str | None = None) -> CpsConfig:
    """Validate a parsed parameter dictionary; errors name the override or the file's line."""
    try:
        return CpsConfig.model_validate({**data, "base_dir": base_dir})
    except ValidationError as err:
        raise ConfigError(describe_validation_error(
            source, err, CpsConfig, overrides=overrides, text=text)) from err


#: Keys only a scenario file has (a parameter file given as a scenario, or the reverse).
SCENARIO_KEYS = ("trajectory", "duration_s")


def load_config(path: Path | str,
                overrides: Sequence[str | Override] | None = None) -> CpsConfig:
    """Load, override and validate a parameter file; relative paths resolve against its folder.

    ``overrides`` given as plain strings are the command line's ``--set``.
    """
    path = Path(path)
    text, data = read_toml_text(path)
    if any(key in data for key in SCENARIO_KEYS) and "cylinder" not in data:
        raise ConfigError(
            f"{path}: a scenario file, not a parameter file; give it as the scenario "
            f"(cps-controller simulate {path}) and its parameter file with --config")
    items = as_overrides(overrides)
    data = apply_overrides(data, items)
    return config_from_dict(data, str(path), path.resolve().parent, overrides=items, text=text)
