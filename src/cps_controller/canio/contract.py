"""The CAN contract: the DBC loaded once, signal roles resolved, per-group senders and receivers
(their run-time side is :mod:`.endpoints`).

A *role* (``pressure_a``, ``current_pa`` ...) names a quantity the controller reads or writes;
configuration maps each role to ``Message.Signal`` of the DBC (``config.DEFAULT_ROLES`` is our
own ``dbc/cps.dbc``). Roles come in *groups*; all roles of one group live in one message:

=========  ==========================================================  ====================
group      roles                                                       default message
=========  ==========================================================  ====================
joystick   deflection, enable                                          CPS_Joystick
chamber    pressure_a, pressure_b, status_a, status_b                  CPS_ChamberPressures
supply     pressure_s, pressure_t, status_s, status_t                  CPS_SupplyPressures
currents   current_pa, current_at, current_pb, current_bt              CPS_ValveCurrents
status     state, fault_flags, load_force, metering, overruns          CPS_Status
position   position, velocity                                          CPS_Position
=========  ==========================================================  ====================

Everything is resolved and precompiled at start-up (ContractError on any mismatch). In the
cycle, :meth:`FrameSender.frame` and :meth:`FrameReceiver.accept` never raise: bad input
becomes a clamped value or a :class:`Rejected` result. Values are in the DBC's units.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import cantools

from cps_controller.canio.codec import MessageCodec, build_message
from cps_controller.canio.endpoints import FrameReceiver, FrameSender, RoleBinding
from cps_controller.canio.ids import (
    J1939_PGN_BITS,
    FrameMatcher,
    J1939Match,
    describe_key,
    frame_key,
)
from cps_controller.canio.mapping import (
    check_finite,
    e2e_spec,
    in_controller_units,
    is_j1939,
    role_unit_factor,
)
from cps_controller.config import DEFAULT_ROLES, CpsConfig
from cps_controller.errors import ContractError
from cps_controller.resources import data_root

GROUPS: dict[str, tuple[str, ...]] = {
    "joystick": ("deflection", "enable"),
    "chamber": ("pressure_a", "pressure_b", "status_a", "status_b"),
    "supply": ("pressure_s", "pressure_t", "status_s", "status_t"),
    "currents": ("current_pa", "current_at", "current_pb", "current_bt"),
    "status": ("state", "fault_flags", "load_force", "metering", "overruns"),
    "position": ("position", "velocity"),
}
#: Groups the controller sends (the others it receives).
OUTPUT_GROUPS: tuple[str, ...] = ("currents", "status")

DEFAULT_MAX_COUNTER_JUMP = 3
#: A message's period when the DBC gives no GenMsgCycleTime (the contract's 10 ms messages).
DEFAULT_CYCLE_TIME_S = 0.010
#: Resynchronisation gap when no configuration says otherwise: this many periods, at least 10 ms.
DEFAULT_TIMEOUT_PERIODS = 5.0
DEFAULT_MIN_TIMEOUT_S = 0.010


def default_dbc_path() -> Path:
    """The shipped ``dbc/cps.dbc``: the repository's, or the installed copy (:mod:`.resources`)."""
    return data_root() / "dbc" / "cps.dbc"


# Results are NamedTuples, not frozen dataclasses: they are built for every received frame and
# a frozen dataclass's __init__ costs about four times as much.


