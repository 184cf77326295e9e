"""Which build is running: pure Python, or compiled (``CPS_COMPILE=1``, see setup.py).

Benchmarks and ``cps-controller doctor`` report it, because the hot path's cost per cycle
differs about twofold between the two.
"""

from __future__ import annotations

from importlib.machinery import EXTENSION_SUFFIXES
from pathlib import Path

#: Modules of the hot path that the compiled build compiles (a subset of setup.py's COMPILED,
#: enough to tell the builds apart).
PROBES: tuple[str, ...] = (
    "cps_controller.core.controller",
    "cps_controller.canio.port",
    "cps_controller.plant.model",
    "cps_controller.sim.lockstep",
)


def compiled_modules() -> list[str]:
    """The probe modules that would load from a compiled extension (looked up on disk, not
    imported, nor their packages: ``importlib.util.find_spec`` would import each parent
    package, the plant's among them, and ``--version`` must stay fast and light)."""
    import cps_controller

    root = Path(cps_controller.__file__).parent
    compiled = []
    for name in PROBES:
        stem = root.joinpath(*name.split(".")[1:])
        if any(stem.with_name(stem.name + suffix).exists() for suffix in EXTENSION_SUFFIXES):
            compiled.append(name)
    return compiled


def build_kind() -> str:
    """``compiled`` if every probe module is compiled, ``pure`` if none, else ``mixed``."""
    compiled = compiled_modules()
    if not compiled:
        return "pure"
    return "compiled" if len(compiled) == len(PROBES) else "mixed"


def version_text(version: str) -> str:
    """What ``--version`` prints: the version and the build (pure, compiled or mixed)."""
    return f"cps-controller {version} ({build_kind()} build)"
