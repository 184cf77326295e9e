"""The native BLF reader and writer produce what python-can's BLFReader and BLFWriter do.

Frame for frame against ``can.BLFReader`` (golden, foreign and hand-made logs: object header
versions, tick units, padding, objects split across containers, FD and error objects, a cut
file), byte for byte against ``can.BLFWriter``.
"""

from __future__ import annotations

import random
import struct
import zlib
from pathlib import Path

import can
import numpy as np
import pytest

from cps_controller.config import CpsConfig
from cps_controller.replay.blf_batch import open_blf_batches
from cps_controller.replay.blf_objects import KIND_NAMES, FrameBatch, concat_batches
from cps_controller.replay.frame_source import frame_kind
from cps_controller.replay.writers import open_writer
from replay_stand_in import FOREIGN_LOGS, GOLDEN_LOGS, config, record_log


def cfg_() -> CpsConfig:
    return config()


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


