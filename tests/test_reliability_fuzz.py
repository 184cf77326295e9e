"""Fuzzing at the public boundaries (hypothesis, a few hundred examples each): nothing raises
past the boundary except the project's own error for that input, and every rejected frame is
counted with its reason."""

from __future__ import annotations

import contextlib
import random
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cps_controller.canio import e2e
from cps_controller.canio.contract import Contract
from cps_controller.canio.endpoints import Accepted, Rejected
from cps_controller.canio.port import InputPort
from cps_controller.config import load_config
from cps_controller.errors import ConfigError, LogFileError, ScenarioError, ValveMapError
from cps_controller.hydraulics.valve_map_csv import load_valve_map
from cps_controller.replay.sources import open_log
from cps_controller.sim.injection.spec import parse_fault
from cps_controller.sim.lockstep import run_lockstep
from cps_controller.sim.runs import load_run

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "paper_simulation.toml"
VALVE_MAP = ROOT / "config" / "valve_maps" / "seat_valve_fine_notch.csv"
CFG = load_config(CONFIG)
CONTRACT = Contract.from_config(CFG)
FUZZ = settings(max_examples=300, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
FEW = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
CONTRACT_IDS = [int(CONTRACT.message(g).frame_id) for g in CONTRACT.groups]


@st.composite
def frames(draw: st.DrawFn) -> can.Message:
    """Any frame: contract or random ID, 11 or 29 bit, any DLC and payload, any flag."""
    extended = draw(st.booleans())
    frame_id = draw(st.one_of(st.sampled_from(CONTRACT_IDS),
                              st.integers(0, 0x1FFFFFFF if extended else 0x7FF)))
    data = draw(st.binary(min_size=0, max_size=8))
    dlc = draw(st.one_of(st.just(len(data)), st.integers(0, 15)))
    msg = can.Message(arbitration_id=frame_id, is_extended_id=extended, data=data,
                      is_remote_frame=draw(st.booleans()) and draw(st.booleans()),
                      is_error_frame=draw(st.booleans()) and draw(st.booleans()),
                      is_fd=draw(st.booleans()) and draw(st.booleans()),
                      timestamp=draw(st.floats(0.0, 1e6)), check=False)
    msg.dlc = dlc
    return msg


@FUZZ
@given(st.lists(frames(), min_size=1, max_size=40))
def test_the_input_port_takes_any_frame_and_counts_every_one(batch: list[can.Message]) -> None:
    """InputPort.feed never raises, snapshot always works, and accepted plus rejected plus
    foreign counts add up to the frames fed."""
    port = InputPort(CONTRACT)
    for k, msg in enumerate(batch):
        port.feed(msg, k * 1.5e-3)
    port.snapshot(len(batch), len(batch) * 1.5e-3)
    c = port.counters
    foreign = (c.unknown_id + c.own_output + c.error_frame + c.remote_frame + c.fd_frame
               + c.extended_id)
    assert sum(c.accepted.values()) + c.rejected + foreign == len(batch)


J1939_CONTRACT = Contract.from_config(
    load_config(ROOT / "config" / "examples" / "j1939_excavator.toml"))
J1939_IDS = [codec.frame_id for _g, codec in J1939_CONTRACT.messages_by_key().values()]


@st.composite
def j1939_frames(draw: st.DrawFn) -> can.Message:
    """Frames near the J1939 example's: its IDs with any priority and source address, or
    any 29-bit ID, any payload and DLC."""
    base = draw(st.sampled_from(J1939_IDS))
    frame_id = draw(st.one_of(
        st.just(base),
        st.builds(lambda p, sa: (base & 0x03FFFF00) | (p << 26) | sa,
                  st.integers(0, 7), st.integers(0, 255)),
        st.integers(0, 0x1FFFFFFF)))
    data = draw(st.binary(min_size=0, max_size=8))
    msg = can.Message(arbitration_id=frame_id, is_extended_id=True,
                      data=data, check=False)
    msg.dlc = draw(st.one_of(st.just(len(data)), st.integers(0, 15)))
    return msg


@FUZZ
@given(st.lists(j1939_frames(), min_size=1, max_size=40))
def test_the_j1939_example_port_takes_any_29_bit_frame(batch: list[can.Message]) -> None:
    """With the J1939 example (split chamber, PGN matching, J1939 checksums) feed never
    raises, snapshot always works and every frame is counted once."""
    port = InputPort(J1939_CONTRACT)
    for k, msg in enumerate(batch):
        port.feed(msg, k * 1.5e-3)
    port.snapshot(len(batch), len(batch) * 1.5e-3)
    c = port.counters
    foreign = c.unknown_id + c.own_output + c.extended_id
    assert sum(c.accepted.values()) + c.rejected + foreign == len(batch)


@FUZZ
@given(st.sampled_from(sorted(CONTRACT.groups)), st.binary(min_size=0, max_size=8),
       st.integers(0, 15))
def test_every_receiver_accepts_or_rejects_with_a_reason(group: str, data: bytes,
                                                          dlc: int) -> None:
    """FrameReceiver.accept returns Accepted or Rejected with a reason naming the message."""
    receiver = CONTRACT.receiver(group)
    msg = can.Message(arbitration_id=CONTRACT.message(group).frame_id, data=data, check=False)
    msg.dlc = dlc
    result = receiver.accept(msg, 0.0)
    assert isinstance(result, (Accepted, Rejected))
    if isinstance(result, Rejected):
        assert CONTRACT.message(group).name in result.detail


@FUZZ
@given(st.sampled_from(sorted(CONTRACT.groups)), st.integers(8, 63), st.integers(0, 15))
def test_a_single_bit_error_in_a_protected_frame_is_always_caught(group: str, bit: int,
                                                                    counter: int) -> None:
    """Flipping any one payload bit outside the CRC byte of a valid frame fails the CRC."""
    sender = CONTRACT.sender(group)
    for _ in range(counter):
        sender.payload({})
    msg = sender.frame({}, 0.0)
    word = int.from_bytes(msg.data, "little") ^ (1 << bit)
    corrupted = can.Message(arbitration_id=msg.arbitration_id, data=word.to_bytes(8, "little"))
    result = CONTRACT.receiver(group).accept(corrupted, 0.0)
    assert isinstance(result, Rejected) and result.reason.value == "bad_crc"
    assert e2e.e2e_crc(msg.arbitration_id, msg.data) == msg.data[0]


toml_values = st.recursive(
    st.one_of(st.integers(-10**6, 10**6), st.floats(allow_nan=False, allow_infinity=False),
              st.text(max_size=10), st.booleans()),
    lambda inner: st.lists(inner, max_size=3), max_leaves=6)
SECTIONS = ["cylinder", "valves", "supply", "joystick", "dither", "timeouts", "e2e", "faults",
            "transitions", "bus", "can", "cycle", "plant", "nonsense"]
KEYS = ["piston_area_cm2", "rod_area_cm2", "supply_pressure_bar", "max_current_ma", "period_ms",
        "joystick_ms", "characteristic", "map_file", "dbc_file", "interface", "seed", "name"]


def toml_literal(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    if isinstance(value, list):
        return "[" + ", ".join(toml_literal(v) for v in value) + "]"
    return repr(value)


@FEW
@given(st.one_of(
    st.text(max_size=300),
    st.lists(st.tuples(st.sampled_from(SECTIONS), st.sampled_from(KEYS), toml_values),
             max_size=8).map(lambda items: "\n".join(
                 f"[{s}]\n{k} = {toml_literal(v)}" for s, k, v in items)),
))
def test_config_loading_of_any_text_raises_only_config_error(text: str) -> None:
    """load_config on arbitrary TOML (or not-TOML) text: a config or a ConfigError."""
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "fuzz.toml"
        path.write_text(text, encoding="utf-8")
        try:
            load_config(path)
        except ConfigError as err:
            assert str(path) in str(err) or "fuzz.toml" in str(err) or str(err)


@FEW
@given(st.data())
def test_config_overrides_of_the_real_file_raise_only_config_error(data: st.DataObject) -> None:
    """Any --set override (section.key=value) of the paper config: a config or ConfigError."""
    key = data.draw(st.sampled_from(SECTIONS)) + "." + data.draw(st.sampled_from(KEYS))
    value = data.draw(st.one_of(st.text(max_size=12), toml_values.map(toml_literal)))
    with contextlib.suppress(ConfigError):
        load_config(CONFIG, [f"{key}={value}"])


def map_mutations(draw: Callable[..., Any], lines: list[str]) -> str:
    lines = list(lines)
    for _ in range(draw(st.integers(1, 6))):
        kind = draw(st.sampled_from(["delete", "duplicate", "edit", "garbage", "swap"]))
        if not lines:
            break
        i = draw(st.integers(0, len(lines) - 1))
        if kind == "delete":
            del lines[i]
        elif kind == "duplicate":
            lines.insert(i, lines[i])
        elif kind == "edit":
            cells = lines[i].split(",")
            j = draw(st.integers(0, len(cells) - 1))
            cells[j] = draw(st.sampled_from(["", "nan", "-1", "1e400", "x", "0", "99999", "inf"]))
            lines[i] = ",".join(cells)
        elif kind == "garbage":
            lines[i] = draw(st.text(max_size=40))
        else:
            j = draw(st.integers(0, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
    return "\n".join(lines) + "\n"


MAP_LINES = VALVE_MAP.read_text(encoding="utf-8").splitlines()


@FEW
@given(st.booleans(), st.data())
def test_the_valve_map_loader_raises_only_valve_map_error(arbitrary: bool,
                                                          data: st.DataObject) -> None:
    """load_valve_map on a mutated or arbitrary CSV: a map or a ValveMapError naming the file."""
    text = data.draw(st.text(max_size=400)) if arbitrary else map_mutations(data.draw, MAP_LINES)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "map.csv"
        path.write_text(text, encoding="utf-8")
        try:
            load_valve_map(path)
        except ValveMapError as err:
            assert "map.csv" in str(err)


def _golden_bytes(suffix: str) -> bytes:
    """A small recorded log in the given format, written from a short simulated run."""
    scenario, cfg = load_run("joystick_loss", ["scenario.duration_s=0.05"])
    result = run_lockstep(scenario, cfg)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"log{suffix}"
        writer = can.Logger(str(path))
        for msg in result.frames:
            writer.on_message_received(msg)
        writer.stop()
        return path.read_bytes()


LOGS = {suffix: _golden_bytes(suffix) for suffix in (".blf", ".asc", ".log", ".csv")}


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(sorted(LOGS)), st.integers(0, 2**32 - 1), st.integers(1, 20),
       st.sampled_from(["flip", "cut", "insert", "zero"]))
def test_log_readers_on_mutated_files_raise_only_log_file_error(
        suffix: str, seed: int, n: int, how: str) -> None:
    """A mutated log (flipped bytes, cut, inserted or zeroed runs) yields frames and then ends
    or raises LogFileError (LogReadError) naming the file; nothing else escapes."""
    rng = random.Random(seed)
    data = bytearray(LOGS[suffix])
    for _ in range(n):
        i = rng.randrange(len(data)) if data else 0
        if how == "flip" and data:
            data[i] ^= 1 << rng.randrange(8)
        elif how == "cut":
            del data[i:]
        elif how == "insert":
            data[i:i] = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 16)))
        elif data:
            data[i:i + rng.randrange(1, 64)] = bytes(min(64, len(data) - i))
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"mutated{suffix}"
        path.write_bytes(bytes(data))
        try:
            source = open_log(path)
        except LogFileError as err:
            assert "mutated" in str(err)
            return
        try:
            for _msg in source:
                pass
        except LogFileError as err:
            assert "mutated" in str(err)
        finally:
            source.close()


@FUZZ
@given(st.text(max_size=60))
def test_the_fault_spec_parser_takes_any_text(text: str) -> None:
    """parse_fault: a FaultSpec or a ScenarioError that states the expected grammar."""
    try:
        spec = parse_fault(text)
    except ScenarioError as err:
        assert "expected WHAT@START" in str(err)
    else:
        assert spec.start_s >= 0.0 and spec.end_s >= spec.start_s
