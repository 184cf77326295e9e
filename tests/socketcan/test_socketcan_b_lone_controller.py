"""One controller alone on vcan0, fed by can-utils and `replay --realtime`; then SIGKILL.

With nobody else on the bus every counter change is known: a frame from cansend changes
exactly one of the input port's counters, a played log changes exactly the accepted counts
of its groups. Before a feed that is accepted the test waits until the inputs have gone
stale (over the input time-out of rig.GUEST_SET), so the first frame of each group
resynchronises its alive counter.
"""

from __future__ import annotations

import json
import signal
import time
from collections import Counter
from pathlib import Path

import pytest

from .conftest import LoneController
from .rig import (
    CHAMBER_ID,
    CHANNEL,
    CONTRACT_IDS,
    CURRENTS_ID,
    DRIVING,
    INPUT_IDS,
    STATUS_ID,
    STEP_TIMEOUT_S,
    Frame,
    counter_changes,
    currents_of,
    database,
    needs_vcan,
    parse_candump_line,
    protect,
    run_tool,
    state_of,
    stop_process,
)

pytestmark = [pytest.mark.socketcan, needs_vcan]


def _chamber_payload() -> bytes:
    """A valid CPS_ChamberPressures payload: p_A 100 bar, p_B 50 bar, both OK, counter 0."""
    data = database().encode_message(CHAMBER_ID, {
        "CRC": 0, "AliveCounter": 0, "PressureA": 100.0, "PressureB": 50.0, "StatusA": 0,
        "StatusB": 0})
    return protect(CHAMBER_ID, bytes(data))


CHAMBER_PAYLOAD = _chamber_payload()
# The flood: IDs no contract frame uses, 11-bit and 29-bit (whose low 11 bits are not ours).
FLOOD_ID, FLOOD_EXTENDED_ID = 0x7A5, 0x1ABCDE00
FLOOD_BURST = 16
FLOOD_FRAMES = 1000  # at least this many of each kind while the log plays


# cansend frame -> the only input counter it may change
CANSEND_CASES = {
    "valid": (f"100#{CHAMBER_PAYLOAD.hex()}", {"accepted_chamber": 1}),
    "bad_crc": (f"100#{bytes((CHAMBER_PAYLOAD[0] ^ 0x5A,)).hex()}{CHAMBER_PAYLOAD[1:].hex()}",
                {"bad_crc": 1}),
    "wrong_dlc": (f"100#{CHAMBER_PAYLOAD[:6].hex()}", {"wrong_dlc": 1}),
    "extended_id": (f"00000100#{CHAMBER_PAYLOAD.hex()}", {"extended_id": 1}),
    "remote_frame": ("100#R", {"remote_frame": 1}),
    # CAN_ERR_FLAG | CAN_ERR_CRTL: delivered by the socket's error-frame mask, not a filter
    "error_frame": ("20000004#0000000000000000", {"error_frame": 1}),
    "fd_frame": (f"100##0{CHAMBER_PAYLOAD.hex()}", {"fd_frame": 1}),
}


def _log_frames(log: Path) -> list[Frame]:
    return [f for f in map(parse_candump_line, log.read_text().splitlines()) if f]


def _expected_accepted(log: Path) -> dict[str, int]:
    """The accepted-count changes a played input log makes: its frames per group."""
    counts = Counter(f.can_id for f in _log_frames(log))
    return {f"accepted_{INPUT_IDS[frame_id]}": n for frame_id, n in counts.items()}


def test_the_kernel_holds_the_ports_filters_and_error_mask(lone_controller: LoneController) -> None:
    """/proc/net/can lists the controller's receive filters (the six contract IDs, 11-bit
    mask) and an error-frame mask on vcan0."""
    filters = Path("/proc/net/can/rcvlist_fil").read_text()
    rows = {tuple(line.split()[:3]) for line in filters.splitlines() if CHANNEL in line}
    for frame_id in CONTRACT_IDS:
        assert (CHANNEL, f"{frame_id:03x}", "000007ff") in rows, filters
    errors = Path("/proc/net/can/rcvlist_err").read_text()
    assert any(line.split()[:1] == [CHANNEL] for line in errors.splitlines()), errors


