"""Loading a parameter file: TOML, ``--set`` overrides, validation into :class:`CpsConfig`.

Every failure is a :class:`~cps_controller.errors.ConfigError` naming the file (or the override)
and the field, with the value and what was expected.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from cps_controller.config.models import CpsConfig
from cps_controller.errors import ConfigError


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
