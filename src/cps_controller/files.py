"""Outputs that never lose or destroy data: written whole or not at all, never over an input.

* :func:`atomic_path`: write to a temporary name beside the final one, rename when complete, so
  an interrupted run never leaves a half file under the final name (and an old complete file
  stays until the new one is complete).
* :func:`refuse_input_as_output`: an output path that is an input (the same file, a hard link
  or a symlink to it) is refused before anything is opened.

Every failure is an :class:`~cps_controller.errors.OutputError` naming the path and the reason.
Set-up and teardown only.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterable, Iterator
from pathlib import Path

from cps_controller.errors import CpsError, OutputError


def reason(err: OSError) -> str:
    """An OS error's reason in words (``No space left on device``), without the path."""
    return err.strerror or str(err)


def same_file(a: Path, b: Path) -> bool:
    """Whether ``a`` and ``b`` are one file: the same path, a hard link or a symlink to it."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return Path(os.path.abspath(a)) == Path(os.path.abspath(b))


def refuse_input_as_output(output: Path, inputs: Iterable[Path], what: str = "output") -> None:
    """OutputError if ``output`` is one of ``inputs`` (as file, hard link or symlink)."""
    for source in inputs:
        if same_file(output, source):
            raise OutputError(
                f"{output}: the {what} would overwrite the input {source}; choose another path")


def make_folder(folder: Path) -> None:
    """Create ``folder`` (and parents); OutputError when it cannot be, or is a file."""
    if folder.exists() and not folder.is_dir():
        raise OutputError(f"{folder}: not a folder (a file of that name exists)")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(f"{folder}: cannot create the output folder: {reason(err)}") from err


@contextlib.contextmanager
def atomic_path(final: Path) -> Iterator[Path]:
    """A temporary path beside ``final`` to write to; renamed to ``final`` when the block ends
    normally, removed when it raises. OSError inside becomes OutputError naming ``final``."""
    if final.is_dir():
        raise OutputError(f"{final}: a folder of that name exists; cannot write the file")
    # The suffixes stay last: writers chosen by suffix (.blf, .asc.gz) see the final format.
    head, dot, tail = final.name.partition(".")
    temporary = final.with_name(f".{head}-partial-{os.getpid()}{dot}{tail}")
    try:
        yield temporary
        os.replace(temporary, final)
    except CpsError:
        # Already names the file and the reason (a writer's own error): passed on as it is.
        with contextlib.suppress(OSError):
            temporary.unlink()
        raise
    except OSError as err:
        with contextlib.suppress(OSError):
            temporary.unlink()
        raise OutputError(f"{final}: cannot write: {reason(err)}") from err
    except BaseException:
        with contextlib.suppress(OSError):
            temporary.unlink()
        raise
