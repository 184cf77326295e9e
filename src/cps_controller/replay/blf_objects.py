"""BLF object data (the decompressed contents of log containers) parsed into frame batches.

The objects follow python-can's :class:`can.BLFReader`: object headers v1 and v2; timestamps
are 10 us or 1 ns ticks (flag 1 is 10 us, anything else ns) after the file's start time,
converted exactly as python-can does (the correctly rounded ``ticks * 10**-k``, plus the start
time). Frames come from ``CAN_MESSAGE``/``CAN_MESSAGE2`` (classic), ``CAN_ERROR_EXT`` (error
frames), ``CAN_FD_MESSAGE`` and ``CAN_FD_MESSAGE_64`` (FD or classic, remote); other object
types are skipped, as python-can does, but counted.

Speed: runs of objects with the same 16-byte base header (the usual case: every classic frame
is a 48-byte ``CAN_MESSAGE``) are read with one strided numpy view; anything else goes through
a scalar parser that follows python-can step by step (padding found by searching ``LOBJ``
within 8 bytes, objects cut by a container boundary carried over to the next). Pure
functions of the bytes given (no file I/O).
"""

from __future__ import annotations

import struct
from collections import Counter
from decimal import Decimal
from typing import Final, NamedTuple

import numpy as np
import numpy.typing as npt

OBJ_BASE: Final = struct.Struct("<4sHHLL")  # signature, header size, version, size, type
OBJ_V1: Final = struct.Struct("<LHHQ")  # flags, client index, object version, timestamp
OBJ_V2: Final = struct.Struct("<LBxHQ8x")  # flags, ts status, object version, ts, original ts
CAN_MSG: Final = struct.Struct("<HBBL8s")  # channel, flags, dlc, id, data
CAN_FD_MSG: Final = struct.Struct("<HBBLLBBB5x64s")
CAN_FD_MSG_64: Final = struct.Struct("<BBBBLLLLLLLHBBL")
CAN_ERROR_EXT: Final = struct.Struct("<HHLBBBxLLH2x8s")

CAN_MESSAGE: Final = 1
CAN_ERROR_EXT_TYPE: Final = 73
CAN_MESSAGE2: Final = 86
CAN_FD_MESSAGE: Final = 100
CAN_FD_MESSAGE_64: Final = 101
EXT_FLAG: Final = 0x80000000
REMOTE_FLAG: Final = 0x80
TEN_MICROSECONDS: Final = 1  # object header flag; any other value means nanoseconds

#: Frame kinds, in the order :func:`cps_controller.replay.frame_source.frame_kind` decides them.
STANDARD, ERROR, REMOTE, FD, EXTENDED = 0, 1, 2, 3, 4
KIND_NAMES: Final = ("standard", "error", "remote", "fd", "extended")

_EXACT_TICKS: Final = 1 << 53  # below this a tick count converts to float exactly
_DLC_TO_LEN: Final = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)

U8 = npt.NDArray[np.uint8]
F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
U64 = npt.NDArray[np.uint64]


class FrameBatch(NamedTuple):
    """Frames in file order, one array entry per frame.

    ``kind`` is STANDARD/ERROR/REMOTE/FD/EXTENDED (a frame is an error frame before it is
    remote, remote before FD, FD before extended); ``dlc`` is python-can's ``msg.dlc``,
    ``length`` is ``len(msg.data)`` and ``word`` the first ``min(length, 8)`` data bytes as a
    little-endian integer; ``channel`` is python-can's ``msg.channel`` (the BLF channel - 1).
    """

    timestamp: F64
    arbitration_id: I64
    kind: U8
    dlc: I64
    length: I64
    word: U64
    channel: I64

    @property
    def frames(self) -> int:
        """How many frames (``len()`` of a tuple is its field count, not this)."""
        return int(self.timestamp.shape[0])


