"""Wire the real parts of a replay from a configuration: contract, ports, controller.

Set-up only (raises ConfigError/ContractError/ValveMapError from the parts it builds).
"""

from __future__ import annotations

from cps_controller.canio.contract import Contract
from cps_controller.canio.port import InputPort, OutputPort
from cps_controller.config import CpsConfig
from cps_controller.core.controller import Controller
from cps_controller.hydraulics.valve_map_csv import characteristic_from_config
from cps_controller.replay.offline import ReplayParts


def build_parts(cfg: CpsConfig) -> ReplayParts:
    """A fresh controller, input port and output port for one replay of ``cfg``."""
    contract = Contract.from_config(cfg)
    characteristic = characteristic_from_config(cfg)
    controller = Controller(cfg, characteristic)
    input_port = InputPort(contract, cfg)
    output_port = OutputPort(contract)
    ids: dict[int, tuple[str, str]] = {}
    for group in contract.groups:
        codec = contract.message(group)
        ids[int(codec.frame_id)] = (str(group), str(codec.name))

    def counters() -> dict[str, int]:
        raw = input_port.counters.as_dict()
        return {str(k): int(v) for k, v in raw.items() if int(v) and not k.startswith("accepted")}

    return ReplayParts(
        period_s=cfg.cycle.period_s,
        status_period_s=cfg.can.status_period_ms / 1000.0,
        controller=controller,
        input_port=input_port,
        output_port=output_port,
        ids=ids,
        receiver=contract.receiver,
        port_counters=counters,
        cfg=cfg,
        contract=contract,
    )
