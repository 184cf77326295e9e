"""The persistent fault memory: every fault with its first and last occurrence, count and state.

What the live controller keeps for the service engineer (``cps-controller faults``), like the
fault memory of an ECU: per fault (a ``FaultFlag`` name), how often it was raised, when first
and last (wall clock, s since the epoch: the PC's time, the only time that survives a restart),
the controller state at both, and whether it is active now. It survives restarts and power
cuts:

- writes are atomic: the JSON document goes to a temporary file beside the final one, is
  fsync'ed, renamed over the final name, and the folder is fsync'ed, so after a power cut the
  file is either the old complete document or the new one, never a mixture;
- a file that cannot be read as a fault memory (truncated by a failing disk, edited by hand) is
  reported (:attr:`FaultStore.notes`, logged by the service) and set aside as
  ``NAME.corrupt-<unix time>`` for inspection; the memory starts empty.

Cost on the cycle's path: :meth:`FaultStore.record` / :meth:`cleared` run only in a cycle with
a ``fault_raised`` / ``fault_cleared`` event (a dict update and a flag); the file is written by
:class:`FaultWriter`'s thread, at most once per ``min_interval_s`` and only when something
changed, never by the cycle. Its fsync releases the GIL; the JSON of a few dozen entries takes
tens of microseconds of it. Set-up, the writer thread and teardown may raise ``OutputError``;
``record`` never raises.
"""

from __future__ import annotations

import contextlib
import json
import os
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from cps_controller.errors import OutputError
from cps_controller.files import reason

__all__ = ["FORMAT", "FaultEntry", "FaultStore", "FaultWriter"]

FORMAT = "cps-controller fault memory 1"


@dataclass(slots=True)
class FaultEntry:
    """One fault's history. Times are wall-clock s since the epoch; states are names."""

    fault: str
    count: int
    first_s: float
    last_s: float
    first_state: str
    last_state: str
    active: bool


class FaultStore:
    """The fault memory of one controller, backed by ``path`` (JSON).

    Args:
        path: the file; its folder must exist (or be creatable) and be writable.
        wall_clock: seconds since the epoch (injected in tests).
    """

    def __init__(self, path: Path, wall_clock: Callable[[], float] = time.time) -> None:
        self.path = path
        self.wall_clock = wall_clock
        self.entries: dict[str, FaultEntry] = {}
        self.notes: list[str] = []  # what loading found wrong (a corrupt file set aside)
        self._lock = threading.Lock()
        self._changes = 0  # bumped by every change; the writer compares
        self._saved = 0

    # --- loading ---------------------------------------------------------------------------

    def load(self, set_aside: bool = True) -> FaultStore:
        """Read the file if there is one; a corrupt one is reported in :attr:`notes` and (with
        ``set_aside``) renamed out of the way. Returns self."""
        try:
            text = self.path.read_text(encoding="utf-8")
        except FileNotFoundError:
            return self
        except (OSError, UnicodeDecodeError) as err:
            self._corrupt(f"cannot read: {err}", set_aside)
            return self
        try:
            self.entries = _parse(text)
        except (ValueError, KeyError, TypeError) as err:
            self._corrupt(f"not a fault memory: {err}", set_aside)
        return self

    def _corrupt(self, why: str, set_aside: bool) -> None:
        if set_aside:
            self._set_aside(why)
        else:
            self.notes.append(f"{self.path}: {why}")
            self.entries = {}

    def _set_aside(self, why: str) -> None:
        aside = self.path.with_name(f"{self.path.name}.corrupt-{int(self.wall_clock())}")
        try:
            os.replace(self.path, aside)
            self.notes.append(f"{self.path}: {why}; set aside as {aside}, starting empty")
        except OSError as err:
            self.notes.append(f"{self.path}: {why}; could not set it aside ({reason(err)}), "
                              f"starting empty")
        self.entries = {}

    # --- the cycle's side (never raises) ---------------------------------------------------

    def record(self, fault: str, state: str) -> None:
        """``fault`` was raised now, in controller state ``state``."""
        now = self.wall_clock()
        with self._lock:
            entry = self.entries.get(fault)
            if entry is None:
                self.entries[fault] = FaultEntry(fault, 1, now, now, state, state, True)
            else:
                entry.count += 1
                entry.last_s = now
                entry.last_state = state
                entry.active = True
            self._changes += 1

    def cleared(self, fault: str) -> None:
        """``fault`` is no longer active."""
        with self._lock:
            entry = self.entries.get(fault)
            if entry is not None and entry.active:
                entry.active = False
                self._changes += 1

    def active(self) -> list[FaultEntry]:
        """The active faults, most recent first."""
        with self._lock:
            found = [e for e in self.entries.values() if e.active]
        return sorted(found, key=lambda e: e.last_s, reverse=True)

    # --- persistence -----------------------------------------------------------------------

    @property
    def dirty(self) -> bool:
        return self._changes != self._saved

    def clear(self) -> None:
        """Forget every fault (``cps-controller faults --clear``); saved at once."""
        with self._lock:
            self.entries = {}
            self._changes += 1
        self.save()

    def save(self) -> None:
        """Write the memory atomically (temporary file, fsync, rename, fsync of the folder)."""
        with self._lock:
            changes = self._changes
            document = {"format": FORMAT,
                        "faults": [asdict(e) for e in self.entries.values()]}
        text = json.dumps(document, indent=1, sort_keys=True) + "\n"
        folder = self.path.parent
        temporary = folder / f".{self.path.name}.partial-{os.getpid()}"
        try:
            folder.mkdir(parents=True, exist_ok=True)
            with open(temporary, "w", encoding="utf-8") as handle:
                handle.write(text)
                handle.flush()
                os.fsync(handle.fileno())
            os.replace(temporary, self.path)
            _fsync_folder(folder)
        except OSError as err:
            with contextlib.suppress(OSError):
                temporary.unlink()
            raise OutputError(f"{self.path}: cannot write the fault memory: {reason(err)}") from err
        self._saved = changes


