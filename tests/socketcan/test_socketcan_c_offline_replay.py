"""`replay` of the bench's candump -L log, offline: the live run's states, in their order.

The replay runs in the background while the lone controller's tests use vcan0 (conftest.py:
bench_replay); this test reads its outcome.
"""

from __future__ import annotations

import json
import re
from typing import Any

import pytest

from .conftest import Bench
from .rig import DRIVING, STATUS_ID, Background, dedup, needs_vcan, state_of

pytestmark = [pytest.mark.socketcan, needs_vcan]


def test_a_candump_log_of_the_bench_replayed_offline_goes_through_the_same_states(
        bench: Bench, bench_replay: Background) -> None:
    """`replay` of the candump -L log (up to the link going down) re-runs the controller
    through the live run's states in their order (from its CPS_Status frames), starting in
    the same state, breaking no safety invariant.

    The live controller in the guest runs about one slot in five (it overruns, the executor
    skips the missed slots); the re-run steps every 1.5 ms slot of the log, so it may pass
    through a short state the live one stepped over, and it goes on past the last recorded
    status to the log's last input frame: the live sequence must be an ordered subsequence
    of the re-run's. The re-run follows the recording's status grid, which the skipped slots
    made irregular: status_period findings are the recording's, not the re-run's, and the
    only ones allowed."""
    recorded = dedup(state_of(f) for f in bench.before_link_down() if f.can_id == STATUS_ID)
    assert set(recorded) & DRIVING, recorded
    code, out, err = bench_replay.result()
    assert code in (0, 1), out + err  # 1: the currents differ from the recording
    summary = json.loads((bench.rig.log_dir / "replay_summary.json").read_text())
    assert summary["error"] is None, summary["error"]
    assert invariant_rules(summary) <= {"status_period", "status_missing"}, out
    rerun = dedup(state for _, state in summary["states_sequence"])
    context = (recorded, rerun, summary.get("compare"))
    assert rerun[0] == recorded[0], context
    assert is_subsequence(recorded, rerun), context


def invariant_rules(summary: dict[str, Any]) -> set[str]:
    """The rules the replay summary's invariant warning names (empty if none broke)."""
    for warning in summary["warnings"]:
        match = re.search(r"safety invariant violations \(([^)]*)\)", str(warning))
        if match:
            return {rule.strip() for rule in match.group(1).split(",")}
    assert not summary["invariant_violations"], summary
    return set()


def is_subsequence(short: list[str], long: list[str]) -> bool:
    """True if ``short`` appears in ``long`` in order (not necessarily adjacent)."""
    items = iter(long)
    return all(any(item == wanted for item in items) for wanted in short)
