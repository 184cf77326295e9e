"""The replay's parts from a configuration: the cycle's parts (:mod:`cps_controller.cycle.parts`)
plus what an offline re-run adds (the contract's IDs by group, decoders for recorded outputs).

Set-up only (raises ConfigError/ContractError/ValveMapError from the parts it builds).
"""

from __future__ import annotations

from cps_controller.config import CpsConfig
from cps_controller.cycle.parts import build_cycle_parts
from cps_controller.replay.offline import ReplayParts


def build_parts(cfg: CpsConfig) -> ReplayParts:
    """A fresh controller, input port and output port for one replay of ``cfg``."""
    cycle = build_cycle_parts(cfg)
    contract = cycle.contract
    input_port = cycle.input_port
    ids: dict[int, tuple[str, str]] = {}
    for group in contract.groups:
        codec = contract.message(group)
        ids[int(codec.frame_id)] = (str(group), str(codec.name))

    def counters() -> dict[str, int]:
        raw = input_port.counters.as_dict()
        return {str(k): int(v) for k, v in raw.items() if int(v) and not k.startswith("accepted")}

    return ReplayParts(
        period_s=cycle.period.s,
        status_period_s=cycle.status_period.s,
        controller=cycle.controller,
        input_port=input_port,
        output_port=cycle.output_port,
        ids=ids,
        receiver=contract.receiver,
        port_counters=counters,
        cfg=cfg,
        contract=contract,
    )
