"""``doctor``'s verdict: from the facts it collected, is this host ready for a real bus, and if
not, what is missing. Pure: it reads the report dict, probes nothing.

*Missing* items stop ``run`` from reaching a machine (a virtual bus talks to nobody, no SocketCAN
in the kernel, the configured interface absent or down). *Warnings* weaken real-time behaviour
without stopping it (no SCHED_FIFO, no PREEMPT_RT kernel, memory not lockable, the pure-Python
build).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

#: Interfaces that never reach another process, let alone a machine.
IN_PROCESS_INTERFACES = ("virtual",)


@dataclass(frozen=True, slots=True)
class Verdict:
    """Ready for a real bus when nothing is missing; warnings are said either way."""

    missing: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    @property
    def ready(self) -> bool:
        return not self.missing

    def as_dict(self) -> dict[str, Any]:
        return {"ready_for_a_real_bus": self.ready, "missing": self.missing,
                "warnings": self.warnings}

    def lines(self) -> list[str]:
        """What doctor prints last: the verdict, then each missing item and warning."""
        head = ("verdict: ready for a real bus" if self.ready
                else f"verdict: NOT ready for a real bus ({len(self.missing)} missing)")
        if self.warnings:
            head += f"; {len(self.warnings)} warning{'s' if len(self.warnings) > 1 else ''}"
        return ([head] + [f"  missing: {item}" for item in self.missing]
                + [f"  warning: {item}" for item in self.warnings])


def _bus_missing(report: dict[str, Any]) -> list[str]:
    missing: list[str] = []
    can = report.get("can", {})
    bus = report.get("run_would_use", {}).get("bus")
    interface = bus["interface"] if bus else "socketcan"
    if interface in IN_PROCESS_INTERFACES:
        missing.append(
            f"the config's bus is {interface!r} (bus.interface): in-process only, so `run` "
            f"talks to nobody; give --interface socketcan --channel can0 (or set [bus])")
        return missing
    if interface != "socketcan":
        return missing  # remote hub, vendor interfaces: nothing the kernel can tell
    if not can.get("socketcan"):
        missing.append(f"SocketCAN: {can.get('socketcan_detail', 'not available')}")
        return missing
    interfaces = {i.get("name"): i for i in can.get("interfaces", [])}
    channel = bus["channel"] if bus else None
    if channel is not None:
        found = interfaces.get(channel)
        if found is None:
            missing.append(f"CAN interface {channel!r} (bus.channel) does not exist; "
                           f"present: {', '.join(sorted(interfaces)) or 'none'}")
        elif str(found.get("operstate", "")).lower() not in ("up", "unknown"):
            missing.append(f"CAN interface {channel!r} is {found.get('operstate')}: "
                           f"ip link set {channel} up")
    elif not interfaces:
        missing.append("no CAN interface (none of type 280 in /sys/class/net)")
    return missing


def judge(report: dict[str, Any]) -> Verdict:
    """The verdict on a ``doctor`` report (see the module docstring)."""
    warnings: list[str] = []
    if not report.get("scheduling", {}).get("sched_fifo_permitted", False):
        warnings.append("SCHED_FIFO not permitted: the loop runs at normal priority "
                        "(run as root or grant CAP_SYS_NICE / rlimit rtprio)")
    if not report.get("kernel", {}).get("preempt_rt", False):
        warnings.append("not a PREEMPT_RT kernel: deadlines are best effort "
                        "(docs/deployment.md: the industrial PC's kernel)")
    if not report.get("memory", {}).get("mlockall_likely", False):
        warnings.append("memory cannot be locked (rlimit memlock): page faults can stall cycles")
    if report.get("build", {}).get("kind") == "pure":
        warnings.append("pure-Python build: about twice the compute of the compiled one "
                        "(install with CPS_COMPILE=1, README)")
    return Verdict(_bus_missing(report), warnings)
