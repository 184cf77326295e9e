"""Ports between the bus and the core: frames -> ``Inputs``, ``Outputs`` -> frames.

The shell drains the bus and calls :meth:`InputPort.feed` for every frame with its own clock
(log timestamp in replay, simulated time in lockstep, monotonic clock live), then
:meth:`InputPort.snapshot` once per cycle. Nothing here raises on bad input: a bad frame is a
counter and an ``*_e2e_error`` flag in the next snapshot, except a repeated alive counter: no
new data, counted (``repeated_counter``) but not flagged, the age of the last accepted frame runs
on. All methods are real-time safe.

The batch-feed hook (the offline replay of long logs): frames checked and decoded outside the
port, many at a time, by :class:`cps_controller.canio.batch.BatchFeed` (the receivers' checks
over numpy arrays) enter the port through :meth:`InputPort.load` (what the port holds before
a cycle, a :data:`PortUpdate`) and :meth:`InputPort.count_checked` (every frame counted once,
as :meth:`InputPort.feed` would have counted it); the cycle then takes the normal
:meth:`InputPort.snapshot`, so the ``Inputs`` are assembled by the same code either way.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields

import can

from cps_controller.canio.contract import GROUPS, OUTPUT_GROUPS, Contract
from cps_controller.canio.endpoints import FrameReceiver, ReadingFault, Rejected, RejectReason
from cps_controller.canio.ids import EXTENDED_FLAG
from cps_controller.canio.layout import InputLayout
from cps_controller.core.types import INF, Inputs, SensorStatus
from cps_controller.errors import ContractError
from cps_controller.units import BAR_TO_PA

STANDARD_ID_MASK = 0x7FF
EXTENDED_ID_MASK = 0x1FFFFFFF


@dataclass(slots=True)
class PortCounters:
    """What an input port saw since it was built; every field but one is a frame count.

    ``accepted`` per group; one counter per rejection kind; frames of our own output groups
    (``own_output``); foreign frames by kind (error, remote, FD, a 29-bit ID the contract does
    not have); ``invalid_readings``: single readings (not frames) by reason.
    """

    accepted: dict[str, int] = field(default_factory=lambda: dict.fromkeys(GROUPS, 0))
    wrong_dlc: int = 0
    unknown_id: int = 0
    bad_crc: int = 0
    repeated_counter: int = 0
    counter_jump: int = 0
    decode_error: int = 0
    out_of_range: int = 0
    own_output: int = 0
    error_frame: int = 0
    remote_frame: int = 0
    fd_frame: int = 0
    extended_id: int = 0
    #: Invalid readings of accepted frames by :class:`~.endpoints.ReadingFault` value (J1939
    #: pressures); None for a contract without such readings (our own DBC).
    invalid_readings: dict[str, int] | None = None

    @property
    def rejected(self) -> int:
        """Frames of known groups that failed a check."""
        return sum(getattr(self, reason.value) for reason in RejectReason)

    def as_dict(self) -> dict[str, int]:
        """Flat ``name -> count`` (``accepted_<group>`` for the per-group counts)."""
        result = {f"accepted_{group}": count for group, count in self.accepted.items()}
        for item in fields(self):
            if item.name not in ("accepted", "invalid_readings"):
                result[item.name] = getattr(self, item.name)
        if self.invalid_readings is not None:
            result.update({f"invalid_{reason}": count
                           for reason, count in self.invalid_readings.items()})
        return result


#: What an input port holds, per input group in the order of :attr:`InputPort.groups`:
#: ``(values, times_s, rejected)`` - the latest accepted values (in the group's role order, DBC
#: units; None before the first accepted frame), the time of that frame (s on the shell's clock;
#: None before the first) and whether a frame of the group was rejected since the last
#: snapshot (``rejected`` None: no rejection).
PortUpdate = tuple[Sequence[tuple[float, ...] | None], Sequence[float | None],
                   Sequence[bool] | None]


def _pressure_pair(values: tuple[float, ...] | None) -> tuple[float, float, int, int]:
    """A pressure message's two pressures (bar -> Pa) and their two sensor statuses, in role
    order (chamber: A, B; supply: S, T); not yet received: NaN and NOT_AVAILABLE."""
    if values is None:
        return _NAN, _NAN, _NOT_AVAILABLE, _NOT_AVAILABLE
    return values[0] * BAR_TO_PA, values[1] * BAR_TO_PA, int(values[2]), int(values[3])


class InputPort:
    """Classifies, checks and decodes received frames; assembles ``Inputs`` per cycle.

    Values keep the latest accepted frame of each group. Ages count from the time of the last
    accepted frame of that group (``inf`` if none). Position frames fill ``Inputs.position_m``,
    ``velocity_m_s`` and ``position_age_s``; frames of our own outputs are counted as
    ``own_output``.
    """

    def __init__(self, contract: Contract) -> None:
        self.contract = contract
        self.counters = PortCounters()
        # One slot per input message (canio/layout.py); our own layout has one per group
        # (joystick, chamber, supply, position) and takes the fast path of _assemble.
        layout = InputLayout(contract)
        self._general: InputLayout | None = (
            None if contract.one_message_per_group and layout.uniform_ages
            and not layout.has_readings else layout)
        if layout.has_readings:
            # The receivers count their invalid readings into the port's counters.
            counts = self.counters.invalid_readings = dict.fromkeys(
                (fault.value for fault in ReadingFault), 0)
            for receiver in layout.receivers:
                receiver.reading_faults = counts
        self._receivers: dict[int, FrameReceiver] = {}
        self._own_ids: set[int] = set()
        # Per received frame key: (receiver, slot, group), so a frame costs no dict building.
        self._dispatch: dict[int, tuple[FrameReceiver, int, str]] = {}
        self._slot_of: dict[str, int] = {}
        # Keyed by frame key (canio/ids.py): a standard frame's key is its ID.
        self._matcher = contract.matcher
        for key, (group, _codec) in contract.messages_by_key().items():
            if group in OUTPUT_GROUPS:
                self._own_ids.add(key)
        for slot, receiver in enumerate(layout.receivers):
            key = layout.slot_keys[slot]
            self._receivers[key] = receiver
            self._dispatch[key] = (receiver, slot, layout.slot_groups[slot])
            self._slot_of.setdefault(layout.slot_groups[slot], slot)
        slots = len(layout.receivers)
        self._groups: tuple[str, ...] = (
            tuple(layout.slot_groups) if self._general is None else tuple(layout.slot_names))
        if self._general is None and self._groups not in (_FAST_GROUPS,
                                                          (*_FAST_GROUPS, "driver")):
            raise ContractError(f"input port: expected {len(_FAST_GROUPS)} input groups and "
                                f"optionally driver, got {self._groups}")
        self._joystick, self._chamber, self._supply, self._position = 0, 1, 2, 3
        # The valve drivers' feedback (optional, slot 4): None when the contract has none.
        self._driver: int | None = 4 if len(self._groups) > 4 else None
        # Latest accepted values per slot in the message's role order (None before the first).
        self._latest: list[tuple[float, ...] | None] = [None] * slots
        self._time_s: list[float | None] = [None] * slots
        self._rejected_since: list[bool] = [False] * slots
        self._receiver_of_slot = list(layout.receivers)
        self._position_index = 0
        self._velocity_index = 1
        if self._general is None:
            position_roles = self._receiver_of_slot[self._position].roles
            self._position_index = position_roles.index("position")
            self._velocity_index = position_roles.index("velocity")

    def kernel_filters(self) -> list[dict[str, int | bool]]:
        """Receive filters for the bus (python-can ``can_filters``): the contract's IDs.

        Every frame ID the port counts as its own (input groups and our own outputs). An
        11-bit ID is matched on its 11 bits only, never on the frame kind: where the kernel
        filters (socketcan), unrelated traffic never reaches the process, while a 29-bit,
        remote or FD frame on one of these IDs still does and is counted as what it is. A
        29-bit message of the contract is matched as a 29-bit ID (exactly), a J1939 message by
        its PGN (any priority; its source address where configured). Error frames pass by
        the socket's error mask, not by these.
        """
        keys = sorted({*self._dispatch, *self._own_ids})
        filters: list[dict[str, int | bool]] = [
            {"can_id": key, "can_mask": STANDARD_ID_MASK}
            for key in keys if not key & EXTENDED_FLAG]
        filters += [{"can_id": key & ~EXTENDED_FLAG, "can_mask": EXTENDED_ID_MASK,
                     "extended": True} for key in keys if key & EXTENDED_FLAG]
        return filters + self._matcher.j1939_filters()

    def feed(self, msg: can.Message, time_s: float) -> None:
        """Take one received frame seen at ``time_s`` (s, the shell's clock). Never raises."""
        counters = self.counters
        if msg.is_error_frame:
            counters.error_frame += 1
            return
        if msg.is_remote_frame:
            counters.remote_frame += 1
            return
        if msg.is_fd:
            counters.fd_frame += 1
            return
        if msg.is_extended_id:
            # 29-bit: exact ID or J1939 PGN (canio/ids.py); not the contract's -> counted.
            key = self._matcher.key_of(msg.arbitration_id, True)
            if key is None:
                counters.extended_id += 1
                return
            arbitration_id = key
        else:
            arbitration_id = msg.arbitration_id
        entry = self._dispatch.get(arbitration_id)
        if entry is None:
            if arbitration_id in self._own_ids:
                counters.own_output += 1
            else:
                counters.unknown_id += 1
            return
        receiver, slot, group = entry
        self._take(slot, group, receiver.accept(msg, time_s, named=False), time_s)

    def _take(self, slot: int, group: str, result: tuple[float, ...] | Rejected,
              time_s: float) -> None:
        """A checked frame's result into ``slot`` (of ``group``): counted, and its values and
        time kept when accepted."""
        counters = self.counters
        if type(result) is Rejected:
            reason = result.reason.value
            setattr(counters, reason, getattr(counters, reason) + 1)
            # A repeated alive counter is no new data (AUTOSAR E2E "repeated"), not a fault:
            # counted, the value and its age stay those of the last accepted frame, so only
            # staleness can make it a fault.
            if result.reason is not _REPEATED:
                self._rejected_since[slot] = True
        else:
            counters.accepted[group] += 1
            self._latest[slot] = result  # type: ignore[assignment]  # not a Rejected here
            self._time_s[slot] = time_s

    def share_receiver(self, source: InputPort, key: int) -> bool:
        """Check and decode message ``key`` (a standard-ID input message) with ``source``'s
        receiver from now on, when it is alike this port's own and reads no J1939 reading that
        may be invalid on its own (such a reading counts into its own port's counters). Then
        :meth:`feed_shared` on ``source`` checks and decodes a frame once for both ports, and
        this port ends exactly as if fed the frame itself. Returns True when shared. Called
        once, while the ports are built (the arm: every axis takes the one supply message)."""
        mine, theirs = self._dispatch.get(key), source._dispatch.get(key)
        if (mine is None or theirs is None or key & EXTENDED_FLAG or mine[0].readings
                or not theirs[0].alike(mine[0])):
            return False
        slot, group = mine[1], mine[2]
        shared = theirs[0]
        self._dispatch[key] = (shared, slot, group)
        self._receivers[key] = shared
        self._receiver_of_slot[slot] = shared
        if self._general is not None:
            self._general.receivers[slot] = shared
        return True

    def feed_shared(self, msg: can.Message, time_s: float,
                    others: Sequence[InputPort]) -> None:
        """:meth:`feed` ``msg`` to this port and to ``others``, each of which shares this
        port's receiver of its message (:meth:`share_receiver`): the frame is checked and
        decoded once. A frame that is not a standard-ID data frame of an input message goes
        to every port's own :meth:`feed` (each counts it). Never raises."""
        key = msg.arbitration_id
        entry = (None if msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame
                 or msg.is_fd else self._dispatch.get(key))
        if entry is None:
            self.feed(msg, time_s)
            for other in others:
                other.feed(msg, time_s)
            return
        receiver, slot, group = entry
        result = receiver.accept(msg, time_s, named=False)
        self._take(slot, group, result, time_s)
        for other in others:
            _shared, other_slot, other_group = other._dispatch[key]
            other._take(other_slot, other_group, result, time_s)

    @property
    def groups(self) -> tuple[str, ...]:
        """The input groups in slot order: the order of a :data:`PortUpdate`'s entries (for
        a machine's own layout, :mod:`.layout`: the input messages' names)."""
        return self._groups

    def held(self) -> PortUpdate:
        """What the port holds now (values, times, rejection flags), as a :data:`PortUpdate`."""
        return tuple(self._latest), tuple(self._time_s), tuple(self._rejected_since)

    def load(self, update: PortUpdate) -> None:
        """The batch-feed hook: make the port hold ``update``, as feeding the frames checked
        elsewhere would have left it. Counts nothing (:meth:`count_checked` does).

        ``update`` gives every input group's latest accepted values and their time (None:
        none yet); its ``rejected`` flags are added to the port's (a flag set by :meth:`feed`
        stays set), and the next :meth:`snapshot` clears them as usual. Raises ValueError if
        ``update`` does not have one entry per input group (a programming error, never bus
        input; the port then holds no values). Real-time safe.
        """
        values, times_s, rejected = update
        latest, times = self._latest, self._time_s
        latest[:] = values
        times[:] = times_s
        slots = len(self._groups)
        if len(latest) != slots or len(times) != slots:  # checked after: cheaper than before
            self._latest = [None] * slots
            self._time_s = [None] * slots
            raise ValueError(f"input port: an update needs {slots} values and times "
                             f"({', '.join(self._groups)}), got {len(latest)} and "
                             f"{len(times)}")
        if rejected is not None:
            flags = self._rejected_since
            for slot in range(slots):
                if rejected[slot]:
                    flags[slot] = True

    def count_checked(self, group: str, accepted: int, rejected: Mapping[str, int]) -> None:
        """Count frames of ``group`` checked outside the port (the batch-feed hook's counters).

        ``accepted`` frames passed every check; ``rejected`` maps a
        :class:`~cps_controller.canio.endpoints.RejectReason` value to how many frames failed
        that check: the counters then read as if :meth:`feed` had taken every frame. Raises
        ValueError for an unknown group or reason or a negative count (a programming error).
        """
        counters = self.counters
        if group not in self._slot_of:
            raise ValueError(f"input port: {group!r} is not an input group "
                             f"({', '.join(self._groups)})")
        reasons = {reason.value for reason in RejectReason}
        for reason, count in rejected.items():
            if reason not in reasons or count < 0:
                raise ValueError(f"input port: cannot count {count} frames as {reason!r} "
                                 f"(reasons: {', '.join(sorted(reasons))})")
        if accepted < 0:
            raise ValueError(f"input port: cannot count {accepted} accepted frames")
        counters.accepted[group] += accepted
        for reason, count in rejected.items():
            setattr(counters, reason, getattr(counters, reason) + count)

    def latest(self, group: str) -> dict[str, float]:
        """Values by role of the latest accepted frames of ``group`` (empty if none)."""
        values: dict[str, float] = {}
        for slot, receiver in enumerate(self._receiver_of_slot):
            row = self._latest[slot]
            if receiver.group == group and row is not None:
                values.update(zip(receiver.roles, row, strict=True))
        return values

    def snapshot(self, cycle: int, time_s: float) -> Inputs:
        """The core's inputs at ``time_s``; clears the per-cycle rejection flags. Never raises."""
        inputs = self._assemble(cycle, time_s)
        rejected = self._rejected_since
        if self._general is not None:
            for slot in range(len(rejected)):
                rejected[slot] = False
            return inputs
        # The four slots one by one: no loop, in either build (this runs every cycle).
        rejected[0] = rejected[1] = rejected[2] = rejected[3] = False
        if self._driver is not None:
            rejected[4] = False
        return inputs

    def shares_supply_with(self, source: InputPort) -> bool:
        """True when this port's supply part of the inputs is ``source``'s in every cycle:
        both take a machine's own layout (canio/layout.py) with the same supply source over
        shared receivers (:meth:`share_receiver`), so :meth:`snapshot_with_supply` may copy it."""
        mine, theirs = self._general, source._general
        if mine is None or theirs is None:
            return False
        supply = mine.supply_source()
        return supply is not None and supply == theirs.supply_source()

    def snapshot_with_supply(self, cycle: int, time_s: float, supply_from: Inputs) -> Inputs:
        """:meth:`snapshot`, the supply part taken from ``supply_from``: the inputs of this
        cycle of a port this one :meth:`shares_supply_with`. Never raises."""
        general = self._general
        if general is None:  # not a shared supply (shares_supply_with is False): the own way
            return self.snapshot(cycle, time_s)
        rejected = self._rejected_since
        inputs = general.assemble(self._latest, self._time_s, rejected, cycle, time_s,
                                  supply_from)
        for slot in range(len(rejected)):
            rejected[slot] = False
        return inputs

    def rehearse(self, cycle: int, time_s: float) -> Inputs:
        """Check and decode every group's last accepted frame again and assemble the inputs
        at ``time_s``, changing nothing: no counter, no flag, no stored value.

        The live loop's warm-up before a deadline (``runtime.warm_up_us``): the next cycle's
        feed and snapshot then find their code and tables in the CPU caches.
        """
        for receiver in self._receiver_of_slot:
            receiver.rehearse()
        return self._assemble(cycle, time_s)

    def _assemble(self, cycle: int, time_s: float) -> Inputs:
        latest = self._latest
        times = self._time_s
        rejected = self._rejected_since
        general = self._general
        if general is not None:  # a machine's own layout (canio/layout.py)
            return general.assemble(latest, times, rejected, cycle, time_s)
        joystick = latest[self._joystick]
        chamber = latest[self._chamber]
        supply = latest[self._supply]
        position = latest[self._position]
        if joystick is None:
            deflection, enable = 0.0, False
        else:
            deflection = joystick[0]
            enable = joystick[1] >= 0.5
        pa, pb, sa, sb = _pressure_pair(chamber)
        ps, pt, ss, st = _pressure_pair(supply)
        if position is None:
            x_m = v_m_s = _NAN
        else:
            x_m = position[self._position_index] * _MM_TO_M
            v_m_s = position[self._velocity_index] * _MM_TO_M
        t_j = times[self._joystick]
        t_c = times[self._chamber]
        t_s = times[self._supply]
        t_p = times[self._position]
        j, c, s = self._joystick, self._chamber, self._supply
        d = self._driver
        driver = None if d is None else latest[d]
        if driver is None:
            d_pa = d_at = d_pb = d_bt = _NAN
            d_flags = 0
        else:
            d_pa, d_at, d_pb, d_bt = driver[0], driver[1], driver[2], driver[3]
            d_flags = int(driver[4])
        t_d = None if d is None else times[d]
        # Positional construction (field order of Inputs): a NamedTuple built by keyword costs
        # about twice as much, and this runs every cycle.
        inputs: Inputs = _new_tuple(Inputs, (
            cycle, time_s, deflection, enable,
            INF if t_j is None else time_s - t_j, rejected[j],
            pa, pb, sa, sb,
            INF if t_c is None else time_s - t_c, rejected[c],
            ps, pt, ss, st,
            INF if t_s is None else time_s - t_s, rejected[s],
            0,
            x_m, v_m_s, INF if t_p is None else time_s - t_p,
            d_pa, d_at, d_pb, d_bt, d_flags, INF if t_d is None else time_s - t_d,
            False if d is None else rejected[d], 1.0,
        ))
        return inputs


_NAN = math.nan
#: The input groups of our own layout's fast path, in slot order (then optionally "driver").
_FAST_GROUPS = ("joystick", "chamber", "supply", "position")
_REPEATED = RejectReason.REPEATED_COUNTER
_MM_TO_M = 1e-3
_NOT_AVAILABLE = int(SensorStatus.NOT_AVAILABLE)
_new_tuple = tuple.__new__
