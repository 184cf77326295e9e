"""Reused output frames (issue 18 item 2): the live service on a python-can bus writes every
cycle's currents and status into one message per group; everything else gets new frames.

Safe where it is used: python-can's virtual bus deep-copies a frame in ``send`` (socketcan and
python-can-remote serialise it), so what another bus received never changes at later cycles.
Never the default: an ``OutputPort`` as lockstep and the replay build it, and the service on a
bus that is not python-can's (a recorder that keeps what it is sent), give a new frame per
call, and a frame kept from one call never changes at the next. The reused frames carry
exactly the payloads new frames would (same counters, CRCs and clamping).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import pytest

from cps_controller.canio import e2e
from cps_controller.canio.contract import Contract
from cps_controller.canio.endpoints import _payload_packer
from cps_controller.canio.output_port import OutputPort
from cps_controller.config import load_config
from cps_controller.core.types import ControlState, Outputs
from cps_controller.runtime.build import build_service
from cps_controller.runtime.clock import SimulatedClock

CONFIG = Path(__file__).resolve().parents[1] / "config" / "paper_simulation.toml"
J1939_EXAMPLE = CONFIG.parent / "examples" / "j1939_excavator.toml"
CYCLES = 40  # 60 ms: 40 currents frames (counter wraps twice), 6 status frames


def _seen(msg: can.Message) -> tuple[int, bytes, int]:
    return msg.arbitration_id, bytes(msg.data), msg.dlc


def _assert_consecutive_counters(frames: list[tuple[int, bytes, int]]) -> None:
    # Each frame's alive counter one past the previous one's, each CRC valid: every frame
    # is the one sent that cycle, not a later cycle's payload written over it.
    counters = [e2e.alive_counter(data) for _, data, _ in frames]
    assert counters == [(counters[0] + i) % 16 for i in range(len(frames))]


def _by_id(frames: list[tuple[int, bytes, int]], frame_id: int) -> list[tuple[int, bytes, int]]:
    return [f for f in frames if f[0] == frame_id]


def test_the_live_service_frames_another_virtual_bus_received_stay_as_sent(
        virtual_bus_factory: Callable[..., can.BusABC]) -> None:
    """On a virtual bus the service reuses its frames; every frame the listener got is its
    own object with its own counter, unchanged after the later cycles overwrote the message."""
    cfg = load_config(CONFIG)
    listener = virtual_bus_factory()
    service = build_service(cfg, clock=SimulatedClock(), bus=virtual_bus_factory(), environ={})
    try:
        port = service.output_port
        assert isinstance(port, OutputPort)
        assert port.reusing_frames
        service.run(max_cycles=CYCLES)
        assert service.counters.cycle_errors == 0
        received: list[can.Message] = []
        while (msg := listener.recv(0.0)) is not None:
            received.append(msg)
    finally:
        service.shutdown()
    seen = [_seen(m) for m in received]  # as they are now, after every later cycle
    currents_id = port.contract.message("currents").frame_id
    status_id = port.contract.message("status").frame_id
    currents = _by_id(seen, currents_id)
    statuses = _by_id(seen, status_id)
    assert len(currents) == CYCLES
    assert len(statuses) >= CYCLES // 7
    assert len({id(m) for m in received}) == len(received)
    _assert_consecutive_counters(currents)
    _assert_consecutive_counters(statuses)
    for group, frames in (("currents", currents), ("status", statuses)):
        id_state = port.contract.message(group).id_state
        for _, data, _ in frames:
            word = int.from_bytes(data, "little")
            assert word & 0xFF == e2e.e2e_crc_of_word(id_state, word)


class KeepingBus:
    """Not a python-can bus: keeps every frame it is sent, as a test's recorder does."""

    def __init__(self) -> None:
        self.sent: list[can.Message] = []

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append(msg)

    def shutdown(self) -> None:
        return None


def test_on_a_bus_that_keeps_frames_the_service_sends_a_new_frame_each_time() -> None:
    """Only python-can's buses get reused frames: a recorder's kept frames are distinct
    objects, each with the counter it was sent with."""
    cfg = load_config(CONFIG)
    bus = KeepingBus()
    service = build_service(cfg, clock=SimulatedClock(), bus=bus, environ={})
    try:
        port = service.output_port
        assert isinstance(port, OutputPort)
        assert not port.reusing_frames
        service.run(max_cycles=CYCLES)
    finally:
        service.shutdown()
    assert len({id(m) for m in bus.sent}) == len(bus.sent)
    currents_id = port.contract.message("currents").frame_id
    currents = _by_id([_seen(m) for m in bus.sent], currents_id)
    assert len(currents) == CYCLES + 1  # and the final zero currents
    _assert_consecutive_counters(currents)


def _outputs(k: int) -> Outputs:
    # Currents inside, below and above the range and NaN; a load force and metering that
    # move; the state cycling through every value.
    values = (0.0, 412.7, -5.0, 3100.0, math.nan, 1500.5, 2999.4)
    states = list(ControlState)
    return Outputs(
        state=states[k % len(states)],
        current_pa_ma=values[k % 7], current_at_ma=values[(k + 1) % 7],
        current_pb_ma=values[(k + 3) % 7], current_bt_ma=values[(k + 5) % 7],
        load_force_n=-3000.0 + 125.5 * k, metering=(k % 11) / 10.0, fault_flags=k * 37,
    )


