"""Validation errors that point at the fix: who set the value, where in the file, what was meant.

A pydantic error names a field path (``valves.max_current_ma``). The user needs more:

* *who* set it: the file, or a ``--set`` override (then the override is named, not the file:
  the file is fine), or a scenario file's ``overrides`` list;
* *where* in the file: the line of the key (TOML readers give no positions, so
  :func:`toml_line_of` finds it by the file's table headers and keys);
* *what was meant*: for an unknown key, the nearest valid keys at that level
  (:func:`suggestions`, by ``difflib``), so ``valve.max_current_ma`` says "did you mean valves?".

Set-up only; nothing here runs in a cycle.
"""

from __future__ import annotations

import difflib
import re
import types
import typing
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from pydantic import BaseModel, ValidationError

_HEADER = re.compile(r"^\s*\[\[?\s*([^\]]+?)\s*\]\]?\s*(?:#.*)?$")
_KEY = re.compile(r"^\s*([A-Za-z0-9_.\"' -]+?)\s*=")


@dataclass(frozen=True, slots=True)
class Override:
    """One ``key.path=value`` override and where it was given (``--set`` or a file's list)."""

    text: str
    origin: str = "--set"

    @property
    def path(self) -> tuple[str, ...]:
        key = self.text.partition("=")[0].strip()
        return tuple(part.strip() for part in key.split("."))

    def describe(self) -> str:
        return f"{self.origin} {self.text}" if self.origin == "--set" else (
            f"{self.origin}: {self.text!r}")


def as_overrides(items: Sequence[str | Override] | None) -> list[Override]:
    """Plain strings are command-line ``--set`` overrides."""
    return [item if isinstance(item, Override) else Override(item) for item in items or ()]


def _key_parts(text: str) -> tuple[str, ...]:
    return tuple(part.strip().strip("\"'") for part in text.split("."))


def toml_line_of(text: str, path: Sequence[str]) -> int | None:
    """The 1-based line where ``path`` (keys from the top) is set in the TOML ``text``, or the
    header line of the table ``path`` names; None if it cannot be found."""
    want = tuple(str(p) for p in path)
    table: tuple[str, ...] = ()
    for number, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        header = _HEADER.match(line)
        if header:
            table = _key_parts(header.group(1))
            if table == want:
                return number
            continue
        key = _KEY.match(line)
        if key:
            full = table + _key_parts(key.group(1))
            if full == want or (len(full) > len(want) and full[:len(want)] == want):
                return number
    return None


def _model_of(annotation: Any) -> type[BaseModel] | None:
    """The model class in an annotation (``X``, ``X | None``, ``Optional[X]``), if any."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    if isinstance(annotation, types.UnionType) or typing.get_origin(annotation) is typing.Union:
        for arg in typing.get_args(annotation):
            found = _model_of(arg)
            if found is not None:
                return found
    return None


def fields_at(model: type[BaseModel], path: Sequence[str | int]) -> list[str] | None:
    """The field names of the model reached by ``path`` (a section), None past a leaf."""
    current: type[BaseModel] | None = model
    for part in path:
        if current is None:
            return None
        field = current.model_fields.get(str(part))
        if field is None:
            return None
        current = _model_of(field.annotation)
    if current is None:
        return None
    return [name for name, info in current.model_fields.items() if not info.exclude]


def suggestions(model: type[BaseModel], loc: Sequence[str | int]) -> list[str]:
    """Valid keys near the unknown last key of ``loc`` (at most three, closest first)."""
    names = fields_at(model, loc[:-1])
    if not names or not loc:
        return []
    return difflib.get_close_matches(str(loc[-1]), names, n=3, cutoff=0.5)


def _blamed(loc: tuple[str, ...], message: str,
            overrides: Sequence[Override]) -> Override | None:
    """The last override whose key path is ``loc``, inside it or contains it; for a check
    across sections (no ``loc``), the last override whose key the message names."""
    for override in reversed(overrides):
        path = override.path
        n = min(len(path), len(loc))
        if n and path[:n] == loc[:n]:
            return override
        if not loc and ".".join(path) in message:
            return override
    return None


def describe_validation_error(source: str, err: ValidationError, model: type[BaseModel], *,
                              overrides: Sequence[Override] = (), text: str | None = None
                              ) -> str:
    """One line per problem: ``WHERE: field.path = value: what was expected[; did you mean]``.

    WHERE is the override that set the value if one did, else ``source`` with the line of the
    key in ``text`` (the file's text) when it can be found.
    """
    lines = []
    for item in err.errors():
        loc = tuple(str(p) for p in item["loc"])
        field = ".".join(loc) or "(top level)"
        value = item.get("input")
        shown = "" if isinstance(value, dict) else f" = {value!r}"
        message = item["msg"].removeprefix("Value error, ")
        if item["type"] == "extra_forbidden":
            near = suggestions(model, loc)
            message = f"unknown key {loc[-1]!r}" if loc else message
            if near:
                message += f"; did you mean {' or '.join(repr(n) for n in near)}?"
            else:
                valid = fields_at(model, loc[:-1])
                if valid:
                    message += f"; valid keys here: {', '.join(valid)}"
        override = _blamed(loc, message, overrides)
        if override is not None:
            where = override.describe()
        else:
            line = toml_line_of(text, loc) if text is not None and loc else None
            where = source if line is None else f"{source}:{line}"
        lines.append(f"{where}: {field}{shown}: {message}")
    return "\n".join(lines)
