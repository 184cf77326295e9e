"""The fast replay path (native BLF reader, batch port, batch writer) equals the reference.

The reference is :class:`OfflineReplay` over python-can's reader with the live
:class:`InputPort`; every test runs both on the same BLF and compares every ``Inputs`` of every
cycle, every counter, the result, the invariant checker and the written frames.
"""

from __future__ import annotations

import math
import random
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from cps_controller.canio import e2e
from cps_controller.canio.batch import BatchReceiver, BatchSender
from cps_controller.canio.contract import Contract
from cps_controller.cli import main as cli
from cps_controller.config import CpsConfig, load_config
from cps_controller.replay.batched import FastOfflineReplay, fast_path_unavailable
from cps_controller.replay.blf_batch import (
    KIND_NAMES,
    FrameBatch,
    concat_batches,
    open_blf_batches,
)
from cps_controller.replay.build import build_parts
from cps_controller.replay.offline import OfflineReplay, ReplayParts, frame_kind
from cps_controller.replay.sources import open_log
from cps_controller.replay.writers import open_writer
from test_replay_offline import record_log, stand_in_parts

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "paper_simulation.toml"
GOLDEN_LOGS = sorted((ROOT / "tests" / "data" / "golden").glob("*/traffic.blf"))
FOREIGN = ROOT / ".." / "shared" / "foreign_logs"
FOREIGN_LOGS = sorted(p for p in FOREIGN.glob("*") if p.name != "README.md") \
    if FOREIGN.exists() else []


def cfg_() -> CpsConfig:
    return load_config(CONFIG)


# --- running both paths -----------------------------------------------------------------------


@dataclass
class Run:
    inputs: list[Any] = field(default_factory=list)
    frames: list[tuple[float, int, bool, bytes]] = field(default_factory=list)
    result: Any = None
    engine: Any = None
    counters: dict[str, int] = field(default_factory=dict)


class _Collect:
    """A batch writer that keeps (timestamp, id, extended, data) per frame."""

    def __init__(self, run: Run) -> None:
        self.run = run

    def write_batch(self, timestamps_s: Any, arbitration_ids: Any, lengths: Any, words: Any,
                    extended: Any) -> None:
        for t, i, n, w, x in zip(timestamps_s.tolist(), arbitration_ids.tolist(),
                                 lengths.tolist(), words.tolist(), extended.tolist(),
                                 strict=True):
            self.run.frames.append((t, i, x, int(w).to_bytes(8, "little")[:n]))


class _Recording:
    """Wraps a controller and keeps every Inputs it is stepped with (the port's output).

    The port itself is not patched: in the compiled build its methods cannot be replaced.
    """

    def __init__(self, controller: Any, inputs: list[Any]) -> None:
        self._controller = controller
        self._inputs = inputs

    def initial_state(self) -> Any:
        return self._controller.initial_state()

    def step(self, state: Any, inputs: Any) -> Any:
        self._inputs.append(inputs)
        return self._controller.step(state, inputs)


def _spy(parts: ReplayParts, run: Run) -> None:
    parts.controller = _Recording(parts.controller, run.inputs)


def run_both(log: Path, parts_of: Any, **options: Any) -> tuple[Run, Run]:
    reference, fast = Run(), Run()
    parts = parts_of()
    _spy(parts, reference)
    engine = OfflineReplay(parts, **options)
    source = open_log(log)
    try:
        engine.run(source, lambda m: reference.frames.append(
            (m.timestamp, m.arbitration_id, m.is_extended_id, bytes(m.data))))
    finally:
        source.close()
    reference.result, reference.engine = engine.result, engine
    reference.counters = parts.input_port.counters.as_dict()  # type: ignore[attr-defined]
    parts = parts_of()
    assert fast_path_unavailable(parts) is None
    _spy(parts, fast)
    fast_engine = FastOfflineReplay(parts, **options)
    batches = open_blf_batches(log)
    try:
        fast_engine.run_batches(batches, _Collect(fast))
    finally:
        batches.close()
    fast.result, fast.engine = fast_engine.result, fast_engine
    fast.counters = parts.input_port.counters.as_dict()  # type: ignore[attr-defined]
    return reference, fast


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b


