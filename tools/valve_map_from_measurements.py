#!/usr/bin/env python3
"""Turn static flow measurements (scattered points) into a valve-map CSV and plot it like Fig. 7b.

Input CSV: columns current_mA, pressure_drop_bar, flow_l_min (units in the names; '#' comments
allowed), one row per measured point, in any order and not on a grid. Method:

1. Pressure-drop levels: ``--dp-levels`` (bar), or clusters of the measured drops (neighbours
   closer than ``--dp-cluster``, relative), each at its median. Each point is assigned to the
   nearest level and its flow moved to that level with the orifice law, q * sqrt(level / dp)
   (a valve's flow coefficient varies little over a small dp difference, the flow does not).
2. At each level the points are sorted by current and made monotone (pool-adjacent-violators
   isotonic fit: noise must not make the inverse ambiguous), then interpolated linearly onto the
   current grid (``--current-step`` mA from 0 to ``--max-current-ma``). Currents beyond the
   measured range at a level repeat the nearest measured flow.
3. Flow at or below the opening current is set to 0: given by ``--opening-current-ma``, or the
   largest grid current whose fitted flow is below ``--zero-flow-l-min`` at every level.

Output: the map CSV (header says it is derived from measurements and names the input) and a PNG
of current over flow for each pressure drop, the *inverted* characteristic of Fig. 7b.

Usage: python tools/valve_map_from_measurements.py measurements.csv --out map.csv [--plot map.png]
"""

from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path

COLUMNS = ("current_mA", "pressure_drop_bar", "flow_l_min")


def read_points(path: Path) -> list[tuple[float, float, float]]:
    """(current mA, dp bar, flow l/min) rows of a measurement CSV; exits on errors."""
    lines = [ln for ln in path.read_text(encoding="utf-8").splitlines() if not ln.startswith("#")]
    reader = csv.DictReader(lines)
    missing = [c for c in COLUMNS if c not in (reader.fieldnames or [])]
    if missing:
        raise SystemExit(f"{path}: missing column(s) {missing}; expected {', '.join(COLUMNS)}")
    points = []
    for line_no, row in enumerate(reader, start=2):
        try:
            values = tuple(float(row[c]) for c in COLUMNS)
        except (TypeError, ValueError) as err:
            raise SystemExit(f"{path}: data row {line_no}: not a number ({err})") from err
        if not all(math.isfinite(v) for v in values) or values[1] <= 0.0:
            continue  # dp <= 0 carries no coefficient; non-finite points are dropped
        points.append((values[0], values[1], max(0.0, values[2])))
    if not points:
        raise SystemExit(f"{path}: no usable points")
    return points


def isotonic(values: list[float]) -> list[float]:
    """Non-decreasing least-squares fit (pool adjacent violators)."""
    blocks: list[list[float]] = []  # [mean, weight]
    for v in values:
        blocks.append([v, 1.0])
        while len(blocks) > 1 and blocks[-2][0] > blocks[-1][0]:
            m2, w2 = blocks.pop()
            m1, w1 = blocks.pop()
            blocks.append([(m1 * w1 + m2 * w2) / (w1 + w2), w1 + w2])
    fitted: list[float] = []
    for mean, weight in blocks:
        fitted.extend([mean] * int(weight))
    return fitted


def interpolate(xs: list[float], ys: list[float], x: float) -> float:
    if x <= xs[0]:
        return ys[0]
    if x >= xs[-1]:
        return ys[-1]
    for i in range(1, len(xs)):
        if x <= xs[i]:
            span = xs[i] - xs[i - 1]
            t = 0.0 if span == 0.0 else (x - xs[i - 1]) / span
            return ys[i - 1] + t * (ys[i] - ys[i - 1])
    return ys[-1]


