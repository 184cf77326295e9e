"""The core is pure: no bus, clock, logger, thread, socket or file, by import and at run time."""

from __future__ import annotations

import ast
import builtins
import io
import pathlib
from typing import Any

import pytest

import cps_controller.core as core_package
from test_core_support import good_inputs, make_controller

FORBIDDEN = {"can", "cantools", "structlog", "time", "threading", "logging", "socket"}
FILE_CALLS = {"open", "read_text", "write_text", "read_bytes", "write_bytes", "fdopen"}
CORE_DIR = pathlib.Path(core_package.__file__).parent
MODULES = sorted(CORE_DIR.glob("*.py"))


def test_core_directory_has_modules() -> None:
    """The scan below sees the core's modules (guards against an empty glob)."""
    assert {"controller.py", "quadrant.py", "transitions.py"} <= {p.name for p in MODULES}


@pytest.mark.parametrize("path", MODULES, ids=lambda p: p.name)
def test_core_module_imports_nothing_impure(path: pathlib.Path) -> None:
    """No core module imports python-can, cantools, structlog, time, threading, logging, socket."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module]
        for name in names:
            assert name.split(".")[0] not in FORBIDDEN, f"{path.name} imports {name}"


@pytest.mark.parametrize("path", MODULES, ids=lambda p: p.name)
def test_core_module_opens_no_file(path: pathlib.Path) -> None:
    """No core module calls open() or a Path read/write method."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            func = node.func
            name = func.id if isinstance(func, ast.Name) else getattr(func, "attr", "")
            assert name not in FILE_CALLS, f"{path.name}:{node.lineno} calls {name}"


def test_step_opens_no_file_at_run_time(monkeypatch: pytest.MonkeyPatch) -> None:
    """Running steps with open() disabled works: the step touches no file."""
    ctrl = make_controller()

    def refuse(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("the core opened a file")

    monkeypatch.setattr(builtins, "open", refuse)
    monkeypatch.setattr(io, "open", refuse)
    state = ctrl.initial_state()
    for k in range(50):
        result = ctrl.step(state, good_inputs(k, 50.0 if k < 25 else -50.0, 10e3))
        state = result.state
    assert result.outputs.state is not None
