"""Straight-line encode/decode functions generated once per group at start-up.

A loop over per-signal tuples costs about as much as cantools itself; unrolled code with the
shifts, masks, limits and scales written in as literals costs a fraction. Like
``collections.namedtuple`` and ``dataclasses``, the source is generated and ``exec``'d once; it
is kept on the result (``source``) so it can be read and tested. Only numbers and identifiers
chosen here enter the source (role names go in as ``repr`` string literals).

Equality with cantools: encode computes ``round((value - offset) / scale)`` (offset 0 and scale
1 are left out, which does not change the result) and decode ``raw * scale + offset``, the same
arithmetic cantools uses; a hypothesis test compares the two.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from cps_controller.canio.codec import SignalCodec

Encoder = Callable[[Mapping[str, float]], int]
Decoder = Callable[[int, int], "dict[str, float] | int"]


@dataclass(frozen=True, slots=True)
class Compiled:
    """A generated function and its source text."""

    function: Callable[..., Any]
    source: str


def _literal(value: float) -> str:
    # repr round-trips a float exactly; parentheses keep negative literals safe in expressions.
    return f"({value!r})"


def _to_raw_expression(sig: SignalCodec) -> str:
    expression = "v"
    if sig.offset != 0.0:
        expression = f"(v - {_literal(sig.offset)})"
    if sig.scale != 1.0:
        expression = f"{expression} / {_literal(sig.scale)}"
    return f"round({expression})"


def _to_physical_expression(name: str, sig: SignalCodec) -> str:
    expression = f"{name} * {_literal(sig.scale)}"
    if sig.offset != 0.0:
        expression += f" + {_literal(sig.offset)}"
    return expression


def _mask_needed(sig: SignalCodec) -> bool:
    # The raw values the encoder can reach (of the clamped range's ends and of the default:
    # round((v - offset) / scale) is monotonic in v, and is the generated expression's value
    # also where it leaves out offset 0 or scale 1) all within 0..mask: the mask changes
    # nothing, and leaving it out saves an int object per signal and frame.
    raws = [round((v - sig.offset) / sig.scale)
            for v in (sig.low, sig.high, sig.to_physical(sig.raw_default))]
    return min(raws) < 0 or max(raws) > sig.mask


def _encoder_body(
    roles: Sequence[tuple[str, SignalCodec]], fixed_little: int, fixed_big: int, length: int,
    fetch: Callable[[int, str, str], str],
) -> list[str]:
    # ``fetch(index, role, default)`` is the expression that yields one role's value.
    has_big = fixed_big != 0 or any(not sig.little_endian for _, sig in roles)
    lines = [f"    little = {fixed_little}"]
    if has_big:
        lines.append(f"    big = {fixed_big}")
    for index, (role, sig) in enumerate(roles):
        default = _literal(sig.to_physical(sig.raw_default))
        low, high = _literal(sig.low), _literal(sig.high)
        target = "little" if sig.little_endian else "big"
        raw = _to_raw_expression(sig)
        lines += [
            f"    v = {fetch(index, role, default)}",
            "    if v != v:",
            f"        v = {default}",
            f"    elif v < {low}:",
            f"        v = {low}",
            f"    elif v > {high}:",
            f"        v = {high}",
            f"    {target} |= ({raw} & {sig.mask}) << {sig.shift}" if _mask_needed(sig)
            else f"    {target} |= {raw} << {sig.shift}",
        ]
    if has_big:
        lines.append(f"    little |= int.from_bytes(big.to_bytes({length}, 'big'), 'little')")
    lines.append("    return little")
    return lines


def compile_encoder(
    roles: Sequence[tuple[str, SignalCodec]], fixed_little: int, fixed_big: int, length: int
) -> Compiled:
    """``encode(values) -> int``: the payload (little-endian integer) without counter and CRC.

    Each role's value is taken from ``values`` (missing or NaN -> the signal's default),
    clamped to the signal's physical range and rounded to raw. A non-numeric value raises
    TypeError; the caller falls back to a sanitising path.
    """
    lines = ["def encode(values):", "    get = values.get"]
    lines += _encoder_body(roles, fixed_little, fixed_big, length,
                           lambda _index, role, default: f"get({role!r}, {default})")
    return _build("encode", lines)


def compile_positional_encoder(
    roles: Sequence[tuple[str, SignalCodec]], fixed_little: int, fixed_big: int, length: int
) -> Compiled:
    """``encode(v0, v1, ...) -> int``: as :func:`compile_encoder`, values in ``roles`` order.

    Same arithmetic, clamping and NaN rule as the mapping encoder (so the same payload for the
    same values); no dictionary is built or searched per frame.
    """
    params = ", ".join(f"v{index}" for index in range(len(roles)))
    lines = [f"def encode({params}):"]
    lines += _encoder_body(roles, fixed_little, fixed_big, length,
                           lambda index, _role, _default: f"v{index}")
    return _build("encode", lines)


def compile_decoder(
    roles: Sequence[tuple[str, SignalCodec]], result: str = "dict",
    readings: Collection[int] = (),
) -> Compiled:
    """``decode(little, big) -> dict | int``: values by role, or the index of the first role
    whose raw value is outside the DBC range. ``little``/``big`` are the payload read as
    little-/big-endian integers (``big`` only matters for Motorola signals).

    ``result`` chooses what an in-range payload returns: ``"dict"`` (values by role) or
    ``"tuple"`` (values in ``roles`` order). The roles at the indices in ``readings`` are
    readings that may be invalid one by one (a J1939 message's pressures): a raw value
    outside their range decodes as NaN instead of failing the payload.
    """
    if result not in ("dict", "tuple"):
        raise ValueError(f"result = {result!r}: expected 'dict' or 'tuple'")
    lines = ["def decode(little, big):"]
    names = []
    for index, (_, sig) in enumerate(roles):
        name = f"r{index}"
        names.append(name)
        source = "little" if sig.little_endian else "big"
        bits_low = -(sig.full_range >> 1) if sig.signed else 0
        bits_high = (sig.full_range >> 1) - 1 if sig.signed else sig.full_range - 1
        checks = []
        if sig.raw_low > bits_low:
            checks.append(f"{name} < {sig.raw_low}")
        if sig.raw_high < bits_high:
            checks.append(f"{name} > {sig.raw_high}")
        lines.append(f"    {name} = ({source} >> {sig.shift}) & {sig.mask}")
        if sig.signed:
            lines += [
                f"    if {name} >= {sig.sign_threshold}:",
                f"        {name} -= {sig.full_range}",
            ]
        if checks and index in readings:
            names[-1] = f"v{index}"
            lines += [f"    if {' or '.join(checks)}:", f"        v{index} = nan",
                      "    else:", f"        v{index} = {_to_physical_expression(name, sig)}"]
        elif checks:
            lines += [f"    if {' or '.join(checks)}:", f"        return {index}"]
    physical = [name if name.startswith("v") else _to_physical_expression(name, sig)
                for (_, sig), name in zip(roles, names, strict=True)]
    if result == "tuple":
        lines.append(f"    return ({', '.join(physical)},)")
        return _build("decode", lines)
    items = ", ".join(
        f"{role!r}: {expression}"
        for (role, _), expression in zip(roles, physical, strict=True)
    )
    lines.append(f"    return {{{items}}}")
    return _build("decode", lines)


def _build(name: str, lines: list[str]) -> Compiled:
    source = "\n".join(lines) + "\n"
    namespace: dict[str, Any] = {}
    exec(compile(source, f"<cps_controller.canio.codegen {name}>", "exec"), {"nan": math.nan},
         namespace)
    return Compiled(namespace[name], source)
