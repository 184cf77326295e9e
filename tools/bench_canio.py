#!/usr/bin/env python3
"""Benchmark the precompiled CAN codec against cantools, side by side; prints JSON.

    .venv/bin/python tools/bench_canio.py [--frames N] [--repeats R]

Per group: ``encode`` (FrameSender.frame -> can.Message with counter and CRC),
``encode_payload`` (bytes only), ``decode_check`` (FrameReceiver.accept: DLC, CRC, counter,
decode, range), and the cantools baseline (``encode`` strict and non-strict, ``decode``;
cantools does no E2E). Figures are the best (minimum) over repeats of the mean per frame, in
us: on a noisy shared VM the minimum is the repeatable figure, and ratios matter more than
absolutes.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from typing import Any

from cps_controller.canio.contract import Contract, default_dbc_path

VALUES: dict[str, dict[str, float]] = {
    "chamber": {"pressure_a": 123.45, "pressure_b": 45.6, "status_a": 0, "status_b": 0},
    "currents": {"current_pa": 1234.0, "current_at": 0.0, "current_pb": 2500.0,
                 "current_bt": 0.0},
    "status": {"state": 3, "fault_flags": 0x41, "load_force": -12.5, "metering": 0.37,
               "overruns": 2},
}


def _per_call_us(fn: Callable[[int], None], frames: int, repeats: int) -> float:
    samples = []
    for _ in range(repeats):
        start = time.perf_counter_ns()
        fn(frames)
        samples.append((time.perf_counter_ns() - start) / frames / 1000.0)
    return round(min(samples), 3)


def bench_group(contract: Contract, group: str, frames: int, repeats: int) -> dict[str, Any]:
    values = VALUES[group]
    sender = contract.sender(group)
    codec = contract.message(group)
    message = contract.database.get_message_by_name(codec.name)
    by_signal = {contract.binding(role).signal.name: v for role, v in values.items()}
    by_signal.update({codec.crc_signal or "CRC": 0, codec.counter_signal or "AliveCounter": 0})
    msgs = [sender.frame(values, 0.0) for _ in range(frames)]
    payload = bytes(msgs[0].data)

    def encode(n: int) -> None:
        frame = sender.frame
        for _ in range(n):
            frame(values, 0.0)

    def encode_payload(n: int) -> None:
        pay = sender.payload
        for _ in range(n):
            pay(values)

    def decode_check(n: int) -> None:
        receiver = contract.receiver(group)
        accept = receiver.accept
        period = 0.0015
        for i in range(n):
            accept(msgs[i], i * period)

    def cantools_encode_strict(n: int) -> None:
        enc = message.encode
        for _ in range(n):
            enc(by_signal, strict=True)

    def cantools_encode(n: int) -> None:
        enc = message.encode
        for _ in range(n):
            enc(by_signal, strict=False)

    def cantools_decode(n: int) -> None:
        dec = message.decode
        for _ in range(n):
            dec(payload, decode_choices=False)

    timings = {
        "encode_us": _per_call_us(encode, frames, repeats),
        "encode_payload_us": _per_call_us(encode_payload, frames, repeats),
        "decode_check_us": _per_call_us(decode_check, frames, repeats),
        "cantools_encode_strict_us": _per_call_us(cantools_encode_strict, frames, repeats),
        "cantools_encode_us": _per_call_us(cantools_encode, frames, repeats),
        "cantools_decode_us": _per_call_us(cantools_decode, frames, repeats),
    }
    return {
        "message": codec.name,
        **timings,
        "speedup_encode_vs_cantools_strict": round(
            timings["cantools_encode_strict_us"] / timings["encode_payload_us"], 2),
        "speedup_decode_vs_cantools": round(
            timings["cantools_decode_us"] / timings["decode_check_us"], 2),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20_000)
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    contract = Contract.from_dbc_path(default_dbc_path())
    report = {
        "frames": args.frames,
        "repeats": args.repeats,
        "groups": {g: bench_group(contract, g, args.frames, args.repeats) for g in VALUES},
    }
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
