"""``cps-controller plot LOG [--config FILE] [--rerun OUT] [--out PNG]``: the paper's panels of
any recorded or replayed log.

Reads the log (any format ``replay`` reads) frame by frame, decodes the contract's messages
without E2E checks (a plot shows what was on the bus, bad frames included), and draws with
:mod:`cps_controller.sim.plots`, the same panels ``simulate`` draws: pressures, valve currents,
controller state, position and velocity, force (the status frame's load force, and F = p_A·A_P
− p_B·A_R from the chamber pressures when ``--config`` gives the cylinder), and the joystick.
Panels without data in the log are left out. ``--rerun OUT`` (what ``replay --output`` wrote)
overlays the re-run controller's currents, state and force on the recorded ones, dashed.
``--config`` picks the DBC and roles (default: the shipped contract, dbc/cps.dbc).

Exit 0, or 2 for bad input (unreadable log, no frame of the contract, matplotlib absent).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from cps_controller.canio.contract import Contract
    from cps_controller.config import CpsConfig
    from cps_controller.sim.plots import Panel

#: At most this many points per line: a one-hour log holds 2.4 million cycles, more than a
#: 900-pixel-wide panel can show; every n-th sample is kept.
MAX_POINTS = 20_000


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser(
        "plot", help="draw the paper's panels (pressures, currents, state, motion, force) "
        "from a recorded or replayed log")
    parser.add_argument("log", type=Path, help="recorded log: .asc .blf .log .trc .csv (.mf4)")
    parser.add_argument("--config", type=Path, help="parameter file: DBC, roles, cylinder areas")
    parser.add_argument("--rerun", type=Path,
                        help="a replay's output log: its controller frames drawn over the log's")
    parser.add_argument("--out", type=Path, help="PNG to write (default LOG with .png)")
    parser.set_defaults(func=run)


@dataclass
class LogSeries:
    """Decoded values per role: ``times_s[role]`` and ``values[role]`` (the DBC's units).

    ``frames`` counts the frames read, ``decoded`` those of the contract's messages.
    """

    times_s: dict[str, list[float]] = field(default_factory=dict)
    values: dict[str, list[float]] = field(default_factory=dict)
    frames: int = 0
    decoded: int = 0
    first_timestamp_s: float | None = None

    def has(self, role: str) -> bool:
        return bool(self.values.get(role))

    def trace_data(self, role: str, origin_s: float) -> tuple[list[float], list[float]]:
        """Times (s from ``origin_s``) and values of ``role``, thinned to MAX_POINTS."""
        times = self.times_s.get(role, [])
        values = self.values.get(role, [])
        step = max(1, math.ceil(len(times) / MAX_POINTS))
        return [t - origin_s for t in times[::step]], values[::step]


def read_series(path: Path, contract: Contract,
                progress: Callable[[float], None] | None = None,
                groups: tuple[str, ...] | None = None) -> LogSeries:
    """Every contract role's values over time in the log at ``path`` (raises LogReadError)."""
    from cps_controller.canio.contract import GROUPS
    from cps_controller.replay.sources import open_log

    wanted = tuple(GROUPS) if groups is None else groups
    by_id = {}
    for group in wanted:
        codec = contract.message(group)
        names = [(role, contract.binding(role).signal.name) for role in GROUPS[group]]
        by_id[codec.frame_id] = (codec, names)
    series = LogSeries()
    source = open_log(path)
    try:
        for msg in source:
            series.frames += 1
            if series.first_timestamp_s is None:
                series.first_timestamp_s = float(msg.timestamp)
            if progress is not None and series.frames % 20_000 == 0:
                progress(source.fraction_read())
            entry = by_id.get(msg.arbitration_id)
            if entry is None or msg.is_extended_id:
                continue
            codec, names = entry
            if len(msg.data) != codec.length:
                continue  # a wrong DLC decodes to nonsense; the replay counts those
            decoded = codec.decode(bytes(msg.data))
            series.decoded += 1
            for role, signal in names:
                series.times_s.setdefault(role, []).append(float(msg.timestamp))
                series.values.setdefault(role, []).append(decoded[signal])
    finally:
        source.close()
    return series


def log_panels(recorded: LogSeries, rerun: LogSeries | None,
               cfg: CpsConfig | None) -> list[Panel]:
    """The panels the logs have data for, recorded solid and re-run dashed."""
    from cps_controller.sim.plots import Panel, Trace

    origin_s = recorded.first_timestamp_s or 0.0

    def traces(role: str, label: str, fmt: str = "", *, step: bool = False) -> list[Trace]:
        """The recorded line (``fmt``), then the re-run's dashed in the same colour (black
        where the recorded line takes matplotlib's next colour)."""
        out = []
        if recorded.has(role):
            t, values = recorded.trace_data(role, origin_s)
            out.append(Trace(t, values, label, fmt, step=step))
        if rerun is not None and rerun.has(role):
            t, values = rerun.trace_data(role, origin_s)
            out.append(Trace(t, values, f"{label} re-run", (fmt or "k") + "--", lw=0.8,
                             step=step))
        return out

    panels: list[Panel] = []
    pressures = [t for role, label in (("pressure_a", "p_A"), ("pressure_b", "p_B"),
                                       ("pressure_s", "p_S"), ("pressure_t", "p_T"))
                 for t in traces(role, label)]
    if pressures:
        panels.append(Panel("pressure [bar a]", pressures, legend_columns=4))
    currents = [t for index, (role, label) in enumerate(
        (("current_pa", "I_PA"), ("current_at", "I_AT"), ("current_pb", "I_PB"),
         ("current_bt", "I_BT"))) for t in traces(role, label, f"C{index}")]
    if currents:
        panels.append(Panel("valve current [mA]", currents, legend_columns=4))
    states = traces("state", "state", step=True)
    if states:
        panels.append(Panel("state", states, states=True))
    position = traces("position", "position")
    if position:
        panels.append(Panel("position [mm]", position))
    velocity = traces("velocity", "piston v")
    if velocity:
        panels.append(Panel("velocity [mm/s]", velocity))
    force = traces("load_force", "F (CPS_Status)")
    if cfg is not None and recorded.has("pressure_a") and recorded.has("pressure_b"):
        force.insert(0, _estimated_force(recorded, cfg, origin_s))
    if force:
        panels.append(Panel("force [kN]", force))
    joystick = traces("deflection", "deflection")
    if joystick:
        panels.append(Panel("joystick [%]", joystick))
    return panels


def _estimated_force(recorded: LogSeries, cfg: CpsConfig, origin_s: float) -> Any:
    """F = p_A·A_P − p_B·A_R (kN) from the chamber frames (both signals share a frame)."""
    from cps_controller.sim.plots import Trace
    from cps_controller.units import BAR_TO_PA

    t, p_a = recorded.trace_data("pressure_a", origin_s)
    _, p_b = recorded.trace_data("pressure_b", origin_s)
    a_p, a_r = cfg.cylinder.piston_area_m2, cfg.cylinder.rod_area_m2
    force = [(pa * a_p - pb * a_r) * BAR_TO_PA * 1e-3 for pa, pb in zip(p_a, p_b, strict=True)]
    return Trace(t, force, "F = p_A·A_P − p_B·A_R", "C1")


def write_plot(log: Path, out: Path, *, cfg: CpsConfig | None = None,
               rerun: Path | None = None, label: str = "plot") -> Path:
    """Read ``log`` (and ``rerun``), draw the panels into ``out``; returns ``out``.

    Raises LogReadError / LogFileError / OutputError (exit 2 through the CLI).
    """
    from cps_controller.canio.contract import OUTPUT_GROUPS, Contract, default_dbc_path
    from cps_controller.cli.progress import ProgressBar
    from cps_controller.errors import LogFileError, OutputError
    from cps_controller.files import atomic_path, refuse_input_as_output
    from cps_controller.sim.plots import draw_figure

    try:
        import matplotlib  # noqa: F401 - the plots extra
    except ImportError as err:
        raise OutputError("plot needs matplotlib: install cps-controller[plots]") from err
    inputs = [log] if rerun is None else [log, rerun]
    refuse_input_as_output(out, inputs, "figure")
    contract = (Contract.from_config(cfg) if cfg is not None
                else Contract.from_dbc_path(default_dbc_path()))
    bar = ProgressBar(1.0, f"{label}: reading {log.name}")
    recorded = read_series(log, contract, bar.update)
    bar.close()
    rerun_series = None
    if rerun is not None:
        bar = ProgressBar(1.0, f"{label}: reading {rerun.name}")
        rerun_series = read_series(rerun, contract, bar.update, groups=OUTPUT_GROUPS)
        bar.close()
    if not recorded.decoded:
        raise LogFileError(f"{log}: {recorded.frames} frames, none of the contract's messages "
                           f"({contract.dbc_path}); nothing to plot (another DBC? --config)")
    panels = log_panels(recorded, rerun_series, cfg)
    title = f"{log.name}" + (f" (re-run: {rerun.name})" if rerun is not None else "")
    bar = ProgressBar(1.0, f"{label}: rendering {out.name}")
    with atomic_path(out) as temporary:
        draw_figure(panels, temporary, title, progress=bar.update)
    bar.close()
    return out


def run(args: argparse.Namespace) -> int:
    from cps_controller.config import load_config

    cfg = load_config(args.config) if args.config is not None else None
    out = args.out if args.out is not None else args.log.with_suffix(".png")
    if out.suffix.lower() != ".png":
        from cps_controller.errors import OutputError

        raise OutputError(f"{out}: the figure is a PNG; give --out FILE.png")
    write_plot(args.log, out, cfg=cfg, rerun=args.rerun)
    print(f"wrote {out}", file=sys.stdout)
    return 0
