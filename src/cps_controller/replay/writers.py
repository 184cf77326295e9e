"""Output logs by suffix: ``.asc .blf .log .trc .csv`` (and ``.mf4`` with the ``mf4`` extra).

A thin wrapper around python-can's writers that fails at open with a :class:`LogFileError`
naming the file (unknown suffix, missing extra, unwritable folder), and that is always closed so
whatever was produced before an input failure is on disk. Not real-time safe (file I/O).
"""

from __future__ import annotations

from pathlib import Path
from types import TracebackType
from typing import Any, Final

import can

from cps_controller.errors import LogFileError

WRITE_SUFFIXES: Final = (".asc", ".blf", ".log", ".trc", ".csv", ".mf4")

_WRITERS: Final[dict[str, Any]] = {
    ".asc": can.ASCWriter,
    ".blf": can.BLFWriter,
    ".log": can.CanutilsLogWriter,
    ".trc": can.TRCWriter,
    ".csv": can.CSVWriter,
}


class FrameWriter:
    """Write frames to one log file; ``write(msg)``, then ``close()`` (or use ``with``)."""

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        self.frames_written = 0
        suffix = self.path.suffix.lower()
        if suffix not in WRITE_SUFFIXES:
            raise LogFileError(f"{self.path}: unknown output format {suffix or '(no suffix)'!r}; "
                               f"writable: {', '.join(WRITE_SUFFIXES)}")
        try:
            if suffix == ".mf4":
                self._writer = _open_mf4(self.path)
            else:
                self._writer = _WRITERS[suffix](self.path)
        except OSError as err:
            raise LogFileError(f"{self.path}: cannot open for writing: "
                               f"{err.strerror or err}") from err
        self._closed = False

    def write(self, msg: can.Message) -> None:
        """Append one frame (timestamp as given, log time in seconds)."""
        self._writer.on_message_received(msg)
        self.frames_written += 1

    def close(self) -> None:
        """Finish the file (end markers, BLF header); idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.stop()
        except (OSError, ValueError) as err:
            raise LogFileError(f"{self.path}: cannot finish the file: {err}") from err

    def __enter__(self) -> FrameWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def _open_mf4(path: Path) -> Any:
    try:
        import asammdf  # noqa: F401 - only to name the missing extra
    except ImportError as err:
        raise LogFileError(f"{path}: writing MF4 needs asammdf: "
                           "pip install 'cps-controller[mf4]'") from err
    return can.MF4Writer(path)


def open_writer(path: Path | str) -> FrameWriter:
    """Open an output log; the format comes from the suffix."""
    return FrameWriter(path)
