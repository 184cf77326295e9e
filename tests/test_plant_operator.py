"""Operators: joystick curve inversion, 10 ms frames, joystick loss, the human position loop."""

from __future__ import annotations

from pathlib import Path

from hypothesis import given
from hypothesis import strategies as st

from cps_controller.canio.contract import Contract
from cps_controller.canio.endpoints import Accepted
from cps_controller.config import JoystickConfig, load_config
from cps_controller.plant.operator import (
    PositionOperator,
    ScriptedOperator,
    deflection_for_velocity,
)

PAPER = Path(__file__).resolve().parents[1] / "config" / "paper_simulation.toml"
DT = 0.0015


def curve(j: JoystickConfig, d: float) -> float:
    """The joystick law of config.JoystickConfig (v_d from deflection), m/s."""
    if abs(d) <= j.deadband_percent:
        return 0.0
    mag = j.max_velocity_m_s * ((abs(d) - j.deadband_percent) / (100 - j.deadband_percent)) ** (
        j.curve_exponent
    )
    return mag if (d > 0) != j.invert else -mag


@given(
    st.floats(-0.25, 0.25), st.floats(0.2, 5.0), st.floats(0, 20), st.booleans()
)
def test_deflection_inverts_the_joystick_curve(v: float, exponent: float, db: float,
                                               invert: bool) -> None:
    """The deflection the operator sends maps back to the velocity it wants (within v_max)."""
    j = JoystickConfig(max_velocity_mm_s=250.0, deadband_percent=db, curve_exponent=exponent,
                       invert=invert)
    d = deflection_for_velocity(j, v)
    assert -100.0 <= d <= 100.0
    if abs(v) > 1e-3:  # tinier speeds round into the deadband edge
        assert abs(curve(j, d) - v) < 1e-6


def test_scripted_operator_sends_every_10_ms_and_drops_at_loss() -> None:
    """Called every cycle, it sends one frame per 10 ms and none after a 'drop' loss at 0.1 s."""
    cfg = load_config(PAPER)
    contract = Contract.from_config(cfg)
    op = ScriptedOperator(cfg.joystick, contract, lambda t: 0.2, loss_time_s=0.1)
    times = [k * DT for k in range(200)]
    sent = [t for t in times if op.frames(t)]
    assert len(sent) == 10 and max(sent) < 0.1
    rx = contract.receiver("joystick")
    op2 = ScriptedOperator(cfg.joystick, contract, lambda t: 0.2)
    result = rx.accept(op2.frames(0.0)[0], 0.0)
    assert isinstance(result, Accepted)
    assert abs(result.values["deflection"] - deflection_for_velocity(cfg.joystick, 0.2)) < 0.05


def test_release_sends_enable_zero() -> None:
    """After a 'release' loss the operator keeps sending, with Enable = 0 and no deflection."""
    cfg = load_config(PAPER)
    contract = Contract.from_config(cfg)
    op = ScriptedOperator(cfg.joystick, contract, lambda t: 0.2, loss_time_s=0.0,
                          loss_mode="release")
    result = contract.receiver("joystick").accept(op.frames(0.0)[0], 0.0)
    assert isinstance(result, Accepted)
    assert result.values["enable"] == 0.0 and result.values["deflection"] == 0.0


def test_position_operator_brings_an_integrator_to_the_target() -> None:
    """Closing the loop on a machine that moves at the joystick's velocity, with 0.2 s reaction
    delay, the operator settles on the target and respects the deflection limit."""
    cfg = load_config(PAPER)
    contract = Contract.from_config(cfg)
    op = PositionOperator(cfg.joystick, contract, lambda t: 0.4, reaction_delay_s=0.2,
                          gain_per_s=1.5, deflection_limit_percent=60.0)
    x, t = 0.1, 0.0
    deflections = []
    while t < 8.0:
        op.frames(t, x)
        deflections.append(op.last_deflection_percent)
        x += curve(cfg.joystick, op.last_deflection_percent) * DT
        t += DT
    assert abs(x - 0.4) < 0.005
    assert max(abs(d) for d in deflections) <= 60.0
