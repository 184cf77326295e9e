"""The replay summary: one JSON document (``--summary S.json``) and a compact printed form.

Fields: log, reader (``blf-batch`` or ``python-can``), frames_read, frames_by_kind,
contract_frames, rejections (by kind), cycles, span_s, states_sequence ([log time since origin
s, state]), faults_seen, wall_time_s, speed_factor (log span / wall time), truncated, warnings,
error (when the input failed midway), and for ``--compare`` the comparison (first_divergence_s,
per-valve max/RMS current difference in mA, state_agreement_percent, fault differences, verdict).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from cps_controller.errors import LogFileError
from cps_controller.replay.compare import fault_names
from cps_controller.replay.offline import OfflineResult


def build_summary(log: Path, result: OfflineResult, *, output: Path | None,
                  truncated: bool, warnings: list[str], error: str | None,
                  reader: str = "python-can") -> dict[str, Any]:
    """The summary document of one replay (JSON-ready); ``reader`` names the frame source
    (``blf-batch``: the native BLF reader in batches; ``python-can``: its readers, frame by
    frame)."""
    speed = result.span_s / result.wall_time_s if result.wall_time_s > 0 else None
    summary: dict[str, Any] = {
        "log": str(log),
        "reader": reader,
        "output": None if output is None else str(output),
        "frames_read": result.frames_read,
        "frames_by_kind": dict(sorted(result.frames_by_kind.items())),
        "contract_frames": dict(sorted(result.contract_frames.items())) or "none",
        "rejections": dict(sorted((k, v) for k, v in result.rejections.items() if v)),
        "cycles": result.cycles,
        "span_s": result.span_s,
        "origin_s": result.origin_s,
        "states_sequence": [[t, s] for t, s in result.states_sequence],
        "states_changes_not_listed": result.states_changes_dropped,
        "faults_seen": fault_names(result.faults_seen),
        "invariant_violations": result.invariant_violations,
        "invariant_examples": result.invariant_examples,
        "frames_written": result.frames_written,
        "wall_time_s": result.wall_time_s,
        "speed_factor": speed,
        "truncated": truncated,
        "warnings": [*warnings, *result.warnings],
        "error": error,
    }
    if result.compare is not None:
        summary["compare"] = result.compare.as_dict()
    return summary


def write_summary(path: Path, summary: dict[str, Any]) -> None:
    """Write the summary as JSON; LogFileError naming the file if it cannot be written."""
    try:
        path.write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    except OSError as err:
        raise LogFileError(f"{path}: cannot write the summary: {err.strerror or err}") from err


def compact_text(summary: dict[str, Any]) -> str:
    """A few human lines: what was read, what was found, what the re-run did."""
    kinds = ", ".join(f"{k} {v}" for k, v in summary["frames_by_kind"].items()) or "none"
    contract = summary["contract_frames"]
    found = contract if isinstance(contract, str) else ", ".join(
        f"{k} {v}" for k, v in contract.items())
    rejections = ", ".join(f"{k} {v}" for k, v in summary["rejections"].items()) or "none"
    speed = summary["speed_factor"]
    lines = [
        f"replay {summary['log']} ({summary.get('reader', 'python-can')} reader): "
        f"{summary['frames_read']} frames ({kinds}); "
        f"our contract's frames: {found}",
        f"  rejections: {rejections}",
        f"  {summary['cycles']} cycles over {summary['span_s']:.3f} s of log in "
        f"{summary['wall_time_s']:.3f} s"
        + (f" ({speed:.0f}x real time)" if speed else ""),
        f"  states: {_states_text(summary['states_sequence'])}; faults seen: "
        f"{', '.join(summary['faults_seen']) or 'none'}",
    ]
    if summary["truncated"]:
        lines.append("  TRUNCATED input")
    lines.extend(f"  warning: {w}" for w in summary["warnings"][:10])
    if summary["error"]:
        lines.append(f"  error: {summary['error']}")
    compare = summary.get("compare")
    if compare:
        maxes = ", ".join(f"{k} {v:.1f}" for k, v in compare["max_current_diff_ma"].items())
        agreement = compare["state_agreement_percent"]
        lines.append(
            f"  compare: {compare['verdict']}; {compare['current_cycles_compared']} current "
            f"cycles and {compare['status_cycles_compared']} status frames compared; "
            f"first divergence "
            f"{_time_text(compare['first_divergence_s'])}; max |dI| mA: {maxes}; states agree "
            f"{'n/a' if agreement is None else f'{agreement:.2f} %'}; fault differences in "
            f"{compare['fault_cycles_differing']} status frames")
    return "\n".join(lines)


def _states_text(sequence: list[list[Any]]) -> str:
    names = [str(s) for _t, s in sequence]
    if len(names) > 12:
        return " -> ".join([*names[:12], f"... ({len(names)} changes)"])
    return " -> ".join(names) or "none"


def _time_text(value: float | None) -> str:
    return "none" if value is None else f"at {value:.6f} s"
