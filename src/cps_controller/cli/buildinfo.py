"""Which build is running: pure Python, or compiled (``CPS_COMPILE=1``, see setup.py).

Benchmarks and ``cps-controller doctor`` report it, because the hot path's cost per cycle
differs about twofold between the two.
"""

from __future__ import annotations

import importlib

#: Modules of the hot path that the compiled build compiles (a subset of setup.py's COMPILED,
#: enough to tell the builds apart).
PROBES: tuple[str, ...] = (
    "cps_controller.core.controller",
    "cps_controller.canio.port",
    "cps_controller.plant.model",
    "cps_controller.sim.lockstep",
)


def compiled_modules() -> list[str]:
    """The probe modules that run from a compiled extension."""
    return [name for name in PROBES
            if not str(importlib.import_module(name).__file__).endswith(".py")]


def build_kind() -> str:
    """``compiled`` if every probe module is compiled, ``pure`` if none, else ``mixed``."""
    compiled = compiled_modules()
    if not compiled:
        return "pure"
    return "compiled" if len(compiled) == len(PROBES) else "mixed"
