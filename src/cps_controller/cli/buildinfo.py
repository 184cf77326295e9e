"""Which build is running: pure Python, or compiled (``CPS_COMPILE=1``, see setup.py).

Benchmarks and ``cps-controller doctor`` report it, because the hot path's cost per cycle
differs about twofold between the two.
"""

from __future__ import annotations

import importlib.util

#: Modules of the hot path that the compiled build compiles (a subset of setup.py's COMPILED,
#: enough to tell the builds apart).
PROBES: tuple[str, ...] = (
    "cps_controller.core.controller",
    "cps_controller.canio.port",
    "cps_controller.plant.model",
    "cps_controller.sim.lockstep",
)


def compiled_modules() -> list[str]:
    """The probe modules that would load from a compiled extension (found, not imported:
    ``--version`` must stay fast and light)."""
    compiled = []
    for name in PROBES:
        spec = importlib.util.find_spec(name)
        origin = "" if spec is None or spec.origin is None else spec.origin
        if origin and not origin.endswith(".py"):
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
