"""Faults on the simulated bus: frames dropped, corrupted (E2E) or not sent at all.

:class:`BusFaults` sits between the nodes of the lockstep simulation. Every frame either side
sends passes :meth:`BusFaults.on_wire` (returns the frame, a corrupted copy, or None when it is
lost); the controller's sends ask :meth:`BusFaults.send_fails` first (a failing ``bus.send``).
Corruption re-protects what the fault does not target, so each fault trips one check only:

- ``bad_crc``: byte 0 inverted (the CRC check fails);
- ``repeat``: the alive counter of the group's previous frame, CRC recomputed (repeated counter);
- ``skip=N``: from START on, the sender's counter runs N ahead, CRC recomputed (one jump of
  N + 1; later frames step by one again).

Real-time safe: never raises; a corrupted frame is one small copy.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import can

from cps_controller.canio import e2e
from cps_controller.canio.codec import MessageCodec
from cps_controller.canio.contract import Contract
from cps_controller.canio.frame import Frame
from cps_controller.sim.injection.spec import DROP, E2E, SEND_ERROR, FaultSpec

_EPS_S = 1e-9


@dataclass(slots=True)
class BusFaultCounters:
    """What the bus faults did: frames dropped, corrupted and sends failed, by group."""

    dropped: dict[str, int] = field(default_factory=dict)
    corrupted: dict[str, int] = field(default_factory=dict)
    send_failed: dict[str, int] = field(default_factory=dict)


def _bump(counts: dict[str, int], key: str) -> None:
    counts[key] = counts.get(key, 0) + 1


class BusFaults:
    """The bus-side faults of one run over the contract's message IDs."""

    def __init__(self, contract: Contract, specs: Sequence[FaultSpec]) -> None:
        self._matcher = contract.matcher
        # Every mapped message by frame key (a split chamber/supply group has several).
        self._by_key: dict[int, tuple[str, MessageCodec]] = contract.messages_by_key()
        # Faults wait in ``_pending`` (by start) until :meth:`advance` makes them live, and
        # leave when over: the per-frame work is proportional to the faults acting now.
        self._pending = sorted((s for s in specs if s.family in (DROP, E2E, SEND_ERROR)),
                               key=lambda s: s.start_s, reverse=True)
        self._drops: list[FaultSpec] = []
        self._e2e: list[FaultSpec] = []
        self._send_errors: list[FaultSpec] = []
        self._fired: set[int] = set()  # one-shot faults already used (by id)
        self._last_counter: dict[str, int] = {}
        self.counters = BusFaultCounters()
        self.enabled = bool(self._pending)
        self.advance(0.0)

    def advance(self, time_s: float) -> None:
        """Start the faults due by ``time_s`` (s) and retire those over; once per cycle."""
        pending = self._pending
        while pending and pending[-1].start_s <= time_s + _EPS_S:
            spec = pending.pop()
            {DROP: self._drops, E2E: self._e2e, SEND_ERROR: self._send_errors}[
                spec.family].append(spec)
        for live in (self._drops, self._e2e, self._send_errors):
            if live:
                live[:] = [s for s in live if (id(s) not in self._fired if s.one_shot
                                               else s.end_s > time_s - _EPS_S)]

    def group_of(self, msg: can.Message) -> str | None:
        """The contract group of a frame (29-bit and J1939 too), None for anything else."""
        entry = self._entry(msg)
        return None if entry is None else entry[0]

    def _entry(self, msg: can.Message) -> tuple[str, MessageCodec] | None:
        key = self._matcher.key_of(msg.arbitration_id, msg.is_extended_id)
        return None if key is None else self._by_key.get(key)

    def send_fails(self, group: str, time_s: float) -> bool:
        """True if the controller's send of a ``group`` frame at ``time_s`` fails."""
        for spec in self._send_errors:
            if spec.target == group and spec.active(time_s):
                _bump(self.counters.send_failed, group)
                return True
        return False

    def on_wire(self, msg: can.Message, time_s: float) -> can.Message | None:
        """The frame as the receivers see it at ``time_s``: unchanged, corrupted or lost."""
        if not self.enabled:
            return msg
        entry = self._entry(msg)
        if entry is None:
            return msg
        group, codec = entry
        for spec in self._drops:
            if spec.target == group and spec.active(time_s):
                _bump(self.counters.dropped, group)
                return None
        word = int.from_bytes(msg.data, "little")
        original = word
        counter = (word >> codec.counter_shift) & codec.counter_mask
        for spec in self._e2e:
            if spec.target != group:
                continue
            if spec.one_shot:
                if id(spec) in self._fired or time_s < spec.start_s - _EPS_S:
                    continue
                self._fired.add(id(spec))
            elif not spec.active(time_s):
                continue
            if spec.mode == "skip":
                counter = (counter + int(spec.value)) & codec.counter_mask
                word = self._protect(codec, word, counter)
            elif spec.mode == "repeat":
                counter = self._last_counter.get(codec.name, counter)
                word = self._protect(codec, word, counter)
            elif spec.mode == "bad_crc":
                word ^= 0xFF
        self._last_counter[codec.name] = counter
        if word == original:
            return msg
        _bump(self.counters.corrupted, group)
        return Frame(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                     is_extended_id=msg.is_extended_id, dlc=msg.dlc,
                     data=word.to_bytes(len(msg.data), "little"), check=False)

    def _protect(self, codec: MessageCodec, word: int, counter: int) -> int:
        if codec.e2e_kind == "j1939":
            cleared = ~(codec.counter_mask << codec.counter_shift) & ~(0xF << codec.checksum_shift)
            return codec.protect(word & cleared, counter)
        word = (word & ~(e2e.COUNTER_MASK << e2e.COUNTER_SHIFT) & ~0xFF) | (
            counter << e2e.COUNTER_SHIFT)
        return word | e2e.e2e_crc_of_word(codec.id_state, word)
