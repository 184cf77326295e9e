"""The parts of the arm's cycle, built once from a loaded arm file: one :class:`CycleParts` per
axis (its contract on the arm DBC, its valve map, its core and ports), the arm controller over
them, and the load-sensing demand's sender.

Every driver of the arm (the lockstep simulation today) gets its parts here, as the one-cylinder
drivers get theirs from :func:`~cps_controller.cycle.parts.build_cycle_parts`.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import can

from cps_controller.arm.controller import ArmController, ArmParams, AxisParams
from cps_controller.canio.codec import MessageCodec, build_message
from cps_controller.canio.contract import OUTPUT_GROUPS, load_database
from cps_controller.canio.endpoints import FrameReceiver, FrameSender, RoleBinding
from cps_controller.canio.ids import frame_key
from cps_controller.canio.port import InputPort
from cps_controller.config.arm import LoadedArm
from cps_controller.core.types import Inputs
from cps_controller.cycle.parts import CycleParts, build_cycle_parts
from cps_controller.errors import ContractError
from cps_controller.units import BAR_TO_PA

#: The demand message's signals: the pressure (bar) and the standby bit.
DEMAND_SIGNALS = ("DemandPressure", "Standby")
#: The LS demand's period where the DBC gives no cycle time (s).
DEFAULT_PUMP_PERIOD_S = 0.01


class ArmInputs:
    """The axes' input ports as one: each received frame to the ports of the axes that take
    it, and every axis's ``Inputs`` per cycle.

    A message that several axes take (the supply, every axis's) is checked and decoded once,
    by the first axis's port, for every axis whose receiver of it is alike
    (:meth:`InputPort.share_receiver`); an axis whose receiver differs is fed on its own. An
    axis that shares the first axis's whole supply (:meth:`InputPort.shares_supply_with`)
    takes that axis's supply part of the inputs instead of assembling it again. Every port
    ends, and every axis's inputs are, exactly as if each port had been fed every frame
    itself. Built once per set of ports (it makes them share their receivers): from then on
    the ports take their frames only through it.
    """

    def __init__(self, ports: Sequence[InputPort],
                 routes: Mapping[int, tuple[int, ...]]) -> None:
        self.ports = tuple(ports)
        #: Per input frame key, what takes the frame, ``feeder(msg, time_s)``: the one port's
        #: ``feed`` (a message of one axis), or the first port's ``feed_shared`` for the ports
        #: sharing its check, then the others' own ``feed``. A drain looks the key up once and
        #: calls it (one call per frame, as a one-axis drain's ``port.feed``).
        self.feeders: dict[int, Callable[[can.Message, float], None]] = {}
        #: Per input frame key, the ports that share the first's check of it (tests read it).
        self.shared: dict[int, tuple[InputPort, ...]] = {}
        for key, targets in routes.items():
            first = ports[targets[0]]
            shared = tuple(ports[i] for i in targets[1:] if ports[i].share_receiver(first, key))
            alone = tuple(ports[i] for i in targets[1:] if ports[i] not in shared)
            self.shared[key] = shared
            self.feeders[key] = _feeder(first, shared, alone)
        first_port = self.ports[0]
        # The ports after the first, each with whether it takes the first's supply part.
        self._rest = tuple((p, p.shares_supply_with(first_port)) for p in self.ports[1:])

    def feed(self, key: int, msg: can.Message, time_s: float) -> bool:
        """Feed ``msg`` (frame key ``key``, canio/ids.py) seen at ``time_s`` (s) to its axes;
        False when no axis takes it. Never raises."""
        feeder = self.feeders.get(key)
        if feeder is None:
            return False
        feeder(msg, time_s)
        return True

    def snapshot(self, cycle: int, time_s: float) -> list[Inputs]:
        """Every axis's inputs at ``time_s`` (InputPort.snapshot), in axis order."""
        first = self.ports[0].snapshot(cycle, time_s)
        inputs = [first]
        for port, shares_supply in self._rest:
            inputs.append(port.snapshot_with_supply(cycle, time_s, first) if shares_supply
                          else port.snapshot(cycle, time_s))
        return inputs


def _feeder(first: InputPort, shared: tuple[InputPort, ...],
            alone: tuple[InputPort, ...]) -> Callable[[can.Message, float], None]:
    """What takes a frame of one message: see :attr:`ArmInputs.feeders`."""
    if not shared and not alone:
        return first.feed
    if not alone:
        return functools.partial(first.feed_shared, others=shared)

    def feed_all(msg: can.Message, time_s: float) -> None:
        if shared:
            first.feed_shared(msg, time_s, shared)
        else:
            first.feed(msg, time_s)
        for port in alone:
            port.feed(msg, time_s)

    return feed_all


@dataclass(frozen=True, slots=True)
class ArmParts:
    """One arm's cycle: per axis its parts (in the arm file's order), the arm controller, and
    the pump message's codec (a sender for the controller, a receiver for the pump)."""

    loaded: LoadedArm
    axes: tuple[CycleParts, ...]
    controller: ArmController
    pump_codec: MessageCodec
    pump_bindings: tuple[RoleBinding, ...]

    @property
    def names(self) -> tuple[str, ...]:
        return self.loaded.names

    @property
    def pump_key(self) -> int:
        """The frame key (canio/ids.py) of the LS demand message."""
        return frame_key(self.pump_codec.frame_id, self.pump_codec.is_extended_id)

    @property
    def pump_period_s(self) -> float:
        """The LS demand's cycle time (s): the DBC's, 10 ms where it gives none."""
        return self.pump_codec.cycle_time_s or DEFAULT_PUMP_PERIOD_S

    def input_routes(self) -> dict[int, tuple[int, ...]]:
        """Frame key of every input message -> the axes whose port takes it, in axis order
        (the shared supply message: every axis). The controller's drain uses it."""
        routes: dict[int, tuple[int, ...]] = {}
        for i, p in enumerate(self.axes):
            for key, (group, _codec) in p.contract.messages_by_key().items():
                if group not in OUTPUT_GROUPS:
                    routes[key] = (*routes.get(key, ()), i)
        return routes

    def input_ports(self) -> ArmInputs:
        """The axes' input ports as one (every driver's drain and snapshot go through it);
        the supply is checked, decoded and assembled once for all axes."""
        return ArmInputs([p.input_port for p in self.axes], self.input_routes())

    def currents_keys(self) -> dict[int, int]:
        """Frame key of each axis's currents message -> the axis."""
        return {p.contract.key("currents"): i for i, p in enumerate(self.axes)}

    def own_keys(self) -> frozenset[int]:
        """The controller's own frames: every axis's currents and status, the LS demand."""
        return frozenset({self.pump_key, *(
            key for p in self.axes for key, (group, _c) in p.contract.messages_by_key().items()
            if group in OUTPUT_GROUPS)})

    def pump_sender(self) -> FrameSender:
        """A new sender of the LS demand (its own alive counter); roles ``demand``, ``standby``
        in bar and 0/1."""
        return FrameSender("pump", self.pump_codec, self.pump_bindings)

    def pump_receiver(self, timeout_s: float) -> FrameReceiver:
        """A new receiver of the LS demand (the simulated pump controller's side)."""
        return FrameReceiver("pump", self.pump_codec, self.pump_bindings, timeout_s=timeout_s,
                             max_counter_jump=3, check_e2e=True)


def build_arm_parts(loaded: LoadedArm) -> ArmParts:
    """Every axis's parts on the arm DBC, the arm controller, the LS demand's codec.

    Raises ContractError (the DBC, a role, the pump message), ValveMapError or ConfigError.
    """
    axes = tuple(build_cycle_parts(axis.cfg) for axis in loaded.axes)
    arm = loaded.arm
    specs = []
    for axis, parts in zip(loaded.axes, axes, strict=True):
        cfg, ch = axis.cfg, parts.characteristic
        p_n = cfg.valves.nominal_pressure_drop_pa
        specs.append(AxisParams(
            name=axis.spec.name,
            piston_area_m2=cfg.cylinder.piston_area_m2,
            rod_area_m2=cfg.cylinder.rod_area_m2,
            margin_pa=axis.spec.metering_margin_bar * BAR_TO_PA,
            nominal_flow_m3_s=ch.flow_m3_s(ch.max_current_ma, p_n),
            nominal_drop_pa=p_n,
            weight=arm.weight_of(axis.spec.name),
        ))
    pump = arm.pump
    controller = ArmController(
        [p.controller for p in axes], specs,
        ArmParams(
            available_flow_m3_s=pump.available_flow_m3_s,
            standby_pa=pump.standby_bar * BAR_TO_PA,
            max_demand_pa=(pump.relief_bar - pump.margin_bar) * BAR_TO_PA,
            joystick_loss_stops_all=arm.joystick_loss_stops_all,
            axis_fault_stops_all=arm.axis_fault_stops_all,
        ))
    database = load_database(loaded.dbc_path)
    try:
        message = database.get_message_by_name(arm.pump_message)
    except KeyError as err:
        raise ContractError(f"{loaded.dbc_path}: no message {arm.pump_message!r} (the arm's "
                            f"pump_message, the LS demand)") from err
    codec = build_message(message)
    bindings = []
    for role, signal in zip(("demand", "standby"), DEMAND_SIGNALS, strict=True):
        try:
            bindings.append(RoleBinding(role, "pump", codec.name, codec.signal(signal)))
        except KeyError as err:
            raise ContractError(f"{loaded.dbc_path}: {arm.pump_message} has no signal "
                                f"{signal!r} (expected {', '.join(DEMAND_SIGNALS)})") from err
    return ArmParts(loaded, axes, controller, codec, tuple(bindings))
