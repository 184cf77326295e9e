"""The plant as a CAN node: valve drivers, E2E, timeouts, sensor frames, noise and faults."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import can
import pytest

from cps_controller.canio.contract import Contract
from cps_controller.canio.endpoints import Accepted
from cps_controller.config import CpsConfig, load_config
from cps_controller.errors import ConfigError
from cps_controller.hydraulics.valve_map import IdealValve
from cps_controller.plant.model import Plant
from cps_controller.plant.node import PlantNode, ScriptedSensorFault
from cps_controller.plant.params import plant_params
from cps_controller.sim.scenario import SensorFaultEvent

PAPER = Path(__file__).resolve().parents[1] / "config" / "paper_simulation.toml"
DT = 0.0015


def setup(
    overrides: list[str] | None = None, faults: Sequence[ScriptedSensorFault] | None = None
) -> tuple[CpsConfig, Contract, PlantNode]:
    cfg = load_config(PAPER, overrides or [])
    v = cfg.valves
    ch = IdealValve(
        v.nominal_flow_m3_s, v.nominal_pressure_drop_pa, v.opening_current_ma, v.max_current_ma
    )
    contract = Contract.from_config(cfg)
    plant = Plant(plant_params(cfg), ch, position_m=0.2)
    node = PlantNode(cfg, contract, plant, cfg.cycle.period.s, sensor_faults=faults or ())
    return cfg, contract, node


def decode(contract: Contract, group: str, msg: can.Message) -> dict[str, float]:
    result = contract.receiver(group).accept(msg, 0.0)
    assert isinstance(result, Accepted), result
    return result.values


def test_chamber_and_position_every_cycle_supply_every_10_ms() -> None:
    """Over 30 ms (20 cycles) the node sends 20 chamber, 20 position and 3 supply frames."""
    _, contract, node = setup()
    ids: list[int] = []
    for k in range(20):
        ids += [m.arbitration_id for m in node.cycle(k * DT)]
    assert ids.count(contract.message("chamber").frame_id) == 20
    assert ids.count(contract.message("position").frame_id) == 20
    assert ids.count(contract.message("supply").frame_id) == 3


def test_valid_currents_frame_drives_the_valves() -> None:
    """An accepted CPS_ValveCurrents frame is what the drivers apply."""
    _, contract, node = setup()
    tx = contract.sender("currents")
    node.on_frame(tx.frame({"current_pa": 900, "current_at": 0, "current_pb": 1600,
                            "current_bt": 0}, 0.0), 0.0)
    assert node.currents_at(0.0) == (900.0, 0.0, 1600.0, 0.0)
    node.advance(0.0)
    assert node.driver_currents_ma == (900.0, 0.0, 1600.0, 0.0)


def test_drivers_de_energise_after_the_driver_timeout() -> None:
    """Without a valid frame for longer than driver_timeout_ms, every valve gets 0 mA."""
    cfg, contract, node = setup()
    assert cfg.plant is not None
    tx = contract.sender("currents")
    node.on_frame(tx.frame({"current_pa": 900, "current_at": 0, "current_pb": 1600,
                            "current_bt": 0}, 0.0), 0.0)
    timeout_s = cfg.plant.driver_timeout_ms * 1e-3
    assert node.currents_at(timeout_s - DT) == (900.0, 0.0, 1600.0, 0.0)
    assert node.currents_at(timeout_s + DT) == (0.0, 0.0, 0.0, 0.0)


def test_frame_with_bad_crc_is_ignored_and_counted() -> None:
    """A currents frame whose CRC fails does not change the drivers' command."""
    _, contract, node = setup()
    tx = contract.sender("currents")
    good = tx.frame({"current_pa": 900, "current_at": 0, "current_pb": 0, "current_bt": 0}, 0.0)
    node.on_frame(good, 0.0)
    bad = tx.frame({"current_pa": 1500, "current_at": 0, "current_pb": 0, "current_bt": 0}, DT)
    bad.data[0] ^= 0x5A
    node.on_frame(bad, DT)
    assert node.currents_at(DT)[0] == 900.0
    assert node.counters.currents_rejected == 1
    assert node.counters.rejected_by_reason == {"bad_crc": 1}