class Contract:
    """The DBC and the resolved role mapping; builds senders and receivers per group.

    Build with :meth:`from_config` (the controller) or :meth:`from_dbc_path` (tools, tests).
    """

    def __init__(
        self,
        database: Any,
        dbc_path: Path,
        roles: Mapping[str, str],
        *,
        timeouts_s: Mapping[str, float] | None = None,
        max_counter_jump: int = DEFAULT_MAX_COUNTER_JUMP,
        check_e2e: bool = True,
        messages: Mapping[str, Any] | None = None,
        units: Mapping[str, str] | None = None,
        explicit_roles: set[str] | None = None,
    ) -> None:
        self.dbc_path = dbc_path
        self.max_counter_jump = max_counter_jump
        self.check_e2e = check_e2e
        self._database = database
        self._settings: Mapping[str, Any] = messages or {}
        self._units: Mapping[str, str] = units or {}
        self._explicit = set(roles) if explicit_roles is None else explicit_roles
        self._messages = {str(m.name): m for m in database.messages}
        self._codecs: dict[str, MessageCodec] = {}
        self._bindings: dict[str, RoleBinding] = {}
        self._group_codec: dict[str, MessageCodec] = {}
        targets = {role: _split_target(role, roles.get(role, DEFAULT_ROLES[role]))
                   for group_roles in GROUPS.values() for role in group_roles}
        for group, group_roles in GROUPS.items():
            self._resolve_group(group, {role: targets[role] for role in group_roles}, targets)
        self._index_keys()
        self.timeouts_s: dict[str, float] = {
            group: _default_timeout_s(codec) for group, codec in self._group_codec.items()
        }
        if timeouts_s:
            self.timeouts_s.update(timeouts_s)
        for group, codec in self._group_codec.items():
            settings = self._settings.get(codec.name)
            if settings is not None and settings.timeout_ms is not None:
                self.timeouts_s[group] = settings.timeout_ms / 1000.0

    def _codec_of(self, role: str, message_name: str, signal_name: str,
                  targets: Mapping[str, tuple[str, str]]) -> MessageCodec:
        """The precompiled message a role names (built once, E2E as configured)."""
        dbc_path = self.dbc_path
        if message_name not in self._messages:
            if role not in self._explicit:
                raise ContractError(
                    f"{dbc_path}: required role {role!r} is not mapped: add "
                    f"{role} = \"Message.Signal\" to [can.roles] (the DBC's messages are "
                    f"{sorted(self._messages)})"
                )
            raise ContractError(
                f"{dbc_path}: role {role!r} -> {message_name}.{signal_name}: no message "
                f"{message_name!r}; the DBC has {sorted(self._messages)}"
            )
        codec = self._codecs.get(message_name)
        if codec is None:
            message = self._messages[message_name]
            used = {s for m, s in targets.values() if m == message_name}
            try:
                check_finite(message)
                codec = build_message(message, e2e_spec(self._settings.get(message_name), used))
            except ContractError as err:
                raise ContractError(f"{dbc_path}: {err}") from err
            self._codecs[message_name] = codec
        return codec

    def _resolve_group(self, group: str, targets: Mapping[str, tuple[str, str]],
                       every: Mapping[str, tuple[str, str]]) -> None:
        dbc_path = self.dbc_path
        for role, (message_name, signal_name) in targets.items():
            codec = self._codec_of(role, message_name, signal_name, every)
            names = [s.name for s in codec.signals]
            if signal_name not in names:
                raise ContractError(
                    f"{dbc_path}: role {role!r} -> {message_name}.{signal_name}: message "
                    f"{message_name} has no signal {signal_name!r}; its signals are {names}"
                )
            if signal_name in (codec.crc_signal, codec.counter_signal, codec.checksum_signal):
                raise ContractError(
                    f"{dbc_path}: role {role!r} -> {message_name}.{signal_name}: that signal "
                    f"is the message's E2E CRC/checksum/counter, filled by the codec"
                )
        used = sorted({message for message, _ in targets.values()})
        if len(used) != 1:
            listing = ", ".join(f"{r} -> {m}.{s}" for r, (m, s) in targets.items())
            raise ContractError(
                f"{dbc_path}: the roles of group {group!r} must live in one message, "
                f"found {used}: {listing}"
            )
        codec = self._codecs[used[0]]
        self._group_codec[group] = codec
        for role, (message_name, signal_name) in targets.items():
            sig = codec.signal(signal_name)
            try:
                factor = role_unit_factor(role, message_name, sig, self._units.get(role))
            except ContractError as err:
                raise ContractError(f"{dbc_path}: {err}") from err
            self._bindings[role] = RoleBinding(
                role, group, message_name, in_controller_units(sig, factor, role)
            )

    def _index_keys(self) -> None:
        """Frame keys (:mod:`.ids`) per group; each group needs a message of its own."""
        by_key: dict[int, str] = {}
        j1939: list[J1939Match] = []
        self._key_of_group: dict[str, int] = {}
        for group, codec in self._group_codec.items():
            key = frame_key(codec.frame_id, codec.is_extended_id)
            other = by_key.get(key)
            if other is not None:
                raise ContractError(
                    f"{self.dbc_path}: groups {other!r} and {group!r} both map to message "
                    f"{codec.name} (ID {describe_key(key)}); each group needs its own message"
                )
            by_key[key] = group
            self._key_of_group[group] = key
            settings = self._settings.get(codec.name)
            if is_j1939(self._messages[codec.name], settings):
                source = None if settings is None else settings.source_address
                j1939.append(J1939Match(key, codec.frame_id & J1939_PGN_BITS, source))
        self._group_by_id = by_key
        self.matcher = FrameMatcher(set(by_key), j1939)

    # --- construction ---------------------------------------------------------------------

    @classmethod
    def from_dbc_path(
        cls,
        path: Path | str,
        roles: Mapping[str, str] | None = None,
        *,
        timeouts_s: Mapping[str, float] | None = None,
        max_counter_jump: int = DEFAULT_MAX_COUNTER_JUMP,
        check_e2e: bool = True,
        messages: Mapping[str, Any] | None = None,
        units: Mapping[str, str] | None = None,
        explicit_roles: set[str] | None = None,
    ) -> Contract:
        """Load a DBC and resolve ``roles`` (role -> "Message.Signal"; missing -> default);
        ``messages`` are ``[can.messages]`` settings by name, ``units`` ``[can.units]``."""
        path = Path(path)
        return cls(
            load_database(path),
            path,
            roles or {},
            timeouts_s=timeouts_s,
            max_counter_jump=max_counter_jump,
            check_e2e=check_e2e,
            messages=messages,
            units=units,
            explicit_roles=explicit_roles,
        )

    @classmethod
    def from_config(cls, cfg: CpsConfig) -> Contract:
        """The contract of a parameter set: its DBC, roles, E2E settings and timeouts."""
        roles = {role: ".".join(cfg.can.role(role)) for role in DEFAULT_ROLES}
        status_timeout_s = DEFAULT_TIMEOUT_PERIODS * cfg.can.status_period_ms / 1000.0
        timeouts_s = {
            "joystick": cfg.timeouts.joystick_s,
            "chamber": cfg.timeouts.chamber_pressures_s,
            "supply": cfg.timeouts.supply_pressures_s,
            # Our own outputs and the rig's position run at the chamber rate or the status rate.
            "currents": cfg.timeouts.chamber_pressures_s,
            "position": cfg.timeouts.chamber_pressures_s,
            "status": max(status_timeout_s, DEFAULT_MIN_TIMEOUT_S),
        }
        return cls.from_dbc_path(
            cfg.dbc_path,
            roles,
            timeouts_s=timeouts_s,
            max_counter_jump=cfg.e2e.max_counter_jump,
            check_e2e=cfg.e2e.enabled,
            messages=cfg.can.messages,
            units=cfg.can.units,
            explicit_roles=set(cfg.can.roles),
        )

    # --- queries --------------------------------------------------------------------------

    @property
    def groups(self) -> tuple[str, ...]:
        return tuple(GROUPS)

    @property
    def database(self) -> Any:
        """The cantools database (reference codec, tools)."""
        return self._database

    def message(self, group: str) -> MessageCodec:
        """The precompiled message of a group; ContractError for an unknown group."""
        try:
            return self._group_codec[group]
        except KeyError as err:
            raise ContractError(f"unknown group {group!r}; groups: {list(GROUPS)}") from err

    def cycle_time_s(self, group: str) -> float:
        """The period of a group's message (s): the DBC's GenMsgCycleTime, else
        :data:`DEFAULT_CYCLE_TIME_S`. What a simulated sender of that message keeps to."""
        cycle_time_s = self.message(group).cycle_time_s
        return DEFAULT_CYCLE_TIME_S if cycle_time_s is None else cycle_time_s

    def binding(self, role: str) -> RoleBinding:
        """Where a role lives; ContractError for an unknown role."""
        try:
            return self._bindings[role]
        except KeyError as err:
            raise ContractError(f"unknown role {role!r}; roles: {sorted(self._bindings)}") from err

    def bindings(self) -> tuple[RoleBinding, ...]:
        """Every role binding, in group order."""
        return tuple(self._bindings[role] for roles in GROUPS.values() for role in roles)

    def group_of(self, arbitration_id: int, is_extended: bool = False) -> str | None:
        """The group whose message a frame with this ID belongs to (J1939 by PGN), or None."""
        key = self.matcher.key_of(arbitration_id, is_extended)
        return None if key is None else self._group_by_id.get(key)

    def key(self, group: str) -> int:
        """The frame key (:func:`.ids.frame_key`) of a group's message."""
        self.message(group)
        return self._key_of_group[group]

    # --- codecs -----------------------------------------------------------------------------

    def _group_bindings(self, group: str) -> list[RoleBinding]:
        self.message(group)
        return [self._bindings[role] for role in GROUPS[group]]

    def sender(self, group: str) -> FrameSender:
        """A new sender for a group, with its own alive counter."""
        return FrameSender(group, self.message(group), self._group_bindings(group))

    def receiver(self, group: str) -> FrameReceiver:
        """A new receiver for a group, with its own counter tracking."""
        return FrameReceiver(
            group,
            self.message(group),
            self._group_bindings(group),
            timeout_s=self.timeouts_s[group],
            max_counter_jump=self.max_counter_jump,
            check_e2e=self.check_e2e,
        )


def load_database(path: Path) -> Any:
    """Parse a DBC with cantools; ContractError naming the file on any failure."""
    try:
        return cantools.database.load_file(str(path), database_format="dbc", strict=True)
    except OSError as err:
        raise ContractError(f"{path}: cannot read the DBC: {err.strerror or err}") from err
    except Exception as err:  # cantools raises ParseError, ValueError, UnsupportedDatabaseFormat
        raise ContractError(f"{path}: not a valid DBC: {err}") from err


def _split_target(role: str, target: str) -> tuple[str, str]:
    message, sep, signal = target.partition(".")
    if not sep or not message or not signal or "." in signal:
        raise ContractError(f"role {role!r} = {target!r}: expected 'Message.Signal'")
    return message, signal


def _default_timeout_s(codec: MessageCodec) -> float:
    if codec.cycle_time_s is None:
        return 1.0
    return max(DEFAULT_TIMEOUT_PERIODS * codec.cycle_time_s, DEFAULT_MIN_TIMEOUT_S)
