"""The arm's input ports as one (cycle/arm_parts.py ArmInputs): the supply message, which every
axis takes, is checked, decoded and assembled once; every axis must end exactly as if its port
had been fed every frame itself, bad frames included."""

from __future__ import annotations

import can
import pytest

from cps_controller.canio.ids import frame_key
from cps_controller.config.arm import LoadedArm
from cps_controller.cycle.arm_parts import ArmParts, build_arm_parts
from cps_controller.sim.arm.lockstep import run_arm
from cps_controller.sim.arm.scenario import load_arm_scenario
from cps_controller.sim.scenario import find_scenario

CYCLES = 700


@pytest.fixture(scope="module")
def recorded() -> tuple[LoadedArm, list[list[can.Message]], int]:
    """The machine's frames of dig_cycle's first CYCLES cycles, per cycle, and the supply's
    frame key."""
    scenario = load_arm_scenario(find_scenario("dig_cycle"))
    loaded = scenario.load_arm()
    result = run_arm(scenario, build_arm_parts(loaded))
    own = result.parts.own_keys()
    per_cycle: list[list[can.Message]] = [[] for _ in range(CYCLES)]
    for msg in result.frames:
        k = round(msg.timestamp / result.period_s)
        if frame_key(msg.arbitration_id, msg.is_extended_id) not in own and k < len(per_cycle):
            per_cycle[k].append(msg)
    shared = [key for key, axes in result.parts.input_routes().items() if len(axes) > 1]
    assert len(shared) == 1  # the supply message
    return loaded, per_cycle, shared[0]


def _damaged(cycles: list[list[can.Message]], supply_id: int) -> list[list[can.Message]]:
    """The same traffic with every kind of bad frame on the supply's ID now and then."""
    out = []
    seen = 0  # supply frames so far
    for frames in cycles:
        row = list(frames)
        supply = [m for m in frames if m.arbitration_id == supply_id]
        if supply:
            seen += 1
            if seen % 7 == 1:
                bad = bytearray(supply[0].data)
                bad[0] ^= 0x5A  # the CRC byte
                row.append(can.Message(timestamp=supply[0].timestamp, arbitration_id=supply_id,
                                       data=bytes(bad), is_extended_id=False))
            if seen % 7 == 3:
                row.append(supply[0])  # the same alive counter again
            if seen % 7 == 5:
                row.append(can.Message(arbitration_id=supply_id, is_error_frame=True,
                                       is_extended_id=False))
                row.append(can.Message(arbitration_id=supply_id, is_remote_frame=True, dlc=8,
                                       is_extended_id=False))
                row.append(can.Message(arbitration_id=supply_id, data=b"\x00" * 3,
                                       is_extended_id=False))  # wrong DLC
                row.append(can.Message(arbitration_id=supply_id, data=b"\x00" * 8,
                                       is_fd=True, is_extended_id=False))
        out.append(row)
    return out


def _run(parts: ArmParts, cycles: list[list[can.Message]], shared: bool) -> list[str]:
    """Per cycle, every axis's inputs and port counters (repr: NaN-equal, float-exact)."""
    ports = [p.input_port for p in parts.axes]
    routes = parts.input_routes()
    arm_inputs = parts.input_ports() if shared else None
    seen = []
    for k, frames in enumerate(cycles):
        t = k * 1.5e-3
        for msg in frames:
            key = frame_key(msg.arbitration_id, msg.is_extended_id)
            if arm_inputs is not None:
                arm_inputs.feed(key, msg, t)
            else:
                for i in routes.get(key, ()):
                    ports[i].feed(msg, t)
        inputs = (arm_inputs.snapshot(k, t) if arm_inputs is not None
                  else [port.snapshot(k, t) for port in ports])
        seen.append(repr(inputs) + repr([port.counters.as_dict() for port in ports]))
    return seen


@pytest.mark.parametrize("damaged", [False, True], ids=["clean", "damaged"])
def test_shared_supply_is_every_port_fed_on_its_own(recorded, damaged: bool) -> None:
    loaded, cycles, supply_key = recorded
    if damaged:
        cycles = _damaged(cycles, supply_key)
    alone = _run(build_arm_parts(loaded), cycles, shared=False)
    together = _run(build_arm_parts(loaded), cycles, shared=True)
    assert len(alone) == CYCLES
    first_difference = next((k for k, (a, b) in enumerate(zip(alone, together, strict=True))
                             if a != b), None)
    assert first_difference is None, f"cycle {first_difference} differs"
    if damaged:  # the bad frames were seen and counted by every axis
        for reason in ("bad_crc", "repeated_counter", "error_frame", "remote_frame",
                       "wrong_dlc", "fd_frame"):
            assert f"'{reason}': 0" not in together[-1], reason


def test_the_axes_share_the_supply_receiver_and_assembly(recorded) -> None:
    loaded, _cycles, supply_key = recorded
    parts = build_arm_parts(loaded)
    arm_inputs = parts.input_ports()
    ports = [p.input_port for p in parts.axes]
    assert all(port.shares_supply_with(ports[0]) for port in ports[1:])
    assert arm_inputs.shared[supply_key] == tuple(ports[1:])  # checked once, for all


def test_an_unlike_receiver_is_not_shared(recorded) -> None:
    """A port whose supply receiver checks differently (another time-out) keeps its own."""
    loaded, _cycles, supply_key = recorded
    parts = build_arm_parts(loaded)
    first, second = parts.axes[0].input_port, parts.axes[1].input_port
    receiver = second._dispatch[supply_key][0]
    receiver.timeout_s *= 2
    assert not second.share_receiver(first, supply_key)
    assert not second.shares_supply_with(first)
