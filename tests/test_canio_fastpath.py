"""The hot-path codec entry points give exactly what the general ones give.

``FrameSender.frame_of`` (positional) against ``FrameSender.frame`` (mapping),
``FrameReceiver.accept(named=False)`` against ``accept``, and the invariant checker's
straight-line pass against its full rule-by-rule pass.
"""

from __future__ import annotations

import math

import can
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cps_controller.canio.contract import GROUPS, Contract
from cps_controller.canio.endpoints import Accepted, Rejected
from cps_controller.config import CpsConfig
from cps_controller.core.types import ControlState, FaultFlag, Inputs, Outputs
from cps_controller.cycle.invariants import InvariantChecker

values = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.integers(min_value=-(10**6), max_value=10**6),
)


@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_positional_frame_has_the_same_payload_as_the_mapping_frame(
    contract: Contract, data: st.DataObject
) -> None:
    """For any values (NaN, inf, out of range), frame_of sends the bytes frame sends."""
    for group, roles in GROUPS.items():
        by_map = contract.sender(group)
        by_position = contract.sender(group)
        row = [data.draw(values) for _ in roles]
        a = by_map.frame(dict(zip(roles, row, strict=True)), 1.25)
        b = by_position.frame_of(1.25, *row)
        assert bytes(a.data) == bytes(b.data), group
        assert (a.arbitration_id, a.dlc, a.timestamp, a.is_extended_id) == (
            b.arbitration_id, b.dlc, b.timestamp, b.is_extended_id)


def test_positional_frame_sanitises_non_numeric_values(contract: Contract) -> None:
    """A non-numeric value goes out as the signal's default, as with the mapping frame."""
    a = contract.sender("currents").frame({"current_pa": "x", "current_at": 5.0}, 0.0)
    b = contract.sender("currents").frame_of(0.0, "x", 5.0, math.nan, math.nan)  # type: ignore[arg-type]
    assert bytes(a.data) == bytes(b.data)


@settings(max_examples=200, deadline=None)
@given(payload=st.binary(min_size=0, max_size=9), dlc=st.integers(0, 9),
       gap_s=st.floats(0.0, 1.0))
def test_positional_acceptance_agrees_with_named_acceptance(
    contract: Contract, payload: bytes, dlc: int, gap_s: float
) -> None:
    """Same verdict, same reason and the same values (in role order) as accept()."""
    for group in GROUPS:
        frame_id = contract.message(group).frame_id
        valid = contract.sender(group).frame_of(0.0, *[1.0] * len(GROUPS[group]))
        broken = can.Message(arbitration_id=frame_id, is_extended_id=False, dlc=dlc,
                             data=payload)
        receivers = [contract.receiver(group) for _ in range(2)]
        for index, msg in enumerate((valid, broken)):
            t = index * gap_s
            general = receivers[0].accept(msg, t)
            as_tuple = receivers[1].accept(msg, t, named=False)
            if isinstance(general, Accepted):
                assert type(as_tuple) is tuple
                assert dict(zip(GROUPS[group], as_tuple, strict=True)) == general.values
            else:
                assert isinstance(as_tuple, Rejected)
                assert as_tuple == general


currents = st.one_of(st.just(0.0), st.just(1600.0), st.floats(-10.0, 1700.0),
                     st.just(math.nan))


# cfg is frozen: sharing it between examples is safe.
@settings(max_examples=300, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(rows=st.lists(st.tuples(currents, currents, currents, currents,
                               st.sampled_from(list(ControlState)), st.booleans(),
                               st.booleans(), st.floats(-120.0, 120.0),
                               st.floats(0.0, 0.2)), min_size=1, max_size=30))
def test_invariant_fast_pass_reports_what_the_full_pass_reports(
    cfg: CpsConfig, rows: list[tuple[float, float, float, float, ControlState, bool, bool,
                                     float, float]]
) -> None:
    """Over any sequence of cycles, check() and the rule-by-rule pass count the same."""
    fast = InvariantChecker(cfg)
    full = InvariantChecker(cfg)
    for cycle, (pa, at, pb, bt, state, crossover, enable, deflection, age) in enumerate(rows):
        outputs = Outputs(pa, at, pb, bt, state,
                          int(FaultFlag.CROSSOVER) if crossover else 0)
        inputs = Inputs(cycle, cycle * 0.0015, deflection_percent=deflection, enable=enable,
                        joystick_age_s=age)
        assert fast.check(cycle, inputs, outputs) == full._check_full(cycle, inputs, outputs)
    assert fast.by_rule == full.by_rule
    assert fast.examples == full.examples