@pytest.mark.parametrize("case", list(CANSEND_CASES))
def test_a_cansend_frame_is_counted_as_what_it_is(
        lone_controller: LoneController, case: str) -> None:
    """cansend of a valid chamber frame is accepted; with a bad CRC, a wrong DLC, a 29-bit
    ID, as a remote frame, an error frame or a CAN FD frame it is rejected and counted as
    exactly that: one counter changes by one, nothing is accepted."""
    if case == "fd_frame":
        mtu = int(Path(f"/sys/class/net/{CHANNEL}/mtu").read_text())
        assert mtu == 72, f"{CHANNEL} is not FD-capable (mtu {mtu})"
    controller = lone_controller.controller
    # Only an accepted frame touches the alive-counter history; the valid one must come
    # after a silence, so its counter starts afresh.
    mark, before = controller.wait_inputs_stale() if case == "valid" else (
        controller.fresh_stats())
    frame, expected = CANSEND_CASES[case]
    run_tool("cansend", CHANNEL, frame)
    after = controller.wait_stats(
        f"{case} counted", lambda s: s["frames_received"] > before["frames_received"],
        after=mark)
    assert counter_changes(before, after) == expected
    assert after["frames_received"] - before["frames_received"] == 1
    assert after["cycle_errors"] == 0


def test_canplayer_feeds_a_recorded_input_log_into_run(
        lone_controller: LoneController, input_log: Path) -> None:
    """canplayer plays a recorded input log into the running controller: every frame of it
    is accepted (per group, exactly the log's count) and none fails a check."""
    controller = lone_controller.controller
    expected = _expected_accepted(input_log)
    mark, before = controller.wait_inputs_stale()
    run_tool("canplayer", "-I", str(input_log), timeout_s=STEP_TIMEOUT_S)
    total = sum(expected.values())
    after = controller.wait_stats(
        "the played frames", lambda s: s["frames_received"] >= before["frames_received"] + total,
        after=mark)
    assert counter_changes(before, after) == expected


def test_kernel_filters_keep_a_cangen_flood_of_unrelated_ids_away(
        lone_controller: LoneController, input_log: Path) -> None:
    """cangen floods vcan0 with unrelated 11- and 29-bit IDs while canplayer plays the input
    log: the controller receives exactly the log's frames (none dropped, none of the flood,
    unknown_id unchanged at 0), and candump saw the flood."""
    controller, capture = lone_controller.controller, lone_controller.capture
    rig = lone_controller.rig
    expected = _expected_accepted(input_log)
    total = sum(expected.values())
    mark, before = controller.wait_inputs_stale()
    captured_before = capture.mark()
    # Bursts of FLOOD_BURST frames every millisecond (as often as the guest's timers allow)
    # until the playback is over, then SIGTERM by PID. Not flat out: on a fast host that would
    # be more lines than the suite's Python can read from candump.
    flood_args = ["-g", "1", "-c", str(FLOOD_BURST), "-L", "8"]
    floods = [rig.tool("cangen", CHANNEL, *flood_args, "-I", f"{FLOOD_ID:03X}"),
              rig.tool("cangen", CHANNEL, "-e", *flood_args, "-I", f"{FLOOD_EXTENDED_ID:08X}")]
    try:
        flooding = capture.first("the flood", lambda f: True, captured_before,
                                 ids=[FLOOD_EXTENDED_ID])
        run_tool("canplayer", "-I", str(input_log), timeout_s=STEP_TIMEOUT_S)
        # Still flooding when the playback ended: the flood overlapped all of it.
        assert [flood.poll() for flood in floods] == [None, None], [
            flood.communicate() for flood in floods]
    finally:
        for flood in floods:
            stop_process(flood, STEP_TIMEOUT_S)  # cangen ends on SIGTERM (exit status 1)
    after = controller.wait_stats(
        "the played frames", lambda s: s["frames_received"] >= before["frames_received"] + total,
        after=mark)
    # One more stats line: anything of the flood that got through would show by now.
    settled = controller.wait_for("cycle_stats", after=controller.events().index(after) + 1)
    received = settled["frames_received"] - before["frames_received"]
    changes = counter_changes(before, settled)
    dropped = {k: v - changes.get(k, 0) for k, v in expected.items()}
    frames = capture.frames()[flooding:]
    by_id = Counter(f.can_id for f in frames if f.can_id in (FLOOD_ID, FLOOD_EXTENDED_ID))
    # The figures, whatever the outcome: tools/socketcan_ci.sh prints them with its result.
    (rig.log_dir / "flood.json").write_text(json.dumps({
        "flood_frames_seen_by_candump": {f"{k:X}": v for k, v in sorted(by_id.items())},
        "played_frames": total, "received_by_controller": received,
        "dropped_per_group": dropped, "unknown_id_change": changes.get("unknown_id", 0),
        "extended_id_change": changes.get("extended_id", 0)}))
    rig.keep()
    assert changes == expected, f"dropped per group: {dropped}"
    assert received == total
    # The flood filled the bus around the played frames (candump, which has no filter, may
    # lose some of it: only at least FLOOD_FRAMES of each kind are asked for).
    assert min(by_id[FLOOD_ID], by_id[FLOOD_EXTENDED_ID]) >= FLOOD_FRAMES, by_id


