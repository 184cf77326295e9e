"""Offline re-run of an arm log: every axis's core over the recorded frames, one cycle at a time,
compared with what the controller sent (issue #19, docs/arm.md).

The log is read with python-can's reader for its suffix (.blf, .asc, .log, ...). Frames are put
on the cycle grid of the first frame's time: cycle k at t_k = t_0 + k T takes every machine frame
(chamber, supply, joystick, driver feedback) stamped up to t_k, as the live loop drains what
arrived before its deadline. The controller's own frames in the log (each axis's currents and
status, the LS demand) are not fed; with ``compare`` each axis's re-run currents frame of cycle k
is compared byte for byte with the recorded one of cycle k (same counter sequence when the log
starts with the controller's start, as every ``simulate`` log does), and the largest current
difference per axis is kept. A frame the reader cannot read ends the re-run there; what was
re-run is reported with the reader's error, and a cut log is reported as truncated (each a
non-zero exit in the command).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from cps_controller.canio.endpoints import Rejected
from cps_controller.canio.ids import frame_key
from cps_controller.core.types import ControlState
from cps_controller.cycle.arm_parts import ArmParts
from cps_controller.errors import LogFileError
from cps_controller.replay.sources import open_log

_EPS_S = 1e-7
#: A machine frame stamped at a cycle's grid time t_k is fed before that cycle runs: the
#: cycles are run up to this much before the frame's stamp (well below a period, well above
#: the rounding of t_0 + k T).
_BEFORE_ITS_CYCLE_S = 2e-6


@dataclass(slots=True)
class AxisReplay:
    """One axis's re-run: cycles compared, how many differed, the largest difference (mA)."""

    name: str
    compared: int = 0
    different: int = 0
    max_current_diff_ma: float = 0.0
    states: list[str] = field(default_factory=list)
    fault_union: int = 0


@dataclass(slots=True)
class ArmReplayResult:
    """What an arm re-run did (``error``: the reader's, if the log ended in one)."""

    log: Path
    cycles: int = 0
    frames_read: int = 0
    frames_fed: int = 0
    axes: list[AxisReplay] = field(default_factory=list)
    violations: int = 0
    error: str | None = None
    truncated: bool = False
    warnings: list[str] = field(default_factory=list)
    outputs: list[can.Message] = field(default_factory=list)

    @property
    def identical(self) -> bool:
        return all(a.different == 0 for a in self.axes)

    def as_dict(self) -> dict[str, Any]:
        return {
            "log": str(self.log), "cycles": self.cycles, "frames_read": self.frames_read,
            "frames_fed": self.frames_fed, "identical": self.identical,
            "invariant_violations": self.violations, "error": self.error,
            "truncated": self.truncated, "warnings": self.warnings[:20],
            "axes": {a.name: {"compared": a.compared, "different": a.different,
                              "max_current_diff_ma": round(a.max_current_diff_ma, 3),
                              "states": a.states[:100],
                              "fault_union": a.fault_union} for a in self.axes},
        }


def _frames(path: Path, result: ArmReplayResult) -> Iterator[can.Message]:
    """The log's frames in order, through the replay's own log source (replay/sources.py:
    every suffix it reads, truncation and unusable lines counted). LogReadError (a
    LogFileError) at the start for a log that cannot be opened; an error part-way ends the
    frames and is kept in ``result.error``, a truncation in ``result.warnings``."""
    source = open_log(path)
    try:
        for msg in source:
            result.frames_read += 1
            yield msg
    except LogFileError as err:
        result.error = str(err)
    finally:
        result.warnings = list(source.warnings)
        result.truncated = source.truncated
        source.close()


def replay_arm(path: Path, parts: ArmParts, *, compare: bool = True) -> ArmReplayResult:
    """Re-run ``parts`` (fresh: ports and counters start empty) over the log at ``path``."""
    result = ArmReplayResult(path, axes=[AxisReplay(n) for n in parts.names])
    axes = parts.axes
    outs = [p.output_port for p in axes]
    checkers = [p.invariant_checker() for p in axes]
    currents_rx = [p.contract.receiver("currents") for p in axes]
    # the controller's own frames -> the axis whose currents they are (-1: status, demand)
    own = dict.fromkeys(parts.own_keys(), -1) | parts.currents_keys()
    arm_inputs = parts.input_ports()
    feeders = arm_inputs.feeders
    period = axes[0].period.s
    arm = parts.controller
    states = arm.initial_states()
    last_state = [ControlState.O] * len(axes)
    t0: float | None = None
    k = 0
    pending: list[can.Message | None] = [None] * len(axes)  # recorded currents of cycle k

    def step_to(limit_s: float) -> None:
        nonlocal k, states
        while t0 is not None and t0 + k * period <= limit_s + _EPS_S:
            t = t0 + k * period
            inputs = arm_inputs.snapshot(k, t - t0)
            step = arm.step(states, inputs)
            states = step.states
            for i, out in enumerate(step.outputs):
                frame = outs[i].currents_frame(out, t)
                result.outputs.append(frame)
                if not checkers[i].check(k, inputs[i], out):
                    result.violations += 1
                axis = result.axes[i]
                axis.fault_union |= out.fault_flags
                if out.state is not last_state[i]:
                    last_state[i] = out.state
                    axis.states.append(out.state.name)
                recorded = pending[i]
                if compare and recorded is not None:
                    _compare(axis, frame, recorded, currents_rx[i], t)
                pending[i] = None
            k += 1
            result.cycles = k

    for msg in _frames(path, result):
        if msg.is_error_frame or msg.is_remote_frame:
            continue
        stamp = float(msg.timestamp)
        if not math.isfinite(stamp):
            continue
        if t0 is None:
            t0 = stamp
        key = frame_key(msg.arbitration_id, msg.is_extended_id)
        axis_index = own.get(key)
        if axis_index is not None:
            if axis_index >= 0:
                # the controller's frame of the cycle at or just before its stamp
                step_to(stamp - period * 0.5)
                pending[axis_index] = msg
            continue
        # a machine frame is an input of the cycle at its stamp: run the cycles before it
        step_to(stamp - _BEFORE_ITS_CYCLE_S)
        feeder = feeders.get(key)
        if feeder is not None:
            feeder(msg, stamp - t0)
        result.frames_fed += 1
    if t0 is not None:
        step_to(t0 + k * period)  # the last cycle, with its frames
    return result


def _compare(axis: AxisReplay, frame: can.Message, recorded: can.Message, receiver: Any,
             t: float) -> None:
    axis.compared += 1
    if bytes(frame.data) == bytes(recorded.data):
        return
    axis.different += 1
    receiver.reset()
    new = receiver.accept(frame, t, named=False)
    receiver.reset()
    old = receiver.accept(recorded, t, named=False)
    if type(new) is not Rejected and type(old) is not Rejected:
        diff = max(abs(a - b) for a, b in zip(new, old, strict=True))
        axis.max_current_diff_ma = max(axis.max_current_diff_ma, diff)
