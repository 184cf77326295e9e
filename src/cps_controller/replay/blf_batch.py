"""A native BLF reader that yields frames as numpy batches, not ``can.Message`` objects.

Same frames as python-can's :class:`can.BLFReader` (the reference, and the reader for every
other format): the file header, then top-level objects; ``LOG_CONTAINER`` objects hold zlib
(or uncompressed) data in which objects follow each other and may continue in the next
container. The object data is parsed by :mod:`cps_controller.replay.blf_objects` a few MiB at a
time; other object types are skipped, as python-can does, but counted
(:attr:`BlfBatchSource.skipped_objects`).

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
from pathlib import Path
from typing import IO, Final

from cps_controller.replay.blf_objects import (
    OBJ_BASE,
    FrameBatch,
    ObjectDataError,
    empty_batch,
    parse_objects,
)
from cps_controller.replay.sources import LogReadError, log_size_bytes, parse_blf_header

FILE_HEADER: Final = struct.Struct("<4sLBBBBBBBBQQLL8H8H")
FILE_HEADER_SIZE: Final = 144
CONTAINER: Final = struct.Struct("<H6xL4x")  # compression method, uncompressed size
LOG_CONTAINER: Final = 10
NO_COMPRESSION: Final = 0
ZLIB_DEFLATE: Final = 2
DEFAULT_BATCH_BYTES: Final = 4 << 20  # decompressed bytes parsed at once (~87k classic frames)


def systemtime_to_timestamp(fields: tuple[int, ...]) -> float:
    """A BLF SYSTEMTIME (year, month, weekday, day, h, min, s, ms) as a UTC POSIX time; 0 if
    invalid (python-can's rule)."""
    try:
        return datetime.datetime(fields[0], fields[1], fields[3], fields[4], fields[5],
                                 fields[6], fields[7] * 1000,
                                 tzinfo=datetime.UTC).timestamp()
    except ValueError:
        return 0


class BlfBatchSource:
    """Iterate one BLF file as :class:`FrameBatch` objects, once.

    Mirrors :class:`~cps_controller.replay.sources.LogSource` for the replay command:
    ``frames_read``, ``warnings``, ``truncated``, :meth:`position`, :meth:`fraction_read`,
    :meth:`close`; raises LogReadError at construction or while iterating.
    """

    def __init__(self, path: Path | str, batch_bytes: int = DEFAULT_BATCH_BYTES) -> None:
        self.path = Path(path)
        self.batch_bytes = batch_bytes
        self.frames_read = 0
        self.warnings: list[str] = []
        self.truncated = False
        self.skipped_objects: Counter[str] = Counter()  # BLF objects that are not frames
        self.unknown_containers = 0  # log containers of an unknown compression, skipped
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

    @property
    def unusable(self) -> Counter[str]:
        """What was read but not used, by reason: objects that are not CAN frames (their
        types are listed in the warnings) and containers of an unknown compression."""
        counts: Counter[str] = Counter()
        if self.skipped_objects:
            counts["blf_object_not_a_frame"] = sum(self.skipped_objects.values())
        if self.unknown_containers:
            counts["blf_container_unknown_compression"] = self.unknown_containers
        return counts

    @property
    def unusable_examples(self) -> list[str]:
        return [f"BLF objects not frames: {kind}: {count}"
                for kind, count in sorted(self.skipped_objects.items())][:10]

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
                raise ObjectDataError(f"no BLF object signature (found {signature!r}, expected "
                                      "b'LOBJ')", start)
            if obj_size < OBJ_BASE.size:
                raise ObjectDataError(f"object size {obj_size} is smaller than its header", start)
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
                raise ObjectDataError(f"log container header cut ({len(body)} of "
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
                    raise ObjectDataError(f"zlib.error: {err}", start) from err
                if not inflater.eof:
                    self._truncate(f"the compressed container at byte offset {start} ends "
                                   "before its stream does: the file was cut")
                yield data, start
            else:
                self.unknown_containers += 1
                self.warnings.append(f"container at byte offset {start}: unknown compression "
                                     f"method {method}, skipped")

    def __iter__(self) -> Iterator[FrameBatch]:
        tail = b""
        pending: list[bytes] = []
        pending_bytes = 0
        first_offset = self._offset
        containers = self._containers()
        failure: ObjectDataError | None = None
        while True:
            try:
                data, offset = next(containers)
            except StopIteration:
                break
            except ObjectDataError as err:
                failure = err
                break
            except OSError as err:
                failure = ObjectDataError(f"{type(err).__name__}: {err}", self._offset)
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
               first_offset: int) -> tuple[bytes, FrameBatch, ObjectDataError | None]:
        data = b"".join([tail, *pending])
        try:
            batch, consumed = parse_objects(data, self.start_timestamp, self.skipped_objects)
        except ObjectDataError as err:
            failure = ObjectDataError(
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
