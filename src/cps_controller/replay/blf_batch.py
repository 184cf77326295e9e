"""A native BLF reader that yields frames as numpy arrays (batches), not ``can.Message`` objects.

Same frames as python-can's :class:`can.BLFReader` (the reference, and the reader for every
other format): the file header, then top-level objects; ``LOG_CONTAINER`` objects hold zlib
(or uncompressed) data in which objects follow each other and may continue in the next
container. Object headers v1 and v2 are read; timestamps are 10 us or 1 ns ticks (flag 1 is
10 us, anything else ns) after the header's start time, converted exactly as python-can does
(the correctly rounded ``ticks * 10**-k``, plus the start time). Frames come from
``CAN_MESSAGE``/``CAN_MESSAGE2`` (classic), ``CAN_ERROR_EXT`` (error frames), ``CAN_FD_MESSAGE``
and ``CAN_FD_MESSAGE_64`` (FD or classic, remote); other object types are skipped, as python-can
does, but counted (:attr:`BlfBatchSource.skipped_objects`).

Speed: runs of objects with the same 16-byte base header (the usual case: every classic frame
is a 48-byte ``CAN_MESSAGE``) are read with one strided numpy view; anything else goes through
a scalar parser that follows python-can step by step (padding found by searching ``LOBJ``
within 8 bytes, objects cut by a container boundary carried over).

Robustness: whatever cannot be read raises :class:`~cps_controller.replay.sources.LogReadError`
naming the file, the frame index and the byte offset, after the frames before it were yielded.
Truncation is reported in :attr:`BlfBatchSource.warnings` (header file size, a compressed
stream that ends early, an object left incomplete at the end). Not real-time safe (file I/O).
"""

from __future__ import annotations

import datetime
import struct
import zlib
from collections import Counter
from collections.abc import Iterator
from decimal import Decimal
from pathlib import Path
from typing import IO, Final, NamedTuple

import numpy as np
import numpy.typing as npt

from cps_controller.replay.sources import LogReadError, log_size_bytes, parse_blf_header

FILE_HEADER: Final = struct.Struct("<4sLBBBBBBBBQQLL8H8H")
FILE_HEADER_SIZE: Final = 144
OBJ_BASE: Final = struct.Struct("<4sHHLL")  # signature, header size, version, size, type
OBJ_V1: Final = struct.Struct("<LHHQ")  # flags, client index, object version, timestamp
OBJ_V2: Final = struct.Struct("<LBxHQ8x")  # flags, ts status, object version, ts, original ts
CONTAINER: Final = struct.Struct("<H6xL4x")  # compression method, uncompressed size
CAN_MSG: Final = struct.Struct("<HBBL8s")  # channel, flags, dlc, id, data
CAN_FD_MSG: Final = struct.Struct("<HBBLLBBB5x64s")
CAN_FD_MSG_64: Final = struct.Struct("<BBBBLLLLLLLHBBL")
CAN_ERROR_EXT: Final = struct.Struct("<HHLBBBxLLH2x8s")

CAN_MESSAGE: Final = 1
LOG_CONTAINER: Final = 10
CAN_ERROR_EXT_TYPE: Final = 73
CAN_MESSAGE2: Final = 86
CAN_FD_MESSAGE: Final = 100
CAN_FD_MESSAGE_64: Final = 101
NO_COMPRESSION: Final = 0
ZLIB_DEFLATE: Final = 2
EXT_FLAG: Final = 0x80000000
REMOTE_FLAG: Final = 0x80
TEN_MICROSECONDS: Final = 1  # object header flag; any other value means nanoseconds

#: Frame kinds, in the order :func:`cps_controller.replay.offline.frame_kind` decides them.
STANDARD, ERROR, REMOTE, FD, EXTENDED = 0, 1, 2, 3, 4
KIND_NAMES: Final = ("standard", "error", "remote", "fd", "extended")

