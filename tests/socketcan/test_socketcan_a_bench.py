"""Plant and controller as separate processes on vcan0: frames both ways, E2E, link loss.

The tests run in this order on one bench (conftest.py): flow, link down and up ending with
SIGTERM, the plant's report. The offline replay of the bench's candump log runs alongside the
next phase (test_socketcan_c_offline_replay.py).
"""

from __future__ import annotations

import json
import signal
from collections import Counter

import pytest

from .conftest import Bench
from .rig import (
    CHECK_FAILURES,
    CONTRACT_IDS,
    CURRENTS_ID,
    DRIVING,
    FOREIGN,
    INPUT_GROUPS,
    STATUS_ID,
    Frame,
    counter_breaks,
    counters,
    currents_of,
    dedup,
    e2e_crc,
    needs_vcan,
    run_tool,
    state_of,
)

pytestmark = [pytest.mark.socketcan, needs_vcan]

# While vcan0 is down the controller re-opens the bus every bus.reopen_delay_ms (100 ms) and
# the first receive fails again: each try is one bus error. This many of them keep the link
# down for over 3 s of controller time, longer than the input time-outs (GUEST_SET), so both
# sides resynchronise their alive counters afterwards instead of counting a jump.
BUS_ERRORS_WHILE_DOWN = 32


def _driving_status(frame: Frame) -> bool:
    return frame.can_id == STATUS_ID and state_of(frame) in DRIVING


def test_run_and_plant_exchange_e2e_protected_frames_both_ways(bench: Bench) -> None:
    """With plant and controller as processes on vcan0, the controller accepts every input
    group, sends currents and status, and every frame on the bus has a valid CRC and an alive
    counter stepping by one; no frame fails a check at the controller."""
    bench.capture.first("CPS_Status in a driving state", _driving_status, ids=[STATUS_ID])
    stats = bench.controller.wait_stats(
        "every input group accepted, status frames sent",
        lambda s: all(s[f"input_accepted_{g}"] > 0 for g in INPUT_GROUPS)
        and s["status_frames_sent"] > 0)
    seen = counters(stats)
    # counter_jump too: frames queued during set-up are discarded, not drained as a backlog
    # that overflowed the socket.
    zero = (*CHECK_FAILURES, "counter_jump", *FOREIGN)
    assert {name: seen[name] for name in zero} == dict.fromkeys(zero, 0), seen
    assert stats["bus_errors"] == 0 and stats["cycle_errors"] == 0

    frames = bench.capture.frames()
    ours = [f for f in frames if f.can_id in CONTRACT_IDS]
    by_id = Counter(f.can_id for f in ours)
    assert set(by_id) == set(CONTRACT_IDS), {f"{k:03X}": v for k, v in by_id.items()}
    malformed = [f.line for f in ours if f.extended or f.remote or f.fd or len(f.data) != 8]
    assert not malformed
    bad_crc = [f.line for f in ours if f.data[0] != e2e_crc(f.can_id, f.data)]
    assert not bad_crc
    # candump sees every frame on the bus: a break would be a frame a sender lost.
    breaks = counter_breaks(ours, CONTRACT_IDS)
    assert not breaks, breaks[:20]