def assert_same(reference: Run, fast: Run) -> None:
    assert len(fast.inputs) == len(reference.inputs)
    for index, (ref, got) in enumerate(zip(reference.inputs, fast.inputs, strict=True)):
        assert type(got) is type(ref)
        for name, x, y in zip(ref._fields, ref, got, strict=True):
            assert _same(x, y), f"cycle {index} ({ref.cycle}): {name} {x!r} != {y!r}"
    assert fast.counters == reference.counters
    r, f = reference.result, fast.result
    for name in ("frames_read", "frames_by_kind", "contract_frames", "rejections", "cycles",
                 "origin_s", "first_frame_s", "last_frame_s", "states_sequence",
                 "states_changes_dropped", "faults_seen", "warnings", "invariant_violations",
                 "invariant_examples"):
        assert getattr(f, name) == getattr(r, name), name
    assert (f.compare is None) == (r.compare is None)
    if r.compare is not None:
        assert f.compare.as_dict() == r.compare.as_dict()
    checker_r, checker_f = reference.engine.checker, fast.engine.checker
    assert checker_f.by_rule == checker_r.by_rule
    assert fast.frames == reference.frames


# --- logs ---------------------------------------------------------------------------------------


def faulty_log(path: Path, cfg: CpsConfig, cycles: int = 3000, seed: int = 6) -> None:
    """A recorded run with E2E faults, dropouts, a long gap, reordering and foreign frames."""
    clean = path.with_suffix(".clean.blf")
    record_log(clean, cfg, cycles=cycles)
    frames = list(can.LogReader(clean))
    contract = Contract.from_config(cfg)
    ids = {contract.message(g).frame_id: g for g in contract.groups}
    rng = random.Random(seed)
    out: list[can.Message] = []
    period = cfg.cycle.period_s
    for index, msg in enumerate(frames):
        group = ids.get(msg.arbitration_id)
        t = msg.timestamp
        if 0.9 < t < 0.96:
            continue  # a dropout of every frame: staleness, counter resynchronisation
        if t > 2.0:
            msg.timestamp = t + 3.0  # a gap longer than max_gap_s below
        if index % 97 == 0:
            out.append(can.Message(timestamp=msg.timestamp, is_error_frame=True))
            out.append(can.Message(timestamp=msg.timestamp, arbitration_id=0x7FF,
                                   is_extended_id=False, is_remote_frame=True, dlc=0))
            out.append(can.Message(timestamp=msg.timestamp, arbitration_id=0x123, is_fd=True,
                                   is_extended_id=False, data=bytes(12)))
            out.append(can.Message(timestamp=msg.timestamp, arbitration_id=0x18FF00F1,
                                   is_extended_id=True, data=bytes(8)))
            out.append(can.Message(timestamp=msg.timestamp, arbitration_id=0x7AA,
                                   is_extended_id=False, data=bytes(8)))
        roll = rng.random()
        if group is None or roll > 0.08:
            out.append(msg)
            continue
        data = bytearray(msg.data)
        if roll < 0.015:
            data[0] ^= 0x5A  # bad CRC
            msg.data = data
            out.append(msg)
        elif roll < 0.025:
            out.append(msg)
            twin = can.Message(timestamp=msg.timestamp + period / 3, is_extended_id=False,
                               arbitration_id=msg.arbitration_id, data=bytes(data))
            out.append(twin)  # repeated counter
        elif roll < 0.035:
            continue  # a lost frame (counter +2: accepted)
        elif roll < 0.040 and group == "chamber":
            # out of range: pressure A raw 0xFFFF (> 500 bar), re-protected
            word = int.from_bytes(data, "little") | (0xFFFF << 12)
            protected = e2e.protect(msg.arbitration_id, word.to_bytes(8, "little"),
                                    data[1] & 0xF)
            msg.data = bytearray(protected)
            out.append(msg)
        elif roll < 0.045:
            msg.dlc = 7
            msg.data = data[:7]  # wrong DLC
            out.append(msg)
        elif roll < 0.05 and out:
            msg.timestamp = out[-1].timestamp - 0.004  # stamped before the previous frame
            out.append(msg)
        elif roll < 0.055:
            # a jump: skip the next four frames of this group by shifting the counter
            data[1] = (data[1] & 0xF0) | ((data[1] + 5) & 0xF)
            msg.data = bytearray(e2e.protect(msg.arbitration_id, bytes(data), data[1] & 0xF))
            out.append(msg)
        else:
            out.append(msg)
    with can.BLFWriter(path) as writer:  # python-can's writer: independent of ours
        for msg in out:
            writer.on_message_received(msg)