def empty_batch() -> FrameBatch:
    return FrameBatch(np.empty(0, np.float64), np.empty(0, np.int64), np.empty(0, np.uint8),
                      np.empty(0, np.int64), np.empty(0, np.int64), np.empty(0, np.uint64),
                      np.empty(0, np.int64))


def select_frames(batch: FrameBatch, keep: npt.NDArray[np.bool_]) -> FrameBatch:
    """The frames of ``batch`` where ``keep`` is True, in order."""
    return FrameBatch(batch.timestamp[keep], batch.arbitration_id[keep], batch.kind[keep],
                      batch.dlc[keep], batch.length[keep], batch.word[keep], batch.channel[keep])


def concat_batches(batches: list[FrameBatch]) -> FrameBatch:
    """One batch of several, in order."""
    if len(batches) == 1:
        return batches[0]
    if not batches:
        return empty_batch()
    columns = [np.concatenate(column) for column in zip(*batches, strict=True)]
    return FrameBatch(columns[0], columns[1], columns[2], columns[3], columns[4], columns[5],
                      columns[6])


class ObjectDataError(Exception):
    """Unreadable object data at ``offset`` (bytes); ``frames`` are those parsed before it.

    Internal to the BLF readers: :class:`~cps_controller.replay.blf_batch.BlfBatchSource`
    turns it into a :class:`~cps_controller.replay.sources.LogReadError` naming the file."""

    def __init__(self, reason: str, offset: int, frames: FrameBatch | None = None) -> None:
        super().__init__(reason)
        self.reason = reason
        self.offset = offset
        self.frames = frames


def _seconds(ticks: int, flags: int, start_s: float) -> float:
    factor = Decimal("1e-5") if flags == TEN_MICROSECONDS else Decimal("1e-9")
    return float(Decimal(ticks) * factor) + start_s


def _run_dtype(header_bytes: int, stride: int) -> np.dtype[np.void]:
    return np.dtype({
        "names": ["ts_flags", "ticks", "channel", "flags", "dlc", "can_id", "data"],
        "formats": ["<u4", "<u8", "<u2", "u1", "u1", "<u4", "<u8"],
        "offsets": [16, 24, header_bytes, header_bytes + 2, header_bytes + 3,
                    header_bytes + 4, header_bytes + 8],
        "itemsize": stride,
    })


class _Pieces:
    """Collects parsed frames: vectorised runs and scalar frames, in order."""

    def __init__(self) -> None:
        self.parts: list[FrameBatch] = []
        self._rows: list[tuple[float, int, int, int, int, int, int]] = []

    def row(self, timestamp: float, arbitration_id: int, kind: int, dlc: int, data: bytes,
            channel: int) -> None:
        if kind == REMOTE:
            data = b""  # can.Message drops a remote frame's data
        length = len(data)
        self._rows.append((timestamp, arbitration_id, kind, dlc, length,
                           int.from_bytes(data[:8], "little"), channel - 1))

    def run(self, batch: FrameBatch) -> None:
        self._flush_rows()
        self.parts.append(batch)

    def _flush_rows(self) -> None:
        if not self._rows:
            return
        ts, ids, kinds, dlcs, lengths, words, channels = zip(*self._rows, strict=True)
        self.parts.append(FrameBatch(
            np.array(ts, np.float64), np.array(ids, np.int64), np.array(kinds, np.uint8),
            np.array(dlcs, np.int64), np.array(lengths, np.int64), np.array(words, np.uint64),
            np.array(channels, np.int64)))
        self._rows = []

    def batch(self) -> FrameBatch:
        self._flush_rows()
        batch = concat_batches(self.parts)
        self.parts = []
        return batch