@pytest.mark.parametrize("config", [CONFIG, J1939_EXAMPLE], ids=["ours", "j1939"])
def test_reused_frames_carry_exactly_the_payloads_of_new_frames(config: Path) -> None:
    """The same outputs through a reusing and a default port: the same bytes, timestamps
    and counters frame by frame (rehearsals in between, which advance no counter). Our E2E
    (counter and CRC written into the bytes), and the J1939 example's checksummed currents
    and unprotected status (a subset of the status roles: the by-name path)."""
    contract = Contract.from_config(load_config(config))
    fresh, reused = OutputPort(contract), OutputPort(contract)
    reused.reuse_frames()
    for k in range(40):
        out, t = _outputs(k), 0.0015 * k
        if k % 5 == 0:
            assert fresh.rehearse(out, k, t) == reused.rehearse(out, k, t)
        a, b = fresh.currents_frame(out, t), reused.currents_frame(out, t)
        assert _seen(a) == _seen(b) and a.timestamp == b.timestamp
        sa, sb = fresh.status_frame(out, k, t), reused.status_frame(out, k, t)
        assert sa is not None and sb is not None
        assert _seen(sa) == _seen(sb) and sa.timestamp == sb.timestamp
        assert isinstance(b.data, bytearray) and b.dlc == len(b.data)


def test_a_reusing_port_writes_one_message_per_group_and_a_default_port_never_does(
        contract: Contract) -> None:
    """A frame kept from a default port never changes; a reusing port's frames are one
    message per group, overwritten at the next call; ``reuse_frames(False)`` ends it."""
    port = OutputPort(contract)
    first = port.currents_frame(_outputs(1), 0.001)
    kept = (_seen(first), first.timestamp)
    second = port.currents_frame(_outputs(2), 0.002)
    assert second is not first
    assert (_seen(first), first.timestamp) == kept
    port.reuse_frames()
    a = port.currents_frame(_outputs(3), 0.003)
    payload = bytes(a.data)
    b = port.currents_frame(_outputs(4), 0.004)
    assert b is a and bytes(b.data) != payload and b.timestamp == 0.004
    sa, sb = port.status_frame(_outputs(3), 0, 0.003), port.status_frame(_outputs(4), 1, 0.004)
    assert sa is sb and sa is not a
    port.reuse_frames(False)
    c = port.currents_frame(_outputs(5), 0.005)
    assert c is not a and (_seen(first), first.timestamp) == kept


def test_a_reused_frame_takes_non_numeric_values_as_a_new_frame_does(
        contract: Contract) -> None:
    """The encoder's slow path (values float() refuses become the default) is the same."""
    fresh, reused = contract.sender("currents"), contract.sender("currents")
    bad: tuple[Any, ...] = ("x", None, 1200.0, complex(1, 1))
    for _ in range(3):
        assert _seen(fresh.frame_of(0.0, *bad)) == _seen(reused.reused_frame_of(0.0, *bad))


@pytest.mark.parametrize("length", range(1, 9))
def test_the_payload_packer_writes_what_to_bytes_gives(length: int) -> None:
    """Every classic DLC: struct's packers for 1, 2, 4 and 8 bytes, slices for the others."""
    pack_into = _payload_packer(length)
    buffer = bytearray(length)
    full = (1 << (8 * length)) - 1
    for word in (0, 1, 0xA5, full, 0x0123456789ABCDEF & full):
        pack_into(buffer, 0, word)
        assert bytes(buffer) == word.to_bytes(length, "little")
        assert len(buffer) == length


def test_the_bytewise_e2e_crc_is_the_word_crc() -> None:
    """``e2e_crc_of_payload`` over a buffer equals ``e2e_crc_of_word`` and ``e2e_crc`` for
    payloads of every byte value, over standard and extended IDs."""
    for arbitration_id, extended in ((0x100, False), (0x7FF, False), (0x18FF1234, True)):
        id_state = e2e.id_crc_state(arbitration_id, extended)
        for k in range(512):
            payload = bytearray((k * 31 + 7 * i * i + (k >> 3) * i) & 0xFF for i in range(8))
            word = int.from_bytes(payload, "little")
            crc = e2e.e2e_crc_of_payload(id_state, payload)
            assert crc == e2e.e2e_crc_of_word(id_state, word)
            if not extended:
                assert crc == e2e.e2e_crc(arbitration_id, payload)


EXAMPLES = sorted((CONFIG.parent / "examples").glob("*.toml"))


@pytest.mark.parametrize("config", [CONFIG, *EXAMPLES], ids=lambda p: Path(p).stem)
def test_encoders_without_the_masks_they_leave_out_encode_the_same(
        config: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The generated encoders drop a signal's mask where every raw value they can reach fits
    it; with every mask written in (as before) the payloads are the same for values inside,
    at and beyond each range, NaN and infinities, in every group of every example contract."""
    from cps_controller.canio import codegen

    contract = Contract.from_config(load_config(config))
    lean = {g: contract.senders(g) for g in contract.groups}
    monkeypatch.setattr(codegen, "_mask_needed", lambda sig: True)
    masked = {g: contract.senders(g) for g in contract.groups}
    elided = 0
    for group, senders in lean.items():
        for a, b in zip(senders, masked[group], strict=True):
            elided += a._positional.source.count("&") < b._positional.source.count("&")
            signals = [contract.binding(role).signal for role in a.roles]
            for k in range(64):
                values = []
                for i, sig in enumerate(signals):
                    span = sig.high - sig.low
                    choices = (sig.low, sig.high, sig.low - 1.0, sig.high + 1.0, math.nan,
                               math.inf, -math.inf, 0.0,
                               sig.low + span * ((k * 7 + i * 3) % 17) / 16.0)
                    values.append(choices[(k + i) % len(choices)])
                assert a._encode_positional(*values) == b._encode_positional(*values), values
    assert elided > 0  # the currents' masks at least are left out
