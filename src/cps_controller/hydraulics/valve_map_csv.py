"""Valve-map files: read and validate a CSV into a :class:`.valve_map.MeasuredValveMap`.

File format (UTF-8 text)::

    # source: where the numbers come from (measurement campaign, or "synthetic ...")
    # model: what they describe (valve type, oil, temperature ...)
    # opening_current_mA: 500        (optional; default: largest current with zero flow)
    current_mA,pressure_drop_bar,flow_l_min
    0,1,0
    ...

Lines starting with ``#`` are header comments (``key: value``). The header row must name exactly
the three columns above, in any order: the unit is part of the name, so a file in other units is
rejected rather than misread. The rows must form a full grid (every current at every pressure
drop, exactly once). Rows with a pressure drop of 0 bar are accepted only with zero flow and are
dropped: the core handles the singularity at dp -> 0 itself (I_max). Every problem raises
:class:`~cps_controller.errors.ValveMapError` naming the file, the line and the column.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

from cps_controller.errors import ValveMapError
from cps_controller.hydraulics.valve_map import (
    MeasuredValveMap,
    check_grid,
)
from cps_controller.units import BAR_TO_PA, L_MIN_TO_M3_S

__all__ = ["COLUMNS", "load_valve_map", "read_header"]

COLUMNS = ("current_mA", "pressure_drop_bar", "flow_l_min")


def read_header(path: Path) -> dict[str, str]:
    """The ``# key: value`` header comments of a map file (keys lower-cased)."""
    header: dict[str, str] = {}
    for line in _read_lines(path):
        if not line.startswith("#"):
            break
        key, sep, value = line[1:].partition(":")
        if sep:
            header[key.strip().lower()] = value.strip()
    return header


def _read_lines(path: Path) -> list[str]:
    try:
        return path.read_text(encoding="utf-8").splitlines()
    except OSError as err:
        raise ValveMapError(f"{path}: cannot read valve map: {err.strerror or err}") from err
    except UnicodeDecodeError as err:
        raise ValveMapError(f"{path}: valve map is not UTF-8 text: {err}") from err


def _number(path: Path, line_no: int, column: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError as err:
        raise ValveMapError(
            f"{path}: line {line_no}, column {column}: {text!r} is not a number"
        ) from err
    if not math.isfinite(value):
        raise ValveMapError(f"{path}: line {line_no}, column {column}: {text!r} is not finite")
    return value


def load_valve_map(path: Path) -> MeasuredValveMap:
    """Read, validate and build a measured valve map from a CSV file.

    Raises:
        ValveMapError: the file is missing or unreadable, a column is missing or has the wrong
            unit, a value is not a number, the grid is incomplete or duplicated, or the map is
            not monotone in current / has flow at or below the opening current.
    """
    path = Path(path)
    lines = _read_lines(path)
    header = read_header(path)
    body_start = 0
    while body_start < len(lines) and (
        lines[body_start].startswith("#") or not lines[body_start].strip()
    ):
        body_start += 1
    if body_start >= len(lines):
        raise ValveMapError(f"{path}: no column header; expected {','.join(COLUMNS)}")
    rows = list(csv.reader(lines[body_start:]))
    header_line = body_start + 1
    index = _column_index(path, header_line, [name.strip() for name in rows[0]])
    cells, lines_of = _cells(path, header_line, rows, index)
    dps_bar = sorted({dp for dp, _ in cells})
    currents = sorted({c for _, c in cells})
    for dp in dps_bar:
        for current in currents:
            if (dp, current) not in cells:
                raise ValveMapError(
                    f"{path}: incomplete grid: no row for current_mA={current:g} at "
                    f"pressure_drop_bar={dp:g} (every current at every pressure drop is needed)"
                )
    flows = [[cells[(dp, c)] * L_MIN_TO_M3_S for c in currents] for dp in dps_bar]
    dps_pa = [dp * BAR_TO_PA for dp in dps_bar]
    opening = _header_opening_ma(path, header)
    problem = check_grid(currents, dps_pa, flows, opening)
    if problem is not None:
        where = f"{path}"
        if problem.row >= 0 and problem.col >= 0:
            where += f": line {lines_of[(dps_bar[problem.row], currents[problem.col])]}"
        elif problem.row >= 0:
            where += f": pressure_drop_bar={dps_bar[problem.row]:g}"
        elif problem.col >= 0:
            where += f": current_mA={currents[problem.col]:g}"
        raise ValveMapError(f"{where}, column {problem.column}: {problem.message}")
    source = header.get("source", "")
    return MeasuredValveMap(currents, dps_pa, flows, opening, source=source)


def _column_index(path: Path, header_line: int, names: list[str]) -> dict[str, int]:
    """Where each of :data:`COLUMNS` is in the header row ``names`` (each exactly once)."""
    for name in names:
        if name not in COLUMNS:
            raise ValveMapError(
                f"{path}: line {header_line}: unknown column {name!r}; expected exactly "
                f"{', '.join(COLUMNS)} (units are part of the names)"
            )
    index: dict[str, int] = {}
    for column in COLUMNS:
        if names.count(column) != 1:
            raise ValveMapError(
                f"{path}: line {header_line}: column {column} must appear exactly once "
                f"(found {names.count(column)})"
            )
        index[column] = names.index(column)
    return index


def _cells(
    path: Path, header_line: int, rows: list[list[str]], index: dict[str, int]
) -> tuple[dict[tuple[float, float], float], dict[tuple[float, float], int]]:
    """The grid points of the data rows: flow (l/min) and line number per (dp bar, current mA).

    Blank rows are skipped, rows at 0 bar dropped (they must carry no flow).
    """
    cells: dict[tuple[float, float], float] = {}
    lines_of: dict[tuple[float, float], int] = {}
    for offset, row in enumerate(rows[1:], start=1):
        line_no = header_line + offset
        if not row or all(not field.strip() for field in row):
            continue
        if len(row) != len(rows[0]):
            raise ValveMapError(
                f"{path}: line {line_no}: {len(row)} fields, expected {len(rows[0])}"
            )
        current = _number(path, line_no, "current_mA", row[index["current_mA"]].strip())
        dp_bar = _number(
            path, line_no, "pressure_drop_bar", row[index["pressure_drop_bar"]].strip()
        )
        flow = _number(path, line_no, "flow_l_min", row[index["flow_l_min"]].strip())
        if dp_bar < 0.0:
            raise ValveMapError(
                f"{path}: line {line_no}, column pressure_drop_bar: {dp_bar} < 0; the map is "
                "in the metering direction (dp >= 0)"
            )
        if dp_bar == 0.0:
            if flow != 0.0:
                raise ValveMapError(
                    f"{path}: line {line_no}, column flow_l_min: {flow} at zero pressure drop"
                )
            continue
        key = (dp_bar, current)
        if key in cells:
            raise ValveMapError(
                f"{path}: line {line_no}: duplicate point current_mA={current:g}, "
                f"pressure_drop_bar={dp_bar:g} (first on line {lines_of[key]})"
            )
        cells[key] = flow
        lines_of[key] = line_no
    return cells, lines_of


def _header_opening_ma(path: Path, header: dict[str, str]) -> float | None:
    """The header's ``opening_current_mA`` (mA), or None when the file does not state it."""
    if "opening_current_ma" not in header:
        return None
    text = header["opening_current_ma"]
    try:
        return float(text)
    except ValueError as err:
        raise ValveMapError(f"{path}: header opening_current_mA: {text!r} is not a number") from err