def cluster_levels(dps_sorted: list[float], relative_gap: float) -> list[float]:
    """Group sorted pressure drops whose neighbours differ by < relative_gap; median per group."""
    groups: list[list[float]] = [[dps_sorted[0]]]
    for dp in dps_sorted[1:]:
        if dp - groups[-1][-1] <= relative_gap * groups[-1][-1]:
            groups[-1].append(dp)
        else:
            groups.append([dp])
    return [round(g[len(g) // 2], 1) for g in groups]


def build_grid(
    points: list[tuple[float, float, float]], args: argparse.Namespace
) -> tuple[list[float], list[float], list[list[float]], float]:
    """(dp levels bar, currents mA, flows l/min per level, opening current mA)."""
    if args.dp_levels:
        levels = sorted(set(args.dp_levels))
    else:
        levels = cluster_levels(sorted(dp for _, dp, _ in points), args.dp_cluster)
    per_level: dict[float, list[tuple[float, float]]] = {lv: [] for lv in levels}
    for current, dp, flow in points:
        level = min(levels, key=lambda lv: abs(lv - dp))
        per_level[level].append((current, flow * math.sqrt(level / dp)))
    steps = round(args.max_current_ma / args.current_step)
    currents = [round(k * args.current_step, 6) for k in range(steps + 1)]
    if currents[-1] != args.max_current_ma:
        currents.append(args.max_current_ma)
    flows = []
    for level in levels:
        pts = sorted(per_level[level])
        if len(pts) < 2:
            raise SystemExit(f"pressure drop {level:g} bar: fewer than 2 points")
        xs = [p[0] for p in pts]
        ys = isotonic([p[1] for p in pts])
        flows.append([interpolate(xs, ys, c) for c in currents])
    if args.opening_current_ma is not None:
        opening = max(c for c in currents if c <= args.opening_current_ma)
    else:
        opening = 0.0
        for i, c in enumerate(currents):
            if all(row[i] <= args.zero_flow_l_min for row in flows):
                opening = c
            else:
                break
    for row in flows:
        for i, c in enumerate(currents):
            if c <= opening:
                row[i] = 0.0
        for i in range(1, len(row)):  # re-assert monotonicity after zeroing and rounding
            row[i] = max(row[i], row[i - 1])
    return levels, currents, flows, opening


def write_map(path: Path, source: Path, levels: list[float], currents: list[float],
              flows: list[list[float]], opening: float) -> None:  # fmt: skip
    lines = [
        f"# source: derived from static flow measurements in {source.name} by "
        "tools/valve_map_from_measurements.py",
        "# model: isotonic fit per pressure drop, flows moved to each level by sqrt(dp) scaling",
        f"# opening_current_mA: {opening:g}",
        "current_mA,pressure_drop_bar,flow_l_min",
    ]
    for level, row in zip(levels, flows, strict=True):
        lines += [f"{c:g},{level:g},{q:.6f}" for c, q in zip(currents, row, strict=True)]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def plot_map(path: Path, levels: list[float], currents: list[float], flows: list[list[float]],
             points: list[tuple[float, float, float]] | None = None) -> None:  # fmt: skip
    """Current over flow for each pressure drop (Fig. 7b)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 5.0))
    for level, row in zip(levels, flows, strict=True):
        ax.plot(row, currents, label=f"{level:g} bar")
    if points:
        ax.scatter([p[2] for p in points], [p[0] for p in points], s=4, c="grey", alpha=0.4,
                   label="measured")  # fmt: skip
    ax.set_xlabel("flow rate [l/min]")
    ax.set_ylabel("valve current [mA]")
    ax.set_title("Inverted flow characteristic (current over flow)")
    ax.grid(True, alpha=0.3)
    ax.legend(title="pressure drop", fontsize="small")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("measurements", type=Path)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--plot", type=Path, default=None, help="PNG path (default: beside --out)")
    parser.add_argument("--dp-levels", type=float, nargs="*", default=None, help="bar")
    parser.add_argument(
        "--dp-cluster", type=float, default=0.1, help="relative gap that separates derived levels"
    )
    parser.add_argument("--current-step", type=float, default=25.0, help="mA")
    parser.add_argument("--max-current-ma", type=float, default=1600.0)
    parser.add_argument("--opening-current-ma", type=float, default=None)
    parser.add_argument("--zero-flow-l-min", type=float, default=0.05)
    args = parser.parse_args(argv)
    points = read_points(args.measurements)
    levels, currents, flows, opening = build_grid(points, args)
    write_map(args.out, args.measurements, levels, currents, flows, opening)
    plot_path = args.plot or args.out.with_suffix(".png")
    plot_map(plot_path, levels, currents, flows, points)
    print(f"wrote {args.out} ({len(levels)} pressure drops x {len(currents)} currents, "
          f"opening {opening:g} mA) and {plot_path}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
