"""The replay summary: one JSON document (``--summary S.json``) and a compact printed form.

Fields: log, reader (``blf-batch`` or ``python-can``), frames_read, channel (the one chosen,
or null) and channels (frames by CAN channel, all of the log's), frames_by_kind,
contract_frames, rejections (by kind), unusable (frames and lines the replay could not use and
skipped, by reason: bad timestamps, lines that are no frame, BLF objects that are not frames)
with unusable_examples (the first few, with frame index and line), recording_timing (the log's
own timing faults, judged apart from the controller: recording gaps with where and how long,
recorded status frames off their period), cycles, span_s,
states_sequence ([log time since origin s, state]), faults_seen, wall_time_s, speed_factor (log
span / wall time), truncated, warnings, error (when the input failed midway), and for
``--compare`` the comparison (first_divergence_s, per-valve max/RMS current difference in mA,
state_agreement_percent, fault differences, verdict).
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Final

from cps_controller.files import atomic_path
from cps_controller.replay.compare import fault_names
from cps_controller.replay.offline import OfflineResult

MAX_EXAMPLES: Final = 10  # unusable frames or lines named one by one


def build_summary(log: Path, result: OfflineResult, *, output: Path | None,
                  truncated: bool, warnings: list[str], error: str | None,
                  reader: str = "python-can", unusable: Mapping[str, int] | None = None,
                  unusable_examples: Sequence[str] = (),
                  channel: str | None = None) -> dict[str, Any]:
    """The summary document of one replay (JSON-ready); ``reader`` names the frame source
    (``blf-batch``: the native BLF reader in batches; ``python-can``: its readers, frame by
    frame). ``unusable`` and ``unusable_examples`` are what the log reader itself could not
    use (lines, objects), counted with the frames the source skipped."""
    speed = result.span_s / result.wall_time_s if result.wall_time_s > 0 else None
    skipped = Counter(result.unusable)
    skipped.update(unusable or {})
    summary: dict[str, Any] = {
        "log": str(log),
        "reader": reader,
        "output": None if output is None else str(output),
        "frames_read": result.frames_read,
        "channel": channel,
        "channels": {k: v for k, v in sorted(result.channels.items()) if v},
        "frames_by_kind": dict(sorted(result.frames_by_kind.items())),
        "contract_frames": dict(sorted(result.contract_frames.items())) or "none",
        "rejections": dict(sorted((k, v) for k, v in result.rejections.items() if v)),
        "unusable": dict(sorted((k, v) for k, v in skipped.items() if v)),
        "unusable_examples": [*unusable_examples, *result.unusable_examples][:MAX_EXAMPLES],
        "cycles": result.cycles,
        "span_s": result.span_s,
        "origin_s": result.origin_s,
        "states_sequence": [[t, s] for t, s in result.states_sequence],
        "states_changes_not_listed": result.states_changes_dropped,
        "faults_seen": fault_names(result.faults_seen),
        "recording_timing": _recording_timing(result),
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


def _recording_timing(result: OfflineResult) -> dict[str, Any]:
    """The log's own timing faults, apart from the controller's: recording gaps (the frame
    after each, where it starts since the origin s, how long s) and recorded status frames off
    their period."""
    origin = result.origin_s or 0.0
    return {
        "gaps": result.recording_gap_count,
        "longest_gap_s": result.longest_recording_gap_s,
        "gap_examples": [{"frame": index, "at_s": round(start - origin, 9),
                          "length_s": round(length, 9)}
                         for index, start, length in result.recording_gaps],
        "status_off_period": result.recorded_status_off_period,
        "status_examples": list(result.recorded_status_examples),
    }


def write_summary(path: Path, summary: dict[str, Any]) -> None:
    """Write the summary as JSON, whole or not at all (a temporary name renamed when
    complete); OutputError naming the file and the reason if it cannot be written."""
    with atomic_path(path) as temporary:
        temporary.write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")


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
        f"{summary['frames_read']} frames ({kinds})"
        + (f" of channel {summary['channel']}" if summary.get("channel") is not None else "")
        + "; "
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
    timing = summary.get("recording_timing")
    if timing and (timing["gaps"] or timing["status_off_period"]):
        gaps = timing["gap_examples"]
        first = (f"; first at {gaps[0]['at_s']:.3f} s before frame {gaps[0]['frame']}, "
                 f"{gaps[0]['length_s']:.3f} s" if gaps else "")
        lines.append(
            f"  the recording's own timing (not the controller's): {timing['gaps']} recording "
            f"gaps (longest {timing['longest_gap_s']:.3f} s{first}); "
            f"{timing['status_off_period']} recorded status frames off their period"
            + (f" (first: {timing['status_examples'][0]})" if timing["status_examples"] else ""))
    unusable = summary.get("unusable")
    if unusable:
        lines.append("  not usable, skipped: "
                     + ", ".join(f"{k} {v}" for k, v in unusable.items()))
        lines.extend(f"    {example}" for example in summary["unusable_examples"][:5])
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


def nothing_replayed(summary: dict[str, Any], suffix: str) -> str:
    """Why a replay ran no cycle, in one line (the log held no frame it could use)."""
    unusable = summary["unusable"]
    skipped = sum(unusable.values())
    channel, channels = summary.get("channel"), summary.get("channels") or {}
    if channel is not None and not channels.get(channel):
        listing = ", ".join(f"{k}: {v}" for k, v in channels.items()) or "none"
        return f"no frame on channel {channel} (the log's channels and frames: {listing})"
    if not summary["frames_read"] and not skipped:
        return "the log holds no frames"
    listing = ", ".join(f"{k} {v}" for k, v in unusable.items())
    if not summary["frames_read"]:
        return (f"no line or object of it is a {suffix or 'log'} frame ({listing}): is it a "
                f"{suffix or 'log'} file?")
    return f"none of its {summary['frames_read']} frames could be used ({listing})"
