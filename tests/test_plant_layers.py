"""Layer rules of the plant and the hydraulics, read from their import statements."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "cps_controller"


def imported(path: Path, *, type_checking: bool = True) -> list[str]:
    """Modules ``path`` imports; ``type_checking=False`` leaves out ``if TYPE_CHECKING:`` blocks."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    skipped: set[int] = set()
    if not type_checking:
        for node in ast.walk(tree):
            if isinstance(node, ast.If) and ast.unparse(node.test) in ("TYPE_CHECKING",
                                                                     "typing.TYPE_CHECKING"):
                skipped.update(id(inner) for inner in ast.walk(node))
    names: list[str] = []
    for node in ast.walk(tree):
        if id(node) in skipped:
            continue
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.append(node.module)
    return names


def modules(folder: str) -> list[Path]:
    found = sorted((PACKAGE / folder).glob("*.py"))
    assert found, folder
    return found


@pytest.mark.parametrize("path", modules("plant"), ids=lambda p: p.name)
def test_plant_imports_no_core_and_no_driver_of_the_cycle(path: Path) -> None:
    """The plant sees four currents on the bus, as a real valve block would: no module of
    cps_controller.plant imports the control core, nor the drivers (runtime, replay, sim, cli)."""
    forbidden = tuple(f"cps_controller.{p}" for p in ("core", "runtime", "replay", "sim", "cli"))
    for name in imported(path):
        assert not name.startswith(forbidden), f"{path.name} imports {name}"


@pytest.mark.parametrize("name", ["dynamics.py", "integrator.py", "params.py"])
def test_the_model_reads_no_configuration_at_run_time(name: str) -> None:
    """The pure model, its integrator and its parameters import neither the configuration
    (pydantic) nor python-can: parameters come in built (params.plant_params)."""
    for module in imported(PACKAGE / "plant" / name, type_checking=False):
        assert not module.startswith(("cps_controller.config", "pydantic", "can")), (
            f"{name} imports {module}"
        )


@pytest.mark.parametrize("path", modules("hydraulics"), ids=lambda p: p.name)
def test_hydraulics_import_nothing_of_the_shell(path: Path) -> None:
    """The orifice law and the valve maps build on the standard library, the exception tree and
    the unit factors only: the core and the plant both stand on them."""
    allowed = ("cps_controller.errors", "cps_controller.units", "cps_controller.hydraulics")
    for name in imported(path):
        if name.startswith("cps_controller"):
            assert name.startswith(allowed), f"{path.name} imports {name}"
        else:
            assert name.split(".")[0] not in ("pydantic", "can", "cantools", "structlog"), (
                f"{path.name} imports {name}"
            )