def to_blf(source: Path, target: Path) -> int:
    """Rewrite any readable log as BLF with python-can (its reader and writer)."""
    frames = list(can.LogReader(source))
    with can.BLFWriter(target) as writer:
        for msg in frames:
            writer.on_message_received(msg)
    return len(frames)


# --- equality of the whole replay ----------------------------------------------------------


@pytest.mark.skipif(not GOLDEN_LOGS, reason="no golden logs")
@pytest.mark.parametrize("log", GOLDEN_LOGS, ids=lambda p: p.parent.name)
@pytest.mark.parametrize("compare", [True, False])
def test_the_fast_path_equals_the_reference_on_the_golden_logs(log: Path,
                                                               compare: bool) -> None:
    """On each golden log, every Inputs, counter, output frame and the comparison agree."""
    cfg = cfg_()
    reference, fast = run_both(log, lambda: build_parts(cfg), compare=compare)
    assert reference.inputs
    assert_same(reference, fast)


@pytest.mark.parametrize("compare", [True, False])
def test_the_fast_path_equals_the_reference_on_a_log_with_faults(tmp_path: Path,
                                                                 compare: bool) -> None:
    """With bad CRCs, repeats, jumps, wrong DLCs, ranges, dropouts, a skipped gap, reordered
    and foreign frames, the real core sees the same Inputs every cycle on both paths."""
    cfg = cfg_()
    log = tmp_path / "faulty.blf"
    faulty_log(log, cfg)
    reference, fast = run_both(log, lambda: build_parts(cfg), compare=compare, max_gap_s=1.0)
    result = reference.result
    assert any("gap of" in w for w in result.warnings)
    for reason in ("bad_crc", "repeated_counter", "counter_jump", "out_of_range", "wrong_dlc",
                   "unknown_id"):
        assert result.rejections[reason] > 0, reason
    assert set(result.frames_by_kind) == set(KIND_NAMES)
    assert_same(reference, fast)


