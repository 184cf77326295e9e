"""The output side of the CAN edge: the core's ``Outputs`` as the frames that go on the bus.

:class:`OutputPort` encodes the four solenoid currents (every cycle) and the controller's
status (every status period, ``cycle/schedule.py``) through the contract's precompiled senders
(E2E-protected where the message has it). It lives apart from the input port
(:mod:`.port`) so that a reading passes each module once on its way through a cycle: frame ->
``InputPort`` -> the core's stages -> ``OutputPort`` -> frame.
"""

from __future__ import annotations

import math

import can

from cps_controller.canio.contract import GROUPS, Contract
from cps_controller.core.types import Outputs
from cps_controller.errors import ContractError
from cps_controller.units import KN_TO_N

__all__ = ["OutputPort", "status_codes"]


class OutputPort:
    """Encodes the core's ``Outputs`` into the currents and status frames. Never raises.

    A machine's DBC may have no status message (no status role mapped): then
    :attr:`sends_status` is False and :meth:`status_frame` gives None (nothing to send). A
    status message with some of the roles carries those.

    By default every call gives a new frame, which the caller may keep. :meth:`reuse_frames`
    (the live service on a python-can bus, whose ``send`` copies or serialises the frame)
    makes each group's frames one message, overwritten by the next call.
    """

    def __init__(self, contract: Contract) -> None:
        self.contract = contract
        self._currents = contract.sender("currents")
        self._status = contract.sender("status") if "status" in contract.groups else None
        #: Whether the contract has a status message (else no status frame is ever made).
        self.sends_status = self._status is not None
        if self._currents.roles != GROUPS["currents"]:
            raise ContractError("output port: sender roles are not in the contract's order")
        # Our own layout: all five status roles in order, sent positionally (no dict).
        self._status_roles_in_order = (self._status is not None
                                       and self._status.roles == GROUPS["status"])
        self._currents_frame = self._currents.frame_of
        self._status_frame_of = None if self._status is None else self._status.frame_of
        #: Whether each group's frames are one message overwritten per call (:meth:`reuse_frames`).
        self.reusing_frames = False

    def reuse_frames(self, reuse: bool = True) -> None:
        """``reuse``: from now on :meth:`currents_frame` and :meth:`status_frame` write into
        one message per group (timestamp and payload overwritten in place) instead of a new
        one: no allocation per frame. Only for a caller done with each frame before it asks
        for the next of the same group (the live service's python-can bus copies or
        serialises a frame in ``send``); never for one that keeps frames (lockstep's traffic
        log, the replay's outputs). ``reuse=False``: new frames again."""
        currents, status = self._currents, self._status
        self._currents_frame = currents.reused_frame_of if reuse else currents.frame_of
        if status is not None:
            self._status_frame_of = status.reused_frame_of if reuse else status.frame_of
        self.reusing_frames = reuse

    def reuse_frames_for(self, bus: object) -> None:
        """:meth:`reuse_frames` if ``bus`` is a python-can bus, else new frames.

        python-can's buses copy a frame inside ``send`` (the virtual bus: a deep copy per
        receiver) or serialise it (socketcan, python-can-remote and our hub client), so the
        live service may send one message per group overwritten every cycle. Any other bus
        (a test's recorder that keeps what it is sent) gets a new frame every time.
        """
        self.reuse_frames(isinstance(bus, can.BusABC))

    def currents_frame(self, outputs: Outputs, timestamp_s: float = 0.0) -> can.Message:
        """The four solenoid currents (mA), E2E-protected."""
        # Positionally in the group's role order (PA, AT, PB, BT): no dict per frame.
        return self._currents_frame(
            timestamp_s, outputs.current_pa_ma, outputs.current_at_ma, outputs.current_pb_ma,
            outputs.current_bt_ma,
        )

    def status_frame(
        self, outputs: Outputs, overruns: int, timestamp_s: float = 0.0, *,
        advance: bool = True,
    ) -> can.Message | None:
        """State, fault flags (16 bits), load force (kN), metering xi, overruns (saturating);
        None without a status message. ``advance=False``: the counter does not advance."""
        status, frame_of = self._status, self._status_frame_of
        if status is None or frame_of is None:
            return None
        state, flags = status_codes(outputs)
        if self._status_roles_in_order:
            return frame_of(timestamp_s, state, flags, outputs.load_force_n / KN_TO_N,
                            outputs.metering, overruns, advance=advance)
        values = dict(zip(GROUPS["status"], (state, flags, outputs.load_force_n / KN_TO_N,
                                              outputs.metering, overruns), strict=True))
        if not advance or self.reusing_frames:
            return frame_of(timestamp_s, *(values[r] for r in status.roles), advance=advance)
        return status.frame(values, timestamp_s)

    def rehearse(self, outputs: Outputs, overruns: int, timestamp_s: float = 0.0) -> int:
        """Encode both frames for ``outputs`` and throw them away; no alive counter advances.

        The live loop's warm-up before a deadline (``runtime.warm_up_us``): the same path as
        the cycle's (with :meth:`reuse_frames`, into the same messages, whose last frames have
        gone out already). Returns the number of payload bytes encoded.
        """
        currents = self._currents_frame(
            timestamp_s, outputs.current_pa_ma, outputs.current_at_ma, outputs.current_pb_ma,
            outputs.current_bt_ma, advance=False,
        )
        status = self.status_frame(outputs, overruns, timestamp_s, advance=False)
        return len(currents.data) + (0 if status is None else len(status.data))


def status_codes(outputs: Outputs) -> tuple[float, float]:
    """The state and the fault flags (low 16 bits) as the status frame carries them.

    NaN (sent as the signals' defaults) for a state or flags that are not integers: the
    encoder must never raise.
    """
    try:
        return float(int(outputs.state)), float(int(outputs.fault_flags) & 0xFFFF)
    except (TypeError, ValueError, OverflowError):
        return math.nan, math.nan
