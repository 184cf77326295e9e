"""The facts of one offline re-run (:class:`OfflineResult`); the summary is built from them."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Final

from cps_controller.replay.compare import CompareResult

MAX_STATE_CHANGES: Final = 1000  # the summary lists this many, then counts
MAX_RECORDED_STATUS_EXAMPLES: Final = 10


@dataclass
class OfflineResult:
    """Facts of one offline run: what was read (filled by the source), what the re-run did
    (filled by the engine). Times are s on the log's clock; ``wall_time_s`` is the host's."""

    frames_read: int = 0
    frames_by_kind: Counter[str] = field(default_factory=Counter)
    contract_frames: Counter[str] = field(default_factory=Counter)
    rejections: Counter[str] = field(default_factory=Counter)
    cycles: int = 0
    origin_s: float | None = None
    first_frame_s: float | None = None
    last_frame_s: float | None = None
    states_sequence: list[tuple[float, str]] = field(default_factory=list)
    states_changes_dropped: int = 0
    faults_seen: int = 0
    frames_written: int = 0
    warnings: list[str] = field(default_factory=list)
    compare: CompareResult | None = None
    wall_time_s: float = 0.0
    invariant_violations: int = 0
    invariant_examples: list[dict[str, object]] = field(default_factory=list)
    #: Frames the source skipped, by reason (bad timestamps), and the first few as text.
    unusable: Counter[str] = field(default_factory=Counter)
    unusable_examples: list[str] = field(default_factory=list)
    #: The log's own timing: frame-free spans longer than the recording-gap limit (count,
    #: longest s, the first few as (frame index after it, start s, length s)) and recorded
    #: status frames off their period (count, the first few as text). Not the controller's.
    #: Frames by CAN channel (python-can's numbering, as text), all channels of the log.
    channels: Counter[str] = field(default_factory=Counter)
    recording_gap_count: int = 0
    longest_recording_gap_s: float = 0.0
    recording_gaps: list[tuple[int, float, float]] = field(default_factory=list)
    recorded_status_off_period: int = 0
    recorded_status_examples: list[str] = field(default_factory=list)

    @property
    def span_s(self) -> float:
        if self.first_frame_s is None or self.last_frame_s is None:
            return 0.0
        return max(0.0, self.last_frame_s - self.first_frame_s)