def test_sensor_noise_is_deterministic_for_a_seed_and_offset_is_applied() -> None:
    """Two nodes with the same seed send identical noisy pressures; the offset shifts them."""
    over = ["plant.sensor_noise_bar=0.5", "plant.sensor_offset_bar=2.0", "plant.seed=7"]
    runs = []
    for _ in range(2):
        _, contract, node = setup(over)
        chamber_id = contract.message("chamber").frame_id
        runs.append([bytes(m.data) for k in range(50) for m in node.cycle(k * DT)
                     if m.arbitration_id == chamber_id])
    assert runs[0] == runs[1]
    _, contract, node = setup(["plant.sensor_offset_bar=2.0"])
    values = decode(contract, "chamber", node.sense(0.0)[0])
    assert abs(values["pressure_a"] - (node.plant.pressure_a_pa / 1e5 + 2.0)) < 0.05


def test_sensor_fault_modes_error_stuck_and_out_of_range() -> None:
    """After its time a fault sets status error (A), freezes the reading (B stuck)."""
    faults = [
        SensorFaultEvent(kind="sensor_fault", t_s=0.003, chamber="a", mode="error"),
        SensorFaultEvent(kind="sensor_fault", t_s=0.003, chamber="b", mode="stuck"),
    ]
    _, contract, node = setup(faults=faults)
    tx = contract.sender("currents")
    chamber: list[dict[str, float]] = []
    for k in range(40):
        t = k * DT
        node.on_frame(tx.frame({"current_pa": 0, "current_at": 1600, "current_pb": 1600,
                                "current_bt": 0}, t), t)
        chamber.append(decode(contract, "chamber", node.cycle(t)[0]))
    assert chamber[0]["status_a"] == 0 and chamber[-1]["status_a"] == 1
    assert chamber[2]["pressure_b"] == chamber[-1]["pressure_b"]
    assert abs(node.plant.pressure_b_pa / 1e5 - chamber[-1]["pressure_b"]) > 1.0
    _, contract, node = setup(
        faults=[SensorFaultEvent(kind="sensor_fault", t_s=0.0, chamber="a", mode="out_of_range")]
    )
    assert decode(contract, "chamber", node.sense(0.0)[0])["pressure_a"] == 500.0


def test_error_remote_and_fd_frames_with_the_currents_id_are_not_commands() -> None:
    """An error, remote or FD frame carrying the currents ID and a valid payload is ignored."""
    _, contract, node = setup()
    tx = contract.sender("currents")
    for k, kind in enumerate(("is_error_frame", "is_remote_frame", "is_fd")):
        msg = tx.frame({"current_pa": 1500, "current_at": 0, "current_pb": 1500,
                        "current_bt": 0}, k * DT)
        setattr(msg, kind, True)
        node.on_frame(msg, k * DT)
    assert node.currents_at(2 * DT) == (0.0, 0.0, 0.0, 0.0)
    assert node.counters.currents_accepted == 0


def test_the_node_integrates_the_period_it_is_given() -> None:
    """Each advance() integrates the builder's period, not one the node reads itself."""
    cfg = load_config(PAPER)
    v = cfg.valves
    ch = IdealValve(
        v.nominal_flow_m3_s, v.nominal_pressure_drop_pa, v.opening_current_ma, v.max_current_ma
    )
    contract = Contract.from_config(cfg)
    node = PlantNode(cfg, contract, Plant(plant_params(cfg), ch, position_m=0.2), 0.003)
    node.advance(0.0)
    node.advance(0.003)
    assert node.plant.time_s == 0.006
    with pytest.raises(ConfigError, match=r"plant node period 0\.0 s: expected > 0"):
        PlantNode(cfg, contract, Plant(plant_params(cfg), ch, position_m=0.2), 0.0)


# A sensor fault of the plain shape the node asks for (no scenario model).
class ChamberFault(NamedTuple):
    t_s: float
    chamber: str
    mode: str
    value_bar: float


def test_sensor_faults_need_only_their_shape() -> None:
    """Any object with t_s, chamber, mode and value_bar scripts a transducer fault."""
    fault = ChamberFault(0.0, "b", "out_of_range", 321.0)
    _, contract, node = setup(faults=[fault])
    values = decode(contract, "chamber", node.sense(0.0)[0])
    assert values["pressure_b"] == 321.0 and values["status_a"] == 0