def parse_objects(data: bytes, start_s: float,
                  skipped: Counter[str] | None = None) -> tuple[FrameBatch, int]:
    """Frames of the objects in decompressed container ``data``; returns (frames, consumed).

    ``data[consumed:]`` is an object that continues in the next container (python-can's tail).
    Raises ``ObjectDataError`` when no object signature follows where one must be.
    """
    view = np.frombuffer(data, np.uint8)
    end = len(data)
    pieces = _Pieces()
    pos = 0
    while True:
        search_from = pos
        if data[pos:pos + 4] != b"LOBJ":
            found = data.find(b"LOBJ", pos, pos + 8)
            if found < 0:
                if pos + 8 > end:
                    return pieces.batch(), search_from
                raise ObjectDataError("could not find the next object (no 'LOBJ' signature "
                                      "within 8 bytes)", pos, pieces.batch())
            pos = found
        if pos + OBJ_BASE.size > end:
            return pieces.batch(), search_from
        _sig, header_size, version, obj_size, obj_type = OBJ_BASE.unpack_from(data, pos)
        next_pos = pos + obj_size
        if next_pos > end:
            return pieces.batch(), search_from
        if version == 1:
            header_bytes = OBJ_BASE.size + OBJ_V1.size
        elif version == 2:
            header_bytes = OBJ_BASE.size + OBJ_V2.size
        else:
            # python-can logs "Unknown object header version" and skips the object.
            if skipped is not None:
                skipped[f"header version {version}"] += 1
            pos = next_pos
            continue
        if obj_type in (CAN_MESSAGE, CAN_MESSAGE2):
            run = _try_run(data, view, pos, obj_size, header_bytes, start_s)
            if run is not None:
                batch, pos = run
                pieces.run(batch)
                continue
        if pos + header_bytes > end:
            return pieces.batch(), search_from  # struct.error in python-can: carried over
        if version == 1:
            ts_flags, _client, _ver, ticks = OBJ_V1.unpack_from(data, pos + OBJ_BASE.size)
        else:
            ts_flags, _status, _ver, ticks = OBJ_V2.unpack_from(data, pos + OBJ_BASE.size)
        try:
            _scalar_object(pieces, data, pos + header_bytes, obj_type, obj_size, header_size,
                           (ticks, ts_flags, start_s), skipped)
        except struct.error:
            return pieces.batch(), search_from  # not enough data: carried over (python-can)
        pos = next_pos


def _scalar_object(pieces: _Pieces, data: bytes, body: int, obj_type: int, obj_size: int,
                   header_size: int, stamp: tuple[int, int, float],
                   skipped: Counter[str] | None) -> None:
    """One object read field by field, as python-can reads it (``body`` is the offset of its
    data after the header; ``stamp`` its ticks, tick flags and the file's start time).
    Raises struct.error when the object is cut short."""
    ticks, ts_flags, start_s = stamp
    if obj_type in (CAN_MESSAGE, CAN_MESSAGE2):
        channel, flags, dlc, can_id, can_data = CAN_MSG.unpack_from(data, body)
        kind = (EXTENDED if can_id & EXT_FLAG else STANDARD)
        if flags & REMOTE_FLAG:
            kind = REMOTE
        pieces.row(_seconds(ticks, ts_flags, start_s), can_id & 0x1FFFFFFF, kind, dlc,
                   can_data[:dlc], channel)
    elif obj_type == CAN_ERROR_EXT_TYPE:
        members = CAN_ERROR_EXT.unpack_from(data, body)
        dlc, can_id, can_data = members[5], members[7], members[9]
        pieces.row(_seconds(ticks, ts_flags, start_s), can_id & 0x1FFFFFFF, ERROR, dlc,
                   can_data[:dlc], members[0])
    elif obj_type == CAN_FD_MESSAGE:
        (channel, flags, dlc, can_id, _fl, _bc, fd_flags, valid,
         can_data) = CAN_FD_MSG.unpack_from(data, body)
        pieces.row(_seconds(ticks, ts_flags, start_s), can_id & 0x1FFFFFFF,
                   _fd_kind(bool(flags & REMOTE_FLAG), bool(fd_flags & 0x1), can_id),
                   _DLC_TO_LEN[dlc] if dlc < 16 else 64, can_data[:valid], channel)
    elif obj_type == CAN_FD_MESSAGE_64:
        members = CAN_FD_MSG_64.unpack_from(data, body)
        dlc, valid, can_id, fd_flags = members[1], members[2], members[4], members[6]
        ext_offset = members[13]
        # python-can issue 1905: valid bytes beyond the object are zero-padded.
        field_length = min(valid, (ext_offset or obj_size) - header_size - CAN_FD_MSG_64.size)
        start = body + CAN_FD_MSG_64.size
        payload = data[start:start + max(field_length, 0)].ljust(valid, b"\x00")
        pieces.row(_seconds(ticks, ts_flags, start_s), can_id & 0x1FFFFFFF,
                   _fd_kind(bool(fd_flags & 0x0010), bool(fd_flags & 0x1000), can_id),
                   _DLC_TO_LEN[dlc] if dlc < 16 else 64, payload, members[0])
    elif skipped is not None:
        skipped[f"type {obj_type}"] += 1