def test_the_fast_path_equals_the_reference_with_the_stand_in_and_small_batches(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Batches of a few kB (state carried across many batch borders) change nothing."""
    cfg = cfg_()
    log = tmp_path / "faulty.blf"
    faulty_log(log, cfg, cycles=1500, seed=7)
    monkeypatch.setattr("cps_controller.replay.blf_batch.DEFAULT_BATCH_BYTES", 3000)
    reference, fast = run_both(log, lambda: stand_in_parts(cfg), compare=True, max_gap_s=1.0)
    assert_same(reference, fast)


@pytest.mark.skipif(not FOREIGN_LOGS, reason="../shared/foreign_logs not present")
@pytest.mark.parametrize("log", FOREIGN_LOGS, ids=lambda p: p.name)
def test_the_fast_path_equals_the_reference_on_each_foreign_log(tmp_path: Path,
                                                                log: Path) -> None:
    """Each foreign log (BLF as is, other formats rewritten as BLF by python-can) replays the
    same on both paths, foreign frames counted by kind."""
    cfg = cfg_()
    if log.suffix.lower() == ".blf":
        blf = log
    else:
        blf = tmp_path / "foreign.blf"
        if to_blf(log, blf) == 0:
            pytest.skip("no frames")
    reference, fast = run_both(blf, lambda: build_parts(cfg), compare=False)
    assert_same(reference, fast)
    assert sum(fast.result.frames_by_kind.values()) == len(list(can.LogReader(blf)))


# --- the reader -------------------------------------------------------------------------------


def _frames_equal(batch: FrameBatch, messages: list[can.Message]) -> None:
    assert batch.frames == len(messages)
    for i, msg in enumerate(messages):
        data = bytes(msg.data)
        assert batch.timestamp[i] == msg.timestamp, i
        assert batch.arbitration_id[i] == msg.arbitration_id, i
        assert KIND_NAMES[batch.kind[i]] == frame_kind(msg), i
        assert batch.dlc[i] == msg.dlc and batch.length[i] == len(data), i
        assert int(batch.word[i]) == int.from_bytes(data[:8], "little"), i


def _all_blf_logs() -> list[Path]:
    return GOLDEN_LOGS + [p for p in FOREIGN_LOGS if p.suffix.lower() == ".blf"]


@pytest.mark.parametrize("log", _all_blf_logs(), ids=lambda p: p.name + p.parent.name)
def test_the_reader_yields_python_cans_frames(log: Path) -> None:
    """Timestamps, IDs, kinds, DLCs and data of every frame equal can.BLFReader's."""
    _frames_equal(concat_batches(list(open_blf_batches(log))), list(can.BLFReader(log)))


def _obj(obj_type: int, body: bytes, ticks: int, version: int = 1, ts_flags: int = 2,
         pad: int = 0) -> bytes:
    header = (struct.pack("<LHHQ", ts_flags, 0, 0, ticks) if version == 1
              else struct.pack("<LBxHQ8x", ts_flags, 0, 0, ticks))
    size = 16 + len(header) + len(body)
    return (struct.pack("<4sHHLL", b"LOBJ", 16 + len(header), version, size, obj_type)
            + header + body + b"\x00" * pad)


def _container(data: bytes, compressed: bool) -> bytes:
    payload = zlib.compress(data) if compressed else data
    size = 32 + len(payload)
    return (struct.pack("<4sHHLL", b"LOBJ", 16, 1, size, 10)
            + struct.pack("<H6xL4x", 2 if compressed else 0, len(data)) + payload
            + b"\x00" * (size % 4))


def test_the_reader_follows_python_can_on_hand_made_objects(tmp_path: Path) -> None:
    """Header v1 and v2, 10 us and ns ticks, padding, objects split across compressed and
    uncompressed containers, skipped object types, FD and error objects: as can.BLFReader."""
    rng = random.Random(3)
    objects = []
    for k in range(400):
        ticks = 1000 * k + rng.randrange(1000)
        data = bytes(rng.randrange(256) for _ in range(8))
        dlc = rng.choice([8, 8, 8, 3, 0, 12])
        can_id = rng.choice([0x100, 0x210, 0x7FF, 0x80000000 | 0x18FF00F1])
        flags = 0x80 if k % 53 == 0 else 0
        version = 2 if k % 7 == 0 else 1
        ts_flags = 1 if k % 5 == 0 else 2
        body = struct.pack("<HBBL8s", 1, flags, dlc, can_id, data)
        objects.append(_obj(1 if k % 2 else 86, body, ticks, version, ts_flags,
                            pad=2 if k % 11 == 0 else 0))
        if k % 31 == 0:
            objects.append(_obj(73, struct.pack("<HHLBBBxLLH2x8s", 1, 0, 0, 0, 0, 8, 0,
                                                0x123, 0, data), ticks))
            fd = struct.pack("<HBBLLBBB5x64s", 1, 0, 9, 0x321, 0, 0, 1 if k % 2 else 0, 12,
                             bytes(range(64)))
            objects.append(_obj(100, fd, ticks))
            objects.append(_obj(65, b"\x00" * 24, ticks))  # some other object type
    stream = b"".join(objects)
    containers = []
    position = 0
    for index, size in enumerate(rng.randrange(100, 3000) for _ in range(1000)):
        if position >= len(stream):
            break
        containers.append(_container(stream[position:position + size], index % 3 != 0))
        position += size
    body = b"".join(containers)
    start = (2024, 5, 0, 12, 10, 30, 15, 250, 2024, 5, 0, 12, 10, 40, 0, 0)
    header = struct.pack("<4sLBBBBBBBBQQLL8H8H", b"LOGG", 144, 5, 0, 0, 0, 2, 6, 8, 1,
                         144 + len(body), 0, len(objects), 0, *start)
    path = tmp_path / "hand.blf"
    path.write_bytes(header + b"\x00" * (144 - len(header)) + body)
    source = open_blf_batches(path)
    batch = concat_batches(list(source))
    _frames_equal(batch, list(can.BLFReader(path)))
    assert not source.truncated
    assert any("type 65" in w for w in source.warnings)


def test_a_cut_blf_keeps_the_frames_before_the_cut_and_says_truncated(tmp_path: Path) -> None:
    """A BLF cut in the middle of a container yields the frames python-can yields and is
    reported as truncated."""
    log = tmp_path / "run.blf"
    record_log(log, cfg_(), cycles=3000)
    raw = log.read_bytes()
    cut = tmp_path / "cut.blf"
    cut.write_bytes(raw[:len(raw) * 2 // 3])
    source = open_blf_batches(cut)
    batch = concat_batches(list(source))
    _frames_equal(batch, list(can.BLFReader(cut)))
    assert source.truncated


# --- codecs and writer --------------------------------------------------------------------------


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
                from cps_controller.canio.batch import REASONS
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


def test_the_blf_writer_writes_python_cans_bytes(tmp_path: Path) -> None:
    """Batches and single frames of every kind: the same file as can.BLFWriter."""
    rng = random.Random(2)
    frames = []
    for k in range(9000):
        frames.append(can.Message(timestamp=1.7e9 + k * 0.0015, arbitration_id=0x110,
                                  dlc=8, data=bytes(rng.randrange(256) for _ in range(8))))
    extra = [can.Message(timestamp=1.7e9 + 20, is_error_frame=True, channel=2),
             can.Message(timestamp=1.7e9 + 20, arbitration_id=0x123, is_fd=True,
                         data=bytes(12), bitrate_switch=True),
             can.Message(timestamp=1.7e9 + 20, arbitration_id=0x1ABCDEF, is_extended_id=True,
                         is_rx=False, data=b"\x01\x02")]
    expected = tmp_path / "expected.blf"
    with can.BLFWriter(expected) as writer:
        for msg in frames + extra:
            writer.on_message_received(msg)
    ours = tmp_path / "ours.blf"
    with open_writer(ours) as mine:
        mine.write_batch(np.array([m.timestamp for m in frames]),
                         np.array([m.arbitration_id for m in frames], np.int64),
                         np.full(len(frames), 8, np.int64),
                         np.array([int.from_bytes(m.data, "little") for m in frames], np.uint64),
                         np.array([m.is_extended_id for m in frames], np.bool_))
        for msg in extra:
            mine.write(msg)
    assert ours.read_bytes() == expected.read_bytes()


# --- the command ----------------------------------------------------------------------------


def test_the_command_uses_the_fast_path_for_blf_and_says_so(tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]
                                                            ) -> None:
    """BLF in: the summary names the blf_fast reader; the output file equals the reference
    path's; other formats still use python-can."""
    cfg = cfg_()
    log = tmp_path / "run.blf"
    record_log(log, cfg, cycles=600)
    out = tmp_path / "out.blf"
    summary_path = tmp_path / "s.json"
    status = cli.main(["replay", str(log), "--config", str(CONFIG), "--output", str(out),
                       "--summary", str(summary_path)])
    assert status == 0
    import json
    summary = json.loads(summary_path.read_text())
    assert summary["reader"] == "blf_fast"
    assert "blf_fast reader" in capsys.readouterr().out
    reference_out = tmp_path / "reference.blf"
    parts = build_parts(cfg)
    with open_writer(reference_out) as writer:
        OfflineReplay(parts).run(open_log(log), writer.write)
    assert out.read_bytes() == reference_out.read_bytes()
    asc = tmp_path / "run.asc"
    record_log(asc, cfg, cycles=100)
    status = cli.main(["replay", str(asc), "--config", str(CONFIG), "--summary",
                       str(summary_path)])
    assert status == 0
    assert json.loads(summary_path.read_text())["reader"] == "python-can"