def test_replay_realtime_on_socketcan_puts_the_logs_frames_on_vcan0_in_order(
        lone_controller: LoneController, input_log: Path) -> None:
    """`replay LOG --realtime --interface socketcan --channel vcan0`: candump captures the
    log's frames, the same ones in the same order, and the controller accepts them all."""
    controller, capture = lone_controller.controller, lone_controller.capture
    played = _log_frames(input_log)
    mark, before = controller.wait_inputs_stale()
    captured_before = capture.mark()
    replay = lone_controller.rig.command("replay", "replay", str(input_log), "--realtime",
                                         "--interface", "socketcan", "--channel", CHANNEL)
    assert replay.wait_exit(STEP_TIMEOUT_S * 3) == 0, replay.tail()
    result = next(entry for entry in reversed(replay.events()) if "frames_sent" in entry)
    assert (result["frames_sent"], result["send_errors"]) == (len(played), 0), result
    seen = 0

    def last_played(frame: Frame) -> bool:
        nonlocal seen
        seen += frame.can_id in INPUT_IDS
        return seen == len(played)

    capture.first("the played frames", last_played, captured_before, ids=INPUT_IDS)
    on_bus = [f for f in capture.frames()[captured_before:] if f.can_id in INPUT_IDS]
    assert [f.key for f in on_bus] == [f.key for f in played]
    after = controller.wait_stats(
        "the played frames", lambda s: s["frames_received"] >= before["frames_received"]
        + len(played), after=mark)
    assert counter_changes(before, after) == _expected_accepted(input_log)


def test_sigkill_of_run_mid_motion_times_out_the_plant_drivers_and_closes_the_valves(
        lone_controller: LoneController) -> None:
    """A plant joins; while the controller drives the cylinder it is SIGKILLed: the plant's
    valve drivers time out after the last currents frame and every valve closes."""
    rig, controller, capture = (lone_controller.rig, lone_controller.controller,
                                lone_controller.capture)
    report_path = rig.log_dir / "plant_report.json"
    plant = rig.plant("plant", report_path, "--duration", "3600")
    plant.wait_for("scenario_started", timeout_s=STEP_TIMEOUT_S * 2)
    # From here on: the drive the plant's inputs make (the played logs' is long over).
    captured_before = capture.mark()

    driving = capture.first("CPS_Status in a driving state", lambda f: state_of(f) in DRIVING,
                            captured_before, ids=[STATUS_ID])
    capture.first("currents commanding motion", lambda f: any(currents_of(f)), driving,
                  ids=[CURRENTS_ID])
    controller.popen.send_signal(signal.SIGKILL)
    controller.popen.wait(STEP_TIMEOUT_S)
    killed_at_s = time.time()
    # The plant goes on sensing: a chamber frame from a second after the kill on means its
    # machine time has passed the drivers' 20 ms time-out and the valves' closing.
    capture.first("the plant a second after the kill", lambda f: f.time_s > killed_at_s + 1.0,
                  driving, ids=[CHAMBER_ID])
    assert plant.stop() == 0, plant.tail()
    report = json.loads(report_path.read_text())

    # Mid-motion: the last command the drivers got from the controller energised a valve.
    last_command = report["last_command_ma"]
    assert last_command is not None and any(last_command), (last_command, report["states"])
    last_at_s, timeout_at_s = report["last_currents_at_s"], report["driver_timeout_at_s"]
    assert timeout_at_s is not None and timeout_at_s - last_at_s >= 0.019, report["states"]
    assert report["driver_currents_ma"] == [0.0, 0.0, 0.0, 0.0]
    closed_at_s = report["valves_closed_at_s"]
    assert closed_at_s is not None and closed_at_s >= timeout_at_s, report["states"]
    # As on the bench: only frames the stalled plant's receive queue dropped.
    assert set(report["node_counters"]["rejected_by_reason"]) <= {"counter_jump"}, report[
        "node_counters"]
    assert "Traceback" not in plant.text()
