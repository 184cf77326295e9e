"""A bounded switching rate for every seat valve (part of transition management).

A joystick that flaps across its deadband (a worn potentiometer, a vibrating lever, a driver
who taps) would switch the seat valves as fast as it flaps: every 10 ms frame, 50 Hz; every
cycle, 333 Hz. Each switch is a pressure shock and poppet wear. So a valve may *open* only
``switch_interval_cycles`` (at least 1 / ``transitions.max_switch_rate_hz``, default 20 Hz:
50 ms, 34 cycles at 1.5 ms) after it last opened; an opening due earlier is held back (the
valve stays at 0 mA, flag SWITCH_RATE) until the interval has passed, if it is still due then.
Closing is never delayed: 0 mA is the safe side, so stopping, SAFE and every fault close at
once. A valve then switches (opens and closes) at most ``max_switch_rate_hz`` times a second.

Holding a valve closed never makes a pattern Table 1 forbids (a subset of the open valves of a
state); at worst a chamber stays locked for the rest of the interval and the rod waits. The
cross-over window is unaffected (it holds an *open* valve). The opening is counted from the
cycle the valve goes from 0 mA to any current (the cycle, as ``Inputs.cycle``).
Real-time safe: four comparisons per cycle, more only in a cycle in which a valve opens.
"""

from __future__ import annotations

__all__ = ["limit_openings"]


def limit_openings(
    cycle: int,
    interval: int,
    before: tuple[float, float, float, float],
    opened_at: tuple[int, int, int, int],
    c_pa: float,
    c_at: float,
    c_pb: float,
    c_bt: float,
) -> tuple[float, float, float, float, tuple[int, int, int, int], bool]:
    """This cycle's currents (mA) with too-early openings held at 0 mA.

    ``before``: last cycle's currents (mA, PA, AT, PB, BT); ``opened_at``: the cycle each valve
    last opened. Returns (the four currents, ``opened_at`` updated, an opening was held back).
    """
    b_pa, b_at, b_pb, b_bt = before
    if not ((c_pa > 0.0 and b_pa == 0.0) or (c_at > 0.0 and b_at == 0.0)
            or (c_pb > 0.0 and b_pb == 0.0) or (c_bt > 0.0 and b_bt == 0.0)):
        return c_pa, c_at, c_pb, c_bt, opened_at, False  # no valve opens: the common case
    o_pa, o_at, o_pb, o_bt = opened_at
    c_pa, o_pa, h_pa = _gate(c_pa, b_pa, o_pa, cycle, interval)
    c_at, o_at, h_at = _gate(c_at, b_at, o_at, cycle, interval)
    c_pb, o_pb, h_pb = _gate(c_pb, b_pb, o_pb, cycle, interval)
    c_bt, o_bt, h_bt = _gate(c_bt, b_bt, o_bt, cycle, interval)
    held = h_pa or h_at or h_pb or h_bt
    return c_pa, c_at, c_pb, c_bt, (o_pa, o_at, o_pb, o_bt), held


def _gate(current_ma: float, before_ma: float, opened_at: int, cycle: int,
          interval: int) -> tuple[float, int, bool]:
    """One valve: (current, cycle of its last opening, held). An opening (current now, none
    before) within ``interval`` cycles of the last one is held at 0 mA; closing never waits."""
    if current_ma > 0.0 and before_ma == 0.0:
        if cycle - opened_at < interval:
            return 0.0, opened_at, True
        return current_ma, cycle, False
    return current_ma, opened_at, False
