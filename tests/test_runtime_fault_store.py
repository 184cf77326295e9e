"""The persistent fault memory (issue 16, item 7): recorded from the core's fault events,
written atomically, a corrupt file reported and set aside, read and cleared by the CLI."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from tests.test_runtime_service import FakeBus, FakeInputPort, FakeOutputPort, Result

from cps_controller.cli.main import main
from cps_controller.core.types import ControlState, Event, Outputs
from cps_controller.runtime.clock import SimulatedClock
from cps_controller.runtime.executor import CyclicExecutor
from cps_controller.runtime.fault_store import FORMAT, FaultStore
from cps_controller.runtime.service import ControllerService, ServiceTiming
from cps_controller.runtime.stats import CycleStats


class Clock:
    def __init__(self) -> None:
        self.now = 1_700_000_000.0

    def __call__(self) -> float:
        return self.now


def test_record_counts_and_keeps_first_and_last_occurrence_and_state(tmp_path: Path) -> None:
    """Raised twice, cleared once: count 2, first/last times and states, inactive."""
    clock = Clock()
    store = FaultStore(tmp_path / "faults.json", clock)
    store.record("stall", "I_F")
    clock.now += 5.0
    store.record("stall", "SAFE")
    store.cleared("stall")
    store.save()
    loaded = FaultStore(tmp_path / "faults.json").load()
    entry = loaded.entries["stall"]
    assert (entry.count, entry.first_state, entry.last_state, entry.active) == (
        2, "I_F", "SAFE", False)
    assert entry.last_s - entry.first_s == pytest.approx(5.0)
    assert loaded.notes == []


def test_a_save_leaves_no_temporary_file_and_replaces_the_old_one_whole(tmp_path: Path) -> None:
    """After two saves the folder holds the one file, a complete document of the last save."""
    path = tmp_path / "faults.json"
    store = FaultStore(path)
    store.record("joystick_stale", "O")
    store.save()
    store.record("sensor_a", "FALLBACK")
    store.save()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["faults.json"]
    document = json.loads(path.read_text())
    assert document["format"] == FORMAT
    assert {f["fault"] for f in document["faults"]} == {"joystick_stale", "sensor_a"}


def test_an_interrupted_write_never_replaces_the_complete_file(tmp_path: Path) -> None:
    """A save that fails before the rename (no space: simulated by a folder in the way of the
    temporary file) leaves the previous complete file untouched."""
    path = tmp_path / "faults.json"
    store = FaultStore(path)
    store.record("stall", "SAFE")
    store.save()
    before = path.read_text()
    (tmp_path / f".faults.json.partial-{os.getpid()}").mkdir()  # the write cannot open it
    store.record("sensor_b", "FALLBACK")
    with pytest.raises(OSError, match="cannot write the fault memory"):
        store.save()
    assert path.read_text() == before
    assert store.dirty


@pytest.mark.parametrize("content", ['{"format": "cps-controller fault memory 1", "faults": [{',
                                     "[]", '{"format": "other"}', "\xff\xfe"])
def test_a_corrupt_file_is_reported_and_set_aside(tmp_path: Path, content: str) -> None:
    """A truncated or foreign file: a note names it, it is renamed *.corrupt-<time>, the
    memory starts empty and the next save writes a fresh file."""
    path = tmp_path / "faults.json"
    path.write_text(content, encoding="latin-1")
    store = FaultStore(path, Clock()).load()
    assert store.entries == {}
    assert store.notes and "set aside" in store.notes[0]
    assert not path.exists()
    assert (tmp_path / "faults.json.corrupt-1700000000").read_text("latin-1") == content
    store.record("stall", "SAFE")
    store.save()
    assert FaultStore(path).load().entries["stall"].count == 1


class EventController:
    """Raises the stall fault on cycle 3 and clears it on cycle 6."""

    def initial_state(self) -> int:
        return 0

    def step(self, state: int, inputs: object) -> Result:
        events = []
        if state == 3:
            events = [Event(3, "fault_raised", {"fault": "stall", "fault_flags": 1 << 16}),
                      Event(3, "fault_raised", {"fault": "latched", "fault_flags": 1 << 12})]
        if state == 6:
            events = [Event(6, "fault_cleared", {"fault": "stall", "fault_flags": 0})]
        return Result(state + 1, Outputs(state=ControlState.SAFE), events)


def test_the_service_records_fault_events_and_saves_them_off_the_cycle(tmp_path: Path) -> None:
    """The service feeds fault_raised / fault_cleared into the store (not operational flags
    such as latched); the writer thread and shutdown save it."""
    path = tmp_path / "faults.json"
    clock = SimulatedClock()
    executor = CyclicExecutor(clock, 1_500_000, 500_000, 10, CycleStats(64), 10**12)
    service = ControllerService(executor, EventController(), FakeInputPort(), FakeOutputPort(),
                                lambda: FakeBus(), FakeBus(), ServiceTiming(),
                                fault_store=FaultStore(path).load(), fault_min_interval_s=0.0)
    service.run(max_cycles=10)
    service.shutdown()
    entries = FaultStore(path).load().entries
    assert set(entries) == {"stall"}
    assert entries["stall"].count == 1 and not entries["stall"].active


def test_the_faults_command_lists_and_clears_the_memory(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """faults --file: one line per fault; --clear empties it; a corrupt file: exit 2, named,
    and left in place."""
    path = tmp_path / "faults.json"
    store = FaultStore(path)
    store.record("stall", "I_F")
    store.save()
    assert main(["faults", "--file", str(path)]) == 0
    out = capsys.readouterr().out
    assert "stall" in out and "ACTIVE" in out and "x1" in out
    assert main(["faults", "--file", str(path), "--clear"]) == 0
    assert FaultStore(path).load().entries == {}
    path.write_text("{not json")
    assert main(["faults", "--file", str(path)]) == 2
    assert str(path) in capsys.readouterr().err
    assert path.exists()