DEFAULT_BATCH_BYTES: Final = 4 << 20  # decompressed bytes parsed at once (~87k classic frames)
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
    little-endian integer.
    """

    timestamp: F64
    arbitration_id: I64
    kind: U8
    dlc: I64
    length: I64
    word: U64

    @property
    def frames(self) -> int:
        """How many frames (``len()`` of a tuple is its field count, not this)."""
        return int(self.timestamp.shape[0])


def empty_batch() -> FrameBatch:
    return FrameBatch(np.empty(0, np.float64), np.empty(0, np.int64), np.empty(0, np.uint8),
                      np.empty(0, np.int64), np.empty(0, np.int64), np.empty(0, np.uint64))


def concat_batches(batches: list[FrameBatch]) -> FrameBatch:
    """One batch of several, in order."""
    if len(batches) == 1:
        return batches[0]
    if not batches:
        return empty_batch()
    columns = [np.concatenate(column) for column in zip(*batches, strict=True)]
    return FrameBatch(columns[0], columns[1], columns[2], columns[3], columns[4], columns[5])


class _ParseError(Exception):
    """Unreadable data at ``offset``; ``frames`` are those parsed before it."""

    def __init__(self, reason: str, offset: int, frames: FrameBatch | None = None) -> None:
        super().__init__(reason)
        self.reason = reason
        self.offset = offset
        self.frames = frames


def systemtime_to_timestamp(fields: tuple[int, ...]) -> float:
    """A BLF SYSTEMTIME (year, month, weekday, day, h, min, s, ms) as a UTC POSIX time; 0 if
    invalid (python-can's rule)."""
    try:
        return datetime.datetime(fields[0], fields[1], fields[3], fields[4], fields[5],
                                 fields[6], fields[7] * 1000,
                                 tzinfo=datetime.UTC).timestamp()
    except ValueError:
        return 0


def _seconds(ticks: int, flags: int, start_s: float) -> float:
    factor = Decimal("1e-5") if flags == TEN_MICROSECONDS else Decimal("1e-9")
    return float(Decimal(ticks) * factor) + start_s


def _run_dtype(header_bytes: int, stride: int) -> np.dtype[np.void]:
    return np.dtype({
        "names": ["ts_flags", "ticks", "flags", "dlc", "can_id", "data"],
        "formats": ["<u4", "<u8", "u1", "u1", "<u4", "<u8"],
        "offsets": [16, 24, header_bytes + 2, header_bytes + 3, header_bytes + 4,
                    header_bytes + 8],
        "itemsize": stride,
    })


class _Pieces:
    """Collects parsed frames: vectorised runs and scalar frames, in order."""

    def __init__(self) -> None:
        self.parts: list[FrameBatch] = []
        self._rows: list[tuple[float, int, int, int, int, int]] = []

    def row(self, timestamp: float, arbitration_id: int, kind: int, dlc: int, data: bytes) -> None:
        if kind == REMOTE:
            data = b""  # can.Message drops a remote frame's data
        length = len(data)
        self._rows.append((timestamp, arbitration_id, kind, dlc, length,
                           int.from_bytes(data[:8], "little")))

    def run(self, batch: FrameBatch) -> None:
        self._flush_rows()
        self.parts.append(batch)

    def _flush_rows(self) -> None:
        if not self._rows:
            return
        ts, ids, kinds, dlcs, lengths, words = zip(*self._rows, strict=True)
        self.parts.append(FrameBatch(
            np.array(ts, np.float64), np.array(ids, np.int64), np.array(kinds, np.uint8),
            np.array(dlcs, np.int64), np.array(lengths, np.int64), np.array(words, np.uint64)))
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
    Raises ``_ParseError`` when no object signature follows where one must be.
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
                raise _ParseError("could not find the next object (no 'LOBJ' signature "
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
        body = pos + header_bytes
        try:
            if obj_type in (CAN_MESSAGE, CAN_MESSAGE2):
                _channel, flags, dlc, can_id, can_data = CAN_MSG.unpack_from(data, body)
                kind = (EXTENDED if can_id & EXT_FLAG else STANDARD)
                if flags & REMOTE_FLAG:
                    kind = REMOTE
                pieces.row(_seconds(ticks, ts_flags, start_s), can_id & 0x1FFFFFFF, kind, dlc,
                           can_data[:dlc])
            elif obj_type == CAN_ERROR_EXT_TYPE:
                members = CAN_ERROR_EXT.unpack_from(data, body)
                dlc, can_id, can_data = members[5], members[7], members[9]
                pieces.row(_seconds(ticks, ts_flags, start_s), can_id & 0x1FFFFFFF, ERROR, dlc,
                           can_data[:dlc])
            elif obj_type == CAN_FD_MESSAGE:
                (_channel, flags, dlc, can_id, _fl, _bc, fd_flags, valid,
                 can_data) = CAN_FD_MSG.unpack_from(data, body)
                pieces.row(_seconds(ticks, ts_flags, start_s), can_id & 0x1FFFFFFF,
                           _fd_kind(bool(flags & REMOTE_FLAG), bool(fd_flags & 0x1), can_id),
                           _DLC_TO_LEN[dlc] if dlc < 16 else 64, can_data[:valid])
            elif obj_type == CAN_FD_MESSAGE_64:
                members = CAN_FD_MSG_64.unpack_from(data, body)
                dlc, valid, can_id, fd_flags = members[1], members[2], members[4], members[6]
                ext_offset = members[13]
                # python-can issue 1905: valid bytes beyond the object are zero-padded.
                field_length = min(valid, (ext_offset or obj_size) - header_size
                                   - CAN_FD_MSG_64.size)
                start = body + CAN_FD_MSG_64.size
                payload = data[start:start + max(field_length, 0)].ljust(valid, b"\x00")
                pieces.row(_seconds(ticks, ts_flags, start_s), can_id & 0x1FFFFFFF,
                           _fd_kind(bool(fd_flags & 0x0010), bool(fd_flags & 0x1000), can_id),
                           _DLC_TO_LEN[dlc] if dlc < 16 else 64, payload)
            elif skipped is not None:
                skipped[f"type {obj_type}"] += 1
        except struct.error:
            return pieces.batch(), search_from  # not enough data: carried over (python-can)
        pos = next_pos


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
    batch = FrameBatch(seconds, can_id & 0x1FFFFFFF, kind, dlc, length, word)
    # python-can's next search starts at the end of the last object of the run.
    return batch, pos + (n - 1) * stride + obj_size


class BlfBatchSource:
    """Iterate one BLF file as :class:`FrameBatch` objects, once.

    Mirrors :class:`~cps_controller.replay.sources.LogSource` for the replay command:
    ``frames_read``, ``warnings``, ``truncated``, :meth:`position`, :meth:`fraction_read`,
    :meth:`close`; raises LogReadError at construction or while iterating.
    """

    reader_name: Final = "blf_fast"

    def __init__(self, path: Path | str, batch_bytes: int = DEFAULT_BATCH_BYTES) -> None:
        self.path = Path(path)
        self.batch_bytes = batch_bytes
        self.frames_read = 0
        self.warnings: list[str] = []
        self.truncated = False
        self.skipped_objects: Counter[str] = Counter()  # BLF objects that are not frames
        self.tail_bytes = 0
        self._offset = 0  # file offset of the object being read
        self.size_bytes = log_size_bytes(self.path)
        try:
            self._file: IO[bytes] = self.path.open("rb")
        except OSError as err:
            raise LogReadError(self.path, 0, "opening", err.strerror or str(err)) from err
        try:
            self._read_header()
        except LogReadError:
            self.close()
            raise

    def _read_header(self) -> None:
        fields = parse_blf_header(self.path, self._file.read(FILE_HEADER.size))
        header_size = int(fields[1])
        self.header_file_size = int(fields[10])
        self.object_count = int(fields[12])
        self.start_timestamp = systemtime_to_timestamp(tuple(fields[14:22]))
        rest = header_size - FILE_HEADER.size
        if rest > 0:
            self._file.read(rest)
        self._offset = max(header_size, FILE_HEADER.size)

    def position(self) -> str:
        return f"byte offset {self._offset}"

    def fraction_read(self) -> float:
        return min(1.0, self._offset / self.size_bytes) if self.size_bytes else 0.0

    def _fail(self, reason: str, offset: int | None = None) -> LogReadError:
        where = self.position() if offset is None else f"byte offset {offset}"
        return LogReadError(self.path, self.frames_read, where, reason)

    def _containers(self) -> Iterator[tuple[bytes, int]]:
        """Decompressed container data and the file offset of its container."""
        read = self._file.read
        while True:
            start = self._offset
            head = read(OBJ_BASE.size)
            if not head:
                return
            if len(head) < OBJ_BASE.size:
                self._truncate(f"{len(head)} bytes of an object header at the end of the "
                               f"file (byte offset {start}): the file was cut")
                return
            signature, _hs, _ver, obj_size, obj_type = OBJ_BASE.unpack(head)
            if signature != b"LOBJ":
                raise _ParseError(f"no BLF object signature (found {signature!r}, expected "
                                 "b'LOBJ')", start)
            if obj_size < OBJ_BASE.size:
                raise _ParseError(f"object size {obj_size} is smaller than its header", start)
            body = read(obj_size - OBJ_BASE.size)
            read(obj_size % 4)
            self._offset = start + obj_size + obj_size % 4
            if len(body) < obj_size - OBJ_BASE.size:
                self._truncate(f"the object at byte offset {start} has {len(body)} of "
                               f"{obj_size - OBJ_BASE.size} bytes: the file was cut")
            if obj_type != LOG_CONTAINER:
                self.skipped_objects[f"type {obj_type} (top level)"] += 1
                continue
            if len(body) < CONTAINER.size:
                raise _ParseError(f"log container header cut ({len(body)} of "
                                 f"{CONTAINER.size} bytes)", start)
            method, _size = CONTAINER.unpack_from(body)
            payload = body[CONTAINER.size:]
            if method == NO_COMPRESSION:
                yield payload, start
            elif method == ZLIB_DEFLATE:
                inflater = zlib.decompressobj()
                try:
                    data = inflater.decompress(payload)
                except zlib.error as err:
                    raise _ParseError(f"zlib.error: {err}", start) from err
                if not inflater.eof:
                    self._truncate(f"the compressed container at byte offset {start} ends "
                                   "before its stream does: the file was cut")
                yield data, start
            else:
                self.warnings.append(f"container at byte offset {start}: unknown compression "
                                     f"method {method}, skipped")

    def __iter__(self) -> Iterator[FrameBatch]:
        tail = b""
        pending: list[bytes] = []
        pending_bytes = 0
        first_offset = self._offset
        containers = self._containers()
        failure: _ParseError | None = None
        while True:
            try:
                data, offset = next(containers)
            except StopIteration:
                break
            except _ParseError as err:
                failure = err
                break
            except OSError as err:
                failure = _ParseError(f"{type(err).__name__}: {err}", self._offset)
                break
            if not pending:
                first_offset = offset
            pending.append(data)
            pending_bytes += len(data)
            if pending_bytes >= self.batch_bytes:
                tail, batch, failure = self._parse(tail, pending, first_offset)
                pending, pending_bytes = [], 0
                if batch.frames:
                    yield batch
                if failure is not None:
                    break
        # The frames before a failure are yielded first: the replay writes what they produce.
        if pending or tail:
            tail, batch, late = self._parse(tail, pending, first_offset)
            failure = failure or late
            if batch.frames:
                yield batch
        if failure is not None:
            raise self._fail(failure.reason, failure.offset) from failure
        self.tail_bytes = len(tail)
        self._check_end()
        self.close()

    def _parse(self, tail: bytes, pending: list[bytes],
               first_offset: int) -> tuple[bytes, FrameBatch, _ParseError | None]:
        data = b"".join([tail, *pending])
        try:
            batch, consumed = parse_objects(data, self.start_timestamp, self.skipped_objects)
        except _ParseError as err:
            failure = _ParseError(
                f"BLFParseError: {err.reason} at byte {err.offset - len(tail)} of the data of "
                f"the containers from byte offset {first_offset}", first_offset)
            batch = err.frames if err.frames is not None else empty_batch()
            self.frames_read += batch.frames
            return b"", batch, failure
        self.frames_read += batch.frames
        return data[consumed:], batch, None

    def _check_end(self) -> None:
        size = self.header_file_size
        if size <= FILE_HEADER_SIZE < self.size_bytes:
            self._truncate("BLF header was never finalised (file size field "
                           f"{size}): the recording was not stopped cleanly")
        elif size > self.size_bytes:
            self._truncate(f"BLF header says {size} bytes, the file has "
                           f"{self.size_bytes}: the file was cut")
        elif size < self.size_bytes:
            self.warnings.append(f"BLF header says {size} bytes, the file "
                                 f"has {self.size_bytes}: data after the recorded end")
        if self.tail_bytes >= OBJ_BASE.size:
            self._truncate(f"{self.tail_bytes} bytes of an incomplete object at the end of the "
                           "BLF data")
        if self.frames_read > self.object_count > 0:
            self.warnings.append(f"read {self.frames_read} frames, header counts "
                                 f"{self.object_count} objects")
        if self.skipped_objects:
            listing = ", ".join(f"{k}: {n}" for k, n in sorted(self.skipped_objects.items()))
            self.warnings.append(f"BLF objects that are not CAN frames, skipped ({listing})")

    def _truncate(self, reason: str) -> None:
        if not any(reason in w for w in self.warnings):
            self.truncated = True
            self.warnings.append(f"truncated: {reason}")

    def close(self) -> None:
        """Release the file (idempotent)."""
        self._file.close()


def open_blf_batches(path: Path | str) -> BlfBatchSource:
    """Open a BLF log for batch reading (LogReadError if it cannot be read)."""
    return BlfBatchSource(path)
