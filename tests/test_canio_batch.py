"""The batch codecs (canio/batch.py) agree with the contract's per-frame ones, and the batch
feed leaves the input port as feeding the frames one by one does."""

from __future__ import annotations

import math
import random
from pathlib import Path
from typing import Any

import can
import numpy as np

from cps_controller.canio import e2e
from cps_controller.canio.batch import (
    REASONS,
    BatchFeed,
    BatchReceiver,
    BatchSender,
    batch_unsupported,
)
from cps_controller.canio.contract import Contract
from cps_controller.canio.port import InputPort
from cps_controller.config import CpsConfig, load_config

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "paper_simulation.toml"


def cfg_() -> CpsConfig:
    return load_config(CONFIG)


def test_batch_receivers_agree_with_the_contracts_receivers_on_random_payloads() -> None:
    """Random payloads, mostly well protected, get the same verdicts and values."""
    contract = Contract.from_config(cfg_())
    rng = random.Random(11)
    for group in contract.groups:
        reference = contract.receiver(group)
        batch = BatchReceiver(contract, group)
        frame_id = contract.message(group).frame_id
        t, words, messages = [], [], []
        counter = 0
        for k in range(3000):
            payload = bytes(rng.randrange(256) for _ in range(8))
            counter = (counter + rng.choice([1, 1, 1, 0, 2, 5])) & 0xF
            if rng.random() < 0.9:
                payload = e2e.protect(frame_id, payload, counter)
            time_s = k * 0.0015 + (0.5 if k == 1500 else 0.0)
            t.append(time_s)
            words.append(int.from_bytes(payload, "little"))
            messages.append(can.Message(arbitration_id=frame_id, data=payload))
        verdicts = batch.check(np.array(t), np.full(3000, 8), np.full(3000, 8),
                               np.array(words, np.uint64))
        for i, msg in enumerate(messages):
            expected = reference.accept(msg, t[i], named=False)
            if isinstance(expected, tuple) and not hasattr(expected, "reason"):
                assert verdicts.codes[i] == 0, (group, i)
                assert tuple(verdicts.values[i].tolist()) == expected
            else:
                assert verdicts.codes[i] != 0, (group, i)
                assert REASONS[verdicts.codes[i] - 1] == expected.reason  # type: ignore[union-attr]


def test_batch_senders_encode_what_the_contracts_senders_encode() -> None:
    """NaN, out-of-range, negative, half-way and ordinary values give the same payloads."""
    contract = Contract.from_config(cfg_())
    rng = random.Random(5)
    for group in ("currents", "status", "chamber", "joystick", "position"):
        reference = contract.sender(group)
        batch = BatchSender(contract, group)
        rows = []
        for _ in range(500):
            row = []
            for _role in reference.roles:
                row.append(rng.choice([math.nan, -1e9, 1e9, 0.5, 2.5, -0.0, rng.uniform(-50, 3500),
                                       rng.uniform(-1, 1), float(rng.randrange(100))]))
            rows.append(row)
        words = batch.encode([np.array(col, np.float64) for col in zip(*rows, strict=True)])
        for row, word in zip(rows, words.tolist(), strict=True):
            assert bytes(reference.frame_of(0.0, *row).data) == int(word).to_bytes(8, "little")


class _Frames:
    """Frames as the arrays a BatchFeed reads (the batch BLF reader's FrameBatch fields)."""

    def __init__(self, messages: list[can.Message]) -> None:
        self.timestamp = np.array([m.timestamp for m in messages], np.float64)
        self.arbitration_id = np.array([m.arbitration_id for m in messages], np.int64)
        self.dlc = np.array([m.dlc for m in messages], np.int64)
        self.length = np.array([len(m.data) for m in messages], np.int64)
        self.word = np.array([int.from_bytes(bytes(m.data[:8]), "little") for m in messages],
                             np.uint64)


def _random_input_frames(contract: Contract, rng: random.Random, n: int) -> list[can.Message]:
    """Input-group frames, mostly good, some with a bad CRC, a repeated or jumping counter,
    a wrong DLC, an out-of-range value, plus an output frame the port must not take."""
    groups = ["chamber", "position", "joystick", "supply"]
    senders = {g: contract.sender(g) for g in groups}
    frames: list[can.Message] = []
    t = 0.0
    for _ in range(n):
        t += rng.choice([0.0, 0.0005, 0.0015, 0.003, 0.05])
        group = rng.choice(groups)
        roles = senders[group].roles
        values = [rng.uniform(-10.0, 600.0) if rng.random() < 0.05 else rng.uniform(0.0, 90.0)
                  for _ in roles]
        msg = senders[group].frame_of(t, *values)
        roll = rng.random()
        if roll < 0.05:
            msg.data[0] ^= 0x21  # bad CRC
        elif roll < 0.08:
            senders[group] = contract.sender(group)  # counter restarts: repeats or jumps
        elif roll < 0.1:
            msg.dlc = 7
            msg.data = msg.data[:7]
        frames.append(msg)
        if rng.random() < 0.02:
            frames.append(contract.sender("currents").frame_of(t, 1.0, 2.0, 3.0, 4.0))
    return frames


def test_the_batch_feed_leaves_the_port_as_feeding_frame_by_frame_does() -> None:
    """Every cycle's Inputs and every counter agree, over batches split anywhere, with the
    frames fed before cycles at random positions (several per cycle, none for some); frames
    of other IDs are left to the caller (the replay never feeds its own outputs back)."""
    contract = Contract.from_config(cfg_())
    currents_id = contract.message("currents").frame_id
    rng = random.Random(4)
    frames = _random_input_frames(contract, rng, 4000)
    reference, loaded = InputPort(contract), InputPort(contract)
    feed = BatchFeed(contract, loaded)
    expected: list[Any] = []
    got: list[Any] = []
    cycle = 0
    start = 0
    while start < len(frames):
        batch = frames[start:start + rng.randrange(1, 400)]
        start += len(batch)
        # positions: frame i goes before cycle fed[i] of this batch (non-decreasing)
        fed = np.cumsum([rng.choice([0, 0, 1, 2]) for _ in batch]).astype(np.int64)
        n_cycles = int(fed[-1]) + rng.randrange(0, 3)
        arrays = _Frames(batch)
        standard = np.ones(len(batch), np.bool_)
        updates = feed.updates(arrays, standard, fed, n_cycles)
        assert len(updates) == n_cycles + 1
        for j in range(n_cycles + 1):
            for msg, position in zip(batch, fed.tolist(), strict=True):
                if position == j and msg.arbitration_id != currents_id:
                    reference.feed(msg, msg.timestamp)
            loaded.load(updates[j])
            if j < n_cycles:
                t = float(batch[-1].timestamp) + 0.001 * j
                expected.append(reference.snapshot(cycle, t))
                got.append(loaded.snapshot(cycle, t))
                cycle += 1
    assert cycle > 1000
    for a, b in zip(expected, got, strict=True):
        assert all(x == y or (x != x and y != y) for x, y in zip(a, b, strict=True)), (a, b)
    assert loaded.counters.as_dict() == reference.counters.as_dict()
    assert reference.counters.rejected > 100


def test_the_default_contract_fits_the_batch_codecs() -> None:
    """Every group of the shipped DBC encodes and decodes the same in batches."""
    assert batch_unsupported(Contract.from_config(cfg_())) is None
