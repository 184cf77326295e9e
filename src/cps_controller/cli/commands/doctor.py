"""``cps-controller doctor [--config FILE] [--json]``: what this host offers the real-time loop.

Reports facts, never changes the host (the scheduling probe reverts itself): kernel and
PREEMPT_RT, CPUs and isolated CPUs, scheduling permission, memlock limit, the PM QoS file,
SocketCAN support and CAN interfaces (type 280 in /sys/class/net) with whether they are up
(IFF_UP; a vcan's operstate stays "unknown"), their MTU (72: CAN FD frames fit) and their CAN
state and bitrate from ``ip -details -json link``. With ``--config`` it adds what ``run`` would use.
It ends with a verdict (:mod:`cps_controller.cli.verdict`): ready for a real bus, or what is
missing. Exit 0 always: a host without SocketCAN is a fact, not an error.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import socket
import subprocess
from pathlib import Path
from typing import Any

from cps_controller.cli.buildinfo import build_kind, compiled_modules
from cps_controller.cli.verdict import judge

ARPHRD_CAN = 280  # /sys/class/net/<if>/type of a CAN interface (linux/if_arp.h)
IFF_UP = 0x1  # /sys/class/net/<if>/flags: administratively up (linux/if.h)
CANFD_MTU = 72  # an interface with this MTU carries CAN FD frames (linux/can.h)


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser("doctor", help="report the host's real-time and CAN facts")
    parser.add_argument("--config", type=Path, help="also report what `run` would use")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="KEY=VALUE", help="config override (repeatable)")
    parser.add_argument("--json", action="store_true", help="print JSON")
    parser.set_defaults(func=run)


def _read(path: Path) -> str | None:
    try:
        return path.read_text(encoding="utf-8").strip()
    except OSError:
        return None


def _read_int(path: Path) -> int | None:
    """An integer sysfs file (decimal, or hex with 0x), None if missing or not a number."""
    text = _read(path)
    try:
        return None if text is None else int(text, 0)
    except ValueError:
        return None


def _limit(value: int) -> int | str:
    return "unlimited" if value == resource.RLIM_INFINITY else value


def kernel_facts(sys_root: Path = Path("/sys")) -> dict[str, Any]:
    """uname and whether the kernel is PREEMPT_RT."""
    uname = os.uname()
    realtime_flag = _read(sys_root / "kernel" / "realtime")
    return {
        "release": uname.release,
        "version": uname.version,
        "machine": uname.machine,
        "preempt_rt": realtime_flag == "1" or "PREEMPT_RT" in uname.version,
        "sys_kernel_realtime": realtime_flag,
    }


def cpu_facts(sys_root: Path = Path("/sys")) -> dict[str, Any]:
    cpu_dir = sys_root / "devices" / "system" / "cpu"
    return {
        "count": os.cpu_count(),
        "affinity": sorted(os.sched_getaffinity(0)),
        "isolated": _read(cpu_dir / "isolated") or "",
        "nohz_full": _read(cpu_dir / "nohz_full") or "",
    }


def probe_sched_fifo(priority: int) -> dict[str, Any]:
    """Try SCHED_FIFO at ``priority`` on this process and switch straight back."""
    soft, hard = resource.getrlimit(resource.RLIMIT_RTPRIO)
    facts: dict[str, Any] = {"euid": os.geteuid(), "rlimit_rtprio": [_limit(soft), _limit(hard)],
                             "probe_priority": priority}
    if priority < 1:
        facts["sched_fifo_permitted"] = None
        return facts
    previous_policy = os.sched_getscheduler(0)
    previous_param = os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as err:
        facts["sched_fifo_permitted"] = False
        facts["sched_fifo_error"] = err.strerror or str(err)
        return facts
    os.sched_setscheduler(0, previous_policy, previous_param)
    facts["sched_fifo_permitted"] = True
    return facts


def memory_facts() -> dict[str, Any]:
    from cps_controller.runtime.rtsetup import CPU_DMA_LATENCY_PATH

    soft, hard = resource.getrlimit(resource.RLIMIT_MEMLOCK)
    return {
        "rlimit_memlock": [_limit(soft), _limit(hard)],
        "mlockall_likely": soft == resource.RLIM_INFINITY or os.geteuid() == 0,
        "cpu_dma_latency": {
            "path": CPU_DMA_LATENCY_PATH,
            "exists": os.path.exists(CPU_DMA_LATENCY_PATH),
            "writable": os.access(CPU_DMA_LATENCY_PATH, os.W_OK),
        },
    }


def socketcan_supported() -> tuple[bool, str]:
    """Whether the kernel has AF_CAN (a raw CAN socket can be created)."""
    family = getattr(socket, "AF_CAN", None)
    if family is None:
        return False, "Python built without AF_CAN"
    try:
        sock = socket.socket(family, socket.SOCK_RAW, getattr(socket, "CAN_RAW", 1))
    except OSError as err:
        return False, f"{err.strerror or err} (no SocketCAN in this kernel)"
    sock.close()
    return True, "AF_CAN available"


def ip_link_details() -> list[dict[str, Any]] | None:
    """``ip -details -json link`` parsed, or None if iproute2 is missing or fails."""
    ip = shutil.which("ip")
    if ip is None:
        return None
    try:
        done = subprocess.run([ip, "-details", "-json", "link"], capture_output=True,
                              text=True, timeout=5, check=False)
        data = json.loads(done.stdout) if done.returncode == 0 else None
    except (OSError, subprocess.SubprocessError, ValueError):
        return None
    return data if isinstance(data, list) else None


def can_interfaces(sys_root: Path = Path("/sys"),
                   links: list[dict[str, Any]] | None = None) -> list[dict[str, Any]]:
    """CAN interfaces (type 280): operstate, up (IFF_UP), MTU and whether it takes CAN FD, and
    CAN state and bitrate where ``ip`` says. A value sysfs does not give is None."""
    net = sys_root / "class" / "net"
    by_name = {str(link.get("ifname")): link for link in links or []}
    found: list[dict[str, Any]] = []
    try:
        names = sorted(entry.name for entry in net.iterdir())
    except OSError:
        return found
    for name in names:
        if _read(net / name / "type") != str(ARPHRD_CAN):
            continue
        info: dict[str, Any] = {"name": name, "operstate": _read(net / name / "operstate")}
        flags = _read_int(net / name / "flags")
        mtu = _read_int(net / name / "mtu")
        info["up"] = None if flags is None else bool(flags & IFF_UP)
        info["mtu"] = mtu
        info["fd_capable"] = None if mtu is None else mtu >= CANFD_MTU
        linkinfo = by_name.get(name, {}).get("linkinfo", {})
        info["kind"] = linkinfo.get("info_kind")
        data = linkinfo.get("info_data", {}) or {}
        info["can_state"] = data.get("state")
        info["bitrate"] = (data.get("bittiming") or {}).get("bitrate")
        found.append(info)
    return found


def would_use(config: Path, overrides: list[str]) -> dict[str, Any]:
    """What ``run --config`` would configure (no bus is opened)."""
    from cps_controller.config import load_config
    from cps_controller.runtime.build import LoopSettings

    cfg = load_config(config, overrides)
    settings = LoopSettings.from_config(cfg)
    return {
        "config": str(config),
        "bus": {"interface": cfg.bus.interface, "channel": cfg.bus.channel,
                "bitrate": cfg.bus.bitrate, "reopen_delay_ms": cfg.bus.reopen_delay_ms},
        "period_us": settings.period_ns / 1e3,
        "spin_margin_us": settings.spin_margin_ns / 1e3,
        "warm_up_us": settings.warm_up_lead_ns / 1e3,
        "late_tolerance_us": settings.late_tolerance_ns / 1e3,
        "safe_after_overruns": settings.safe_after_overruns,
        "sched_fifo_priority": cfg.runtime.sched_fifo_priority,
        "cpu_affinity": list(cfg.runtime.cpu_affinity),
        "lock_memory": cfg.runtime.lock_memory,
        "status_period_ms": cfg.can.status_period_ms,
        "stats_interval_s": cfg.runtime.stats_interval_s,
    }


def collect(config: Path | None = None, overrides: list[str] | None = None) -> dict[str, Any]:
    """Every fact doctor reports, as one JSON-able dict."""
    priority = 80
    report: dict[str, Any] = {}
    if config is not None:
        report["run_would_use"] = would_use(config, overrides or [])
        priority = report["run_would_use"]["sched_fifo_priority"]
    supported, detail = socketcan_supported()
    report["build"] = {"kind": build_kind(), "compiled_modules": compiled_modules()}
    report["kernel"] = kernel_facts()
    report["cpus"] = cpu_facts()
    report["scheduling"] = probe_sched_fifo(priority)
    report["memory"] = memory_facts()
    report["can"] = {
        "socketcan": supported,
        "socketcan_detail": detail,
        "interfaces": can_interfaces(links=ip_link_details()),
    }
    return report


def _print_tree(data: dict[str, Any], indent: str = "") -> None:
    for key, value in data.items():
        if isinstance(value, dict):
            print(f"{indent}{key}:")
            _print_tree(value, indent + "  ")
        else:
            print(f"{indent}{key}: {value}")


def run(args: argparse.Namespace) -> int:
    report = collect(args.config, args.overrides)
    verdict = judge(report)
    if args.json:
        print(json.dumps({**report, "verdict": verdict.as_dict()}, indent=2))
        return 0
    _print_tree(report)
    if not report["can"]["socketcan"]:
        print("hint: no SocketCAN here; across processes use `cps-controller hub` "
              "and --interface remote --channel ws://127.0.0.1:PORT/")
    print("\n".join(verdict.lines()))
    return 0
