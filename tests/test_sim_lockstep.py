"""The lockstep loop's bookkeeping: every frame put on the virtual bus is received in its cycle."""

from __future__ import annotations

import pytest

from cps_controller.sim.lockstep import Lockstep
from cps_controller.sim.runs import load_run


@pytest.mark.parametrize(
    "faults", [(), ("drop:chamber@0.05+0.02",), ("send_error:currents@0.06",)]
)
def test_no_frame_is_left_in_either_queue(faults: tuple[str, ...]) -> None:
    """After each cycle both endpoints' queues are empty, with and without bus faults."""
    scenario, cfg = load_run("compressive", ["scenario.duration_s=0.15"])
    run = Lockstep(scenario, cfg, faults=faults, record_series=False)
    try:
        for _ in range(run.n_cycles):
            run.step()
            assert run._ctrl_bus.recv(0) is None
            assert run._machine_bus.recv(0) is None
        assert run.in_port.counters.accepted["chamber"] > 0
        assert run.machine.node.counters.currents_accepted > 0
    finally:
        run.close()
