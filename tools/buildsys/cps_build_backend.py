"""PEP 517 backend: setuptools, plus what the compiled build needs when ``CPS_COMPILE=1``.

mypyc type-checks the modules it compiles the way ``mypy`` does in CI (``[tool.mypy]`` in
pyproject.toml, with the pydantic plugin), so the isolated build environment of a compiled
build needs mypy and the project's runtime dependencies. A plain build (the default, and every
editable install) needs only setuptools, as before.
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path
from typing import Any

from setuptools import build_meta as _setuptools
from setuptools.build_meta import *  # noqa: F403 - the rest of the PEP 517 interface as is

_PYPROJECT = Path(__file__).resolve().parents[2] / "pyproject.toml"


def _compile_requires() -> list[str]:
    if os.environ.get("CPS_COMPILE", "0") != "1":
        return []
    project = tomllib.loads(_PYPROJECT.read_text(encoding="utf-8"))["project"]
    return ["mypy>=1.10", *project["dependencies"]]


def get_requires_for_build_wheel(config_settings: dict[str, Any] | None = None) -> list[str]:
    """setuptools' requirements, plus mypy and the runtime dependencies for a compiled build."""
    extra = _compile_requires()
    # setuptools runs setup.py to collect its requirements; mypyc is not installed yet then.
    flag = os.environ.pop("CPS_COMPILE", None)
    try:
        base = list(_setuptools.get_requires_for_build_wheel(config_settings))
    finally:
        if flag is not None:
            os.environ["CPS_COMPILE"] = flag
    return [*base, *extra]


def get_requires_for_build_editable(config_settings: dict[str, Any] | None = None) -> list[str]:
    """An editable install is never compiled (see build_editable): setuptools' requirements."""
    return list(_setuptools.get_requires_for_build_editable(config_settings))


def build_editable(
    wheel_directory: str,
    config_settings: dict[str, Any] | None = None,
    metadata_directory: str | None = None,
) -> str:
    """Editable installs stay pure Python: a compiled module would shadow later edits."""
    os.environ.pop("CPS_COMPILE", None)
    return str(_setuptools.build_editable(wheel_directory, config_settings, metadata_directory))
