"""Live playback on a virtual bus with an injected clock: absolute deadlines, no drift."""

from __future__ import annotations

from collections.abc import Iterator

import can
import pytest

from cps_controller.errors import ConfigError
from cps_controller.replay.playback import Player, parse_filter


class SimClock:
    """A simulated monotonic clock; each sleep overshoots by a fixed lateness."""

    def __init__(self, overshoot_s: float = 0.0) -> None:
        self.now_s = 100.0
        self.overshoot_s = overshoot_s
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        return self.now_s

    def sleep(self, duration_s: float) -> None:
        self.sleeps.append(duration_s)
        self.now_s += duration_s + self.overshoot_s


class RecordingBus(can.BusABC):  # type: ignore[misc]
    """A bus stand-in that records what was sent and when (on the simulated clock)."""

    def __init__(self, clock: SimClock) -> None:
        self.clock = clock
        self.sent: list[tuple[float, int]] = []
        super().__init__(channel="test")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append((self.clock(), msg.arbitration_id))

    def _recv_internal(self, timeout: float | None) -> tuple[None, bool]:
        return None, False


def frames(n: int = 1000, period_s: float = 0.0015) -> list[can.Message]:
    return [can.Message(timestamp=50.0 + k * period_s, arbitration_id=0x100 + k % 3,
                        is_extended_id=False, data=bytes(8)) for k in range(n)]


def test_frames_go_out_at_their_recorded_times_without_drift() -> None:
    """With 0.3 ms oversleep per frame, the last frame is still sent 0.3 ms after its deadline."""
    clock = SimClock(overshoot_s=0.0003)
    bus = RecordingBus(clock)
    log = frames()
    Player(bus, clock=clock, sleep=clock.sleep).play(lambda: log)
    start = 100.0
    last_time, _ = bus.sent[-1]
    expected = start + (log[-1].timestamp - log[0].timestamp)
    assert last_time - expected == pytest.approx(0.0003, abs=1e-9)
    bus.shutdown()


def test_the_speed_factor_scales_the_deadlines() -> None:
    """At speed 2, a 1.5 s log plays in 0.75 s of (simulated) time."""
    clock = SimClock()
    bus = RecordingBus(clock)
    log = frames()
    Player(bus, speed=2.0, clock=clock, sleep=clock.sleep).play(lambda: log)
    assert bus.sent[-1][0] - bus.sent[0][0] == pytest.approx(
        (log[-1].timestamp - log[0].timestamp) / 2.0)
    bus.shutdown()


def test_the_filter_keeps_only_the_listed_ids() -> None:
    """--filter 0x100 sends only that ID and counts the others as filtered."""
    clock = SimClock()
    bus = RecordingBus(clock)
    stats = Player(bus, id_filter=parse_filter("0x100"), clock=clock,
                   sleep=clock.sleep).play(lambda: frames(30))
    assert {i for _, i in bus.sent} == {0x100}
    assert stats.frames_sent == 10 and stats.frames_filtered == 20
    bus.shutdown()


def test_loop_replays_the_log_again_on_the_same_time_grid() -> None:
    """Three passes send three times the frames, each pass after the previous one."""
    clock = SimClock()
    bus = RecordingBus(clock)
    log = frames(100)
    stats = Player(bus, clock=clock, sleep=clock.sleep).play(lambda: log, loop=3)
    assert stats.passes == 3 and stats.frames_sent == 300
    times = [t for t, _ in bus.sent]
    assert times == sorted(times)
    span = log[-1].timestamp - log[0].timestamp
    assert times[100] > times[0] + span


def test_playback_onto_a_virtual_bus_reaches_a_receiver() -> None:
    """Frames played onto a python-can virtual channel arrive at another client in order."""
    clock = SimClock()
    channel = "replay_playback_test"
    sender = can.Bus(interface="virtual", channel=channel)
    receiver = can.Bus(interface="virtual", channel=channel)
    try:
        log = frames(20)
        Player(sender, clock=clock, sleep=clock.sleep).play(lambda: log)
        got: Iterator[can.Message | None] = (receiver.recv(0) for _ in range(20))
        ids = [m.arbitration_id for m in got if m is not None]
        assert ids == [m.arbitration_id for m in log]
    finally:
        sender.shutdown()
        receiver.shutdown()


def test_a_bad_filter_id_is_a_config_error() -> None:
    """--filter with a non-number names the bad entry."""
    with pytest.raises(ConfigError, match="xyz"):
        parse_filter("0x100,xyz")
