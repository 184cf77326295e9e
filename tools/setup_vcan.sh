#!/usr/bin/env bash
# Bench set-up: load the vcan module, add and raise a virtual CAN interface (default vcan0).
# Needs root (or CAP_NET_ADMIN) and a kernel with SocketCAN. Where the kernel has no SocketCAN
# (these CI VMs), use `cps-controller hub` and --interface remote instead (README).
# Usage: sudo tools/setup_vcan.sh [NAME]
set -euo pipefail
case "${1:-}" in -h | --help) sed -n '2,/^set -/{/^set -/d;s/^# \{0,1\}//;p;}' "$0"; exit 0 ;; esac
name="${1:-vcan0}"
if ! modprobe vcan 2>/dev/null && ! grep -qw vcan /proc/modules 2>/dev/null; then
    echo "setup_vcan: cannot load the vcan module (no SocketCAN in this kernel?);" \
         "use 'cps-controller hub' with --interface remote instead" >&2
    exit 1
fi
if ! ip link show "$name" >/dev/null 2>&1; then
    ip link add dev "$name" type vcan
fi
# A virtual bus has no bitrate; a longer tx queue absorbs bursts of the 1.5 ms frames.
ip link set "$name" txqueuelen 1000
ip link set up "$name"
ip -details link show "$name"