def _fd_kind(remote: bool, fd: bool, can_id: int) -> int:
    if remote:
        return REMOTE
    if fd:
        return FD
    return EXTENDED if can_id & EXT_FLAG else STANDARD


def _try_run(data: bytes, view: U8, pos: int, obj_size: int, header_bytes: int,
             start_s: float) -> tuple[FrameBatch, int] | None:
    """Read the run of identical-header classic objects starting at ``pos`` in one go."""
    end = len(data)
    following = pos + obj_size
    nxt = following if data[following:following + 4] == b"LOBJ" else data.find(
        b"LOBJ", following, following + 8)
    if nxt < 0:
        return None
    stride = nxt - pos
    # Padding of 4 bytes or more could itself hold a signature python-can would find first.
    if stride - obj_size >= 4 or stride < header_bytes + CAN_MSG.size:
        return None
    head = data[pos:pos + OBJ_BASE.size]
    if data[nxt:nxt + OBJ_BASE.size] != head:
        return None
    # Whole strides only (the last object's padding may be missing: it goes the scalar way).
    count = (end - pos) // stride
    if count < 2:
        return None
    rows = np.lib.stride_tricks.as_strided(view[pos:], shape=(count, OBJ_BASE.size),
                                           strides=(stride, 1), writeable=False)
    same = (rows == np.frombuffer(head, np.uint8)).all(axis=1)
    n = count if bool(same.all()) else int(np.argmin(same))
    if n < 2:
        return None
    records = np.frombuffer(data, _run_dtype(header_bytes, stride), count=n, offset=pos)
    ticks = records["ticks"]
    ten_us = records["ts_flags"] == TEN_MICROSECONDS
    if bool((ticks >= _EXACT_TICKS).any()):
        seconds = np.array([_seconds(int(t), int(f), start_s)
                            for t, f in zip(ticks.tolist(), records["ts_flags"].tolist(),
                                            strict=True)], np.float64)
    else:
        # Division by an exact power of ten is correctly rounded, as float(Decimal) is.
        seconds = np.where(ten_us, ticks / 1e5, ticks / 1e9) + start_s
    can_id = records["can_id"].astype(np.int64)
    flags = records["flags"]
    kind = np.where(can_id & EXT_FLAG, EXTENDED, STANDARD).astype(np.uint8)
    remote = (flags & REMOTE_FLAG) != 0
    kind[remote] = REMOTE
    dlc = records["dlc"].astype(np.int64)
    length = np.minimum(dlc, 8)
    length[remote] = 0  # can.Message drops a remote frame's data
    word = records["data"].copy()
    short = length < 8
    if bool(short.any()):
        keep = (np.uint64(1) << (length[short] * 8).astype(np.uint64)) - np.uint64(1)
        word[short] &= keep
    batch = FrameBatch(seconds, can_id & 0x1FFFFFFF, kind, dlc, length, word,
                       records["channel"].astype(np.int64) - 1)
    # python-can's next search starts at the end of the last object of the run.
    return batch, pos + (n - 1) * stride + obj_size