def _fsync_folder(folder: Path) -> None:
    # The rename is durable only once the folder's entry is on disk.
    descriptor = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)


def _parse(text: str) -> dict[str, FaultEntry]:
    document: Any = json.loads(text)
    if not isinstance(document, dict) or document.get("format") != FORMAT:
        raise ValueError(f"expected {{\"format\": {FORMAT!r}, ...}}")
    entries: dict[str, FaultEntry] = {}
    for item in document["faults"]:
        entry = FaultEntry(
            fault=str(item["fault"]), count=int(item["count"]), first_s=float(item["first_s"]),
            last_s=float(item["last_s"]), first_state=str(item["first_state"]),
            last_state=str(item["last_state"]), active=bool(item["active"]))
        if entry.count < 1:
            raise ValueError(f"{entry.fault}: count {entry.count} < 1")
        entries[entry.fault] = entry
    return entries


class FaultWriter:
    """Saves a :class:`FaultStore` from its own thread when it changed, at most once per
    ``min_interval_s``; :meth:`stop` saves what is left. Write errors are kept in
    :attr:`errors` (the service logs them); the thread never dies of one."""

    def __init__(self, store: FaultStore, min_interval_s: float = 1.0) -> None:
        self.store = store
        self.min_interval_s = min_interval_s
        self.errors: list[str] = []
        self.writes = 0
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="fault-writer", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def poke(self) -> None:
        """Something changed (cheap; called from the cycle)."""
        self._wake.set()

    def _save(self) -> None:
        try:
            self.store.save()
            self.writes += 1
        except OutputError as err:
            self.errors.append(str(err))

    def _loop(self) -> None:
        while not self._stop.is_set():
            self._wake.wait()
            self._wake.clear()
            if self.store.dirty:
                self._save()
            self._stop.wait(self.min_interval_s)  # rate limit: coalesce a burst

    def stop(self) -> None:
        """End the thread and save any change still pending."""
        self._stop.set()
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join(5.0)
        if self.store.dirty:
            self._save()
