"""Wire the real parts of a replay from a configuration: contract, ports, controller.

Set-up only (raises ConfigError/ContractError/ValveMapError from the parts it builds).
"""

from __future__ import annotations

import importlib
from typing import Any

from cps_controller.config import CpsConfig
from cps_controller.errors import CpsError
from cps_controller.replay.offline import ReplayParts


def _module(name: str) -> Any:
    try:
        return importlib.import_module(name)
    except ImportError as err:  # a part not in this tree yet
        raise CpsError(f"replay needs {name}, which cannot be imported: {err}") from err


def build_parts(cfg: CpsConfig) -> ReplayParts:
    """A fresh controller, input port and output port for one replay of ``cfg``."""
    contract_mod = _module("cps_controller.canio.contract")
    port_mod = _module("cps_controller.canio.port")
    core_mod = _module("cps_controller.core")
    valvemap_io = _module("cps_controller.valvemap_io")
    contract = contract_mod.Contract.from_config(cfg)
    characteristic = valvemap_io.characteristic_from_config(cfg)
    controller = core_mod.Controller(cfg, characteristic)
    input_port = port_mod.InputPort(contract, cfg)
    output_port = port_mod.OutputPort(contract)
    ids: dict[int, tuple[str, str]] = {}
    for group in contract.groups:
        codec = contract.message(group)
        ids[int(codec.frame_id)] = (str(group), str(codec.name))

    def counters() -> dict[str, int]:
        raw = input_port.counters.as_dict()
        return {str(k): int(v) for k, v in raw.items() if int(v) and k != "accepted"}

    return ReplayParts(
        period_s=cfg.cycle.period_s,
        status_period_s=cfg.can.status_period_ms / 1000.0,
        controller=controller,
        input_port=input_port,
        output_port=output_port,
        ids=ids,
        receiver=contract.receiver,
        port_counters=counters,
    )