def test_link_down_is_a_counted_bus_error_and_safe_state_then_the_bus_reopens(
        bench: Bench) -> None:
    """`ip link set vcan0 down` mid-run: bus errors are counted, the controller goes SAFE
    with no traceback; after `up` the bus is re-opened and frames flow again; SIGTERM then
    sends 0 mA on all four valves as the last currents frame, a SAFE status, and exit 0."""
    controller, capture = bench.controller, bench.capture
    bench.wait_input_frames()  # the input log (conftest.py) is what came before the link-down
    _, before = controller.fresh_stats()
    mark = controller.mark()
    bench.link_down_at_frame = capture.mark()
    run_tool("ip", "link", "set", "vcan0", "down")
    try:
        controller.wait_for("bus_error", after=mark)
        down = controller.wait_stats(
            f"SAFE with {BUS_ERRORS_WHILE_DOWN} bus errors",
            lambda s: s["state"] == "SAFE"
            and s["bus_errors"] >= before["bus_errors"] + BUS_ERRORS_WHILE_DOWN, after=mark)
        up_mark = controller.mark()
        frames_at_up = capture.mark()
    finally:
        run_tool("ip", "link", "set", "vcan0", "up")
    assert down["fault_flags"] & 0x2000, down  # RUNTIME_FAULT: the bus error forced SAFE
    # Frames flow again: inputs accepted after the re-open, currents and status on the bus.
    flowing = controller.wait_stats(
        "inputs accepted again after the re-open",
        lambda s: s["bus_up"] and s["input_accepted_chamber"] > down["input_accepted_chamber"]
        and s["status_frames_sent"] > down["status_frames_sent"], after=up_mark)
    # The bus came back by a re-open (the last bus event before the flow), not by itself.
    upto = controller.events().index(flowing)
    bus_events = [e["event"] for e in controller.events()[up_mark:upto]
                  if e.get("event") in ("bus_error", "bus_reopened")]
    assert bus_events and bus_events[-1] == "bus_reopened", bus_events[-5:]
    first_status = capture.first("a status frame after the re-open", lambda f: True,
                                 frames_at_up, ids=[STATUS_ID])
    capture.first("a currents frame after the re-open", lambda f: True, frames_at_up,
                  ids=[CURRENTS_ID])
    assert flowing["bus_reopens"] > before["bus_reopens"]

    controller.popen.send_signal(signal.SIGTERM)
    assert controller.wait_exit() == 0, controller.tail()
    events = controller.events()
    names = [e.get("event") for e in events]
    assert "zero_currents_sent" in names, controller.tail()
    assert "cycle_error" not in names
    assert "Traceback" not in controller.text()
    stopped = next(e for e in events if e.get("event") == "loop_stopped")
    assert stopped["reason"] == "SIGTERM" and stopped["bus_errors"] >= BUS_ERRORS_WHILE_DOWN

    # The loop left SAFE after the re-open; the shutdown's status is SAFE again.
    running = capture.first("a status other than SAFE after the re-open",
                            lambda f: state_of(f) != "SAFE", first_status, ids=[STATUS_ID])
    final = capture.first("the shutdown's SAFE status", lambda f: state_of(f) == "SAFE",
                          running, ids=[STATUS_ID])
    tail = capture.frames()[frames_at_up:]
    last_currents = [f for f in tail if f.can_id == CURRENTS_ID][-1]
    assert currents_of(last_currents) == (0, 0, 0, 0), last_currents.line
    statuses = [state_of(f) for f in tail if f.can_id == STATUS_ID]
    assert statuses[-1] == "SAFE", dedup(statuses)
    # Zero currents, then the final status: no currents frame after it (the plant sends on).
    assert not [f.line for f in capture.frames()[final:] if f.can_id == CURRENTS_ID]


def test_the_plant_drivers_took_the_currents_and_the_last_command_was_zero(
        bench: Bench) -> None:
    """The plant's drivers accepted the controller's currents, none failing a check, saw its
    status frames, and the last command they got was 0 mA on all four valves."""
    assert bench.plant.stop() == 0, bench.plant.tail()
    report = json.loads(bench.report_path.read_text())
    node = report["node_counters"]
    assert node["currents_accepted"] > 0, node
    # Alive-counter jumps are frames the plant's receive queue dropped while the emulated
    # plant stalled (the bench capture shows the controller sent them all): not E2E failures.
    assert set(node["rejected_by_reason"]) <= {"counter_jump"}, node
    # Its status monitor counts rejections without a reason: the same drops show there; the
    # frames themselves were all valid (the flow test checks every CRC and counter on the bus).
    assert report["status_times_s"]
    assert {state for _, state in report["states"]} & DRIVING, report["states"]
    assert report["last_command_ma"] == [0.0, 0.0, 0.0, 0.0], report["last_command_ma"]
    assert "Traceback" not in bench.plant.text()
