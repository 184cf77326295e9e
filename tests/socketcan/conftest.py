"""The two phases of the socketcan suite, each a set of processes started once and reused.

``bench``: candump, ``plant`` and ``run`` as separate processes on vcan0 (frame flow, E2E,
link down and up, SIGTERM). ``lone_controller``: candump and a second ``run`` with nobody
else on the bus (can-utils frames, counters exact), a plant joining at the end (SIGKILL).
The phases share vcan0, so the second ends every process of the first before it starts.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from .rig import (
    CONFIG,
    GUEST_SET,
    INPUT_IDS,
    START_TIMEOUT_S,
    Background,
    Capture,
    Controller,
    Frame,
    Proc,
    Rig,
    candump_line,
    keep_dir_for,
)

# The recorded input log: the plant's frames of the bench before the link went down, at least
# this many (the link-down test waits for them: a plant emulated on a loaded host sends only
# tens of frames a second, and a thin log would make the played-log checks thin) and at most
# this many (on a fast guest: canplayer, the flood and replay --realtime each play it in full).
MIN_INPUT_FRAMES = 60
MAX_INPUT_FRAMES = 400


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    """With CPS_SOCKETCAN_LOG_DIR (the CI stage), each test's outcome, and a failure's
    report, go to progress.txt there at once: a guest past its time-out loses pytest's
    summary, and the times show where the guest's minutes went."""
    root = os.environ.get("CPS_SOCKETCAN_LOG_DIR")
    if not root or (report.passed and report.when != "call"):
        return
    Path(root).mkdir(parents=True, exist_ok=True)
    with open(Path(root) / "progress.txt", "a", encoding="utf-8") as progress:
        progress.write(f"{time.strftime('%H:%M:%S')} {report.outcome} {report.when} "
                       f"{report.duration:.1f}s {report.nodeid}\n")
        if report.failed:
            progress.write(report.longreprtext + "\n")


@dataclass
class Bench:
    """Phase one: plant and controller exchanging frames on vcan0, candump recording."""

    rig: Rig
    capture: Capture
    plant: Proc
    controller: Controller
    report_path: Path
    link_down_at_frame: int | None = None  # capture length when vcan0 was taken down

    def wait_input_frames(self, count: int = MIN_INPUT_FRAMES) -> None:
        """Wait until the capture holds ``count`` of the plant's classic input frames."""
        seen = 0

        def counted(frame: Frame) -> bool:
            nonlocal seen
            seen += not (frame.extended or frame.remote or frame.fd)
            return seen >= count

        self.capture.first(f"{count} of the plant's frames", counted, ids=INPUT_IDS)

    def before_link_down(self) -> list[Frame]:
        """The captured frames up to the moment vcan0 went down (all, if it never did)."""
        frames = self.capture.frames()
        end = len(frames) if self.link_down_at_frame is None else self.link_down_at_frame
        return frames[:end]


@pytest.fixture(scope="session")
def bench(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Bench]:
    rig = Rig(tmp_path_factory.mktemp("bench"), keep_dir_for("bench"))
    try:
        capture = rig.capture("bench_candump")
        report = rig.log_dir / "plant_report.json"
        # A long run, ended by SIGTERM: the scenario's script ends after 7 s, the plant goes on.
        plant = rig.plant("plant", report, "--duration", "3600")
        controller = rig.controller("controller")
        plant.wait_for("plant_ready", timeout_s=START_TIMEOUT_S)
        controller.wait_for("loop_started", timeout_s=START_TIMEOUT_S)
        plant.wait_for("scenario_started", timeout_s=START_TIMEOUT_S)
        yield Bench(rig, capture, plant, controller, report)
    finally:
        rig.stop_all()
        rig.keep()


@pytest.fixture(scope="session")
def input_log(bench: Bench) -> Path:
    """A recorded input log (candump -L): the plant's frames (pressures, position, joystick,
    supply) of the bench before the link went down, from the first on, MIN_INPUT_FRAMES to
    MAX_INPUT_FRAMES of them.

    Its alive counters step by one per ID (the bench test checks the capture they come from).
    """
    if bench.link_down_at_frame is None:  # the link-down test has not run (a -k selection)
        bench.wait_input_frames()
    chosen = [f for f in bench.before_link_down()
              if f.can_id in INPUT_IDS and not (f.extended or f.remote or f.fd)]
    chosen = chosen[:MAX_INPUT_FRAMES]
    assert len(chosen) >= MIN_INPUT_FRAMES, f"only {len(chosen)} input frames recorded"
    path = bench.rig.log_dir / "input.log"
    path.write_text("".join(candump_line(f.can_id, f.data, f.time_s) + "\n" for f in chosen))
    return path


@dataclass
class LoneController:
    """Phase two: one controller on vcan0, candump recording, nobody else sending."""

    rig: Rig
    capture: Capture
    controller: Controller


@pytest.fixture(scope="session")
def bench_replay(bench: Bench, input_log: Path) -> Background:
    """``replay`` of the bench's candump log up to the link going down, offline, started in the
    background as soon as the bench has ended (it needs no bus); the replay test reads it."""
    bench.rig.stop_all()
    log = bench.rig.log_dir / "bench_until_link_down.log"
    log.write_text("".join(f.line + "\n" for f in bench.before_link_down()))
    sets = [a for s in GUEST_SET for a in ("--set", s)]
    return bench.rig.run_in_background(
        "replay_offline", "replay", str(log), "--config", CONFIG, *sets, "--compare",
        "--summary", str(bench.rig.log_dir / "replay_summary.json"))


@pytest.fixture(scope="session")
def doctor_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Background]:
    """``doctor --json``, started in the background when first asked for (the lone
    controller's phase asks at its start: vcan0 stays up then)."""
    rig = Rig(tmp_path_factory.mktemp("doctor"), keep_dir_for("doctor"))
    try:
        yield rig.run_in_background("doctor", "doctor", "--json")
    finally:
        rig.stop_all()
        rig.keep()


@pytest.fixture(scope="session")
def lone_controller(bench: Bench, input_log: Path, bench_replay: Background,
                    doctor_run: Background,
                    tmp_path_factory: pytest.TempPathFactory) -> Iterator[LoneController]:
    """Phase two. The bench has ended (bench_replay ends it); the offline replay and doctor run
    alongside, on their own: neither sends a frame, and vcan0 stays up."""
    bench.rig.stop_all()  # phase one's processes must not send any more
    rig = Rig(tmp_path_factory.mktemp("lone"), keep_dir_for("lone"))
    try:
        capture = rig.capture("lone_candump")
        controller = rig.controller("controller")
        controller.wait_for("loop_started", timeout_s=START_TIMEOUT_S)
        controller.wait_for("cycle_stats", timeout_s=START_TIMEOUT_S)
        yield LoneController(rig, capture, controller)
    finally:
        rig.stop_all()
        rig.keep()
