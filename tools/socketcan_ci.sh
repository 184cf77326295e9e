#!/usr/bin/env bash
# CI stage: the socketcan suite (the tests marked socketcan) on a kernel CAN stack. These
# machines' kernel has no AF_CAN, so the suite runs in the emulated vcan guest of
# ../shared/vcan-vm (VCAN_VM_DIR points elsewhere), and alongside it doctor's test once more
# in the PREEMPT_RT guest. The guest's packages are installed first (install-deps, as root): if they
# cannot be had the stage fails, it never skips. In the guest a missing prerequisite (AF_CAN,
# vcan0, can-utils) fails the suite (CPS_SOCKETCAN_REQUIRED=1) and a skipped test fails the
# stage. The guest runs the suite from a venv of its own, .venv-socketcan (made here when
# missing or older than pyproject.toml): the package and pytest, without the test extra's
# asammdf, which python-can imports whenever it is installed (with pandas: about 500 modules,
# more than half of every process start, and starts over the guest's 9p file system took
# minutes). The processes' logs stay in .vcan-vm/socketcan-logs/. Prints one JSON line: tests
# run, seconds per guest and the host's load.
#
# Usage: tools/socketcan_ci.sh [--no-install] [PYTEST ARGS...]
#   --no-install   the guest's packages are already there (a developer's second run)
case "${1:-}" in -h | --help) sed -n '2,/^$/{/^#/!d;s/^# \{0,1\}//;p;}' "$0"; exit 0 ;; esac
set -euo pipefail
cd "$(dirname "$0")/.."
repo=$PWD
vm_dir=${VCAN_VM_DIR:-$(cd "$repo/.." && pwd)/shared/vcan-vm}
install=1
if [ "${1:-}" = "--no-install" ]; then install=0; shift; fi
fail() { echo "socketcan stage FAILED: $*" >&2; exit 1; }

[ -x "$vm_dir/run-in-vcan-vm" ] || fail "no $vm_dir/run-in-vcan-vm (set VCAN_VM_DIR)"
venv=$repo/.venv-socketcan
if [ ! -x "$venv/bin/cps-controller" ] || [ pyproject.toml -nt "$venv/.installed" ]; then
  rm -rf "$venv"
  { python3 -m venv "$venv" && "$venv/bin/pip" install -q -e . pytest; } >/dev/null ||
    fail "cannot make $venv (python3 -m venv $venv && $venv/bin/pip install -e . pytest)"
  touch "$venv/.installed"
fi
"$venv/bin/python" -c 'import importlib.util, sys; sys.exit(importlib.util.find_spec("asammdf") is not None)' ||
  fail "$venv has asammdf: every process in the guest would import it (remove it from $venv)"
py=$venv/bin/python
if [ $install = 1 ]; then
  "$vm_dir/install-deps" >/dev/null || fail "install-deps could not install: $("$vm_dir/install-deps" --print)"
  "$vm_dir/install-deps" rt >/dev/null || fail "install-deps rt could not install: $("$vm_dir/install-deps" --print rt)"
fi

# run-in-vcan-vm takes the newest /lib/modules entry ending in "-amd64" for its standard guest,
# and "-rt-amd64" ends so too: once the RT kernel is installed the standard guest boots it.
# Until the shared tool matches the flavour exactly, the standard guest runs a copy whose
# pattern does (nothing else differs). The check finds nothing to change once it is fixed.
standard_vm=$vm_dir/run-in-vcan-vm
picked=$(ls /lib/modules 2>/dev/null | grep -E -- "-amd64\$" | sort -V | tail -1 || true)
if [ "${picked%-rt-amd64}" != "$picked" ] && grep -qF -- '| grep -E -- "-${flavour}\$" |' "$standard_vm"; then
  mkdir -p .vcan-vm
  standard_vm=$repo/.vcan-vm/run-in-vcan-vm-standard
  VM_DIR="$vm_dir" "$py" - "$vm_dir/run-in-vcan-vm" "$standard_vm" <<'PY'
import os, sys
text = open(sys.argv[1]).read()
text = text.replace('| grep -E -- "-${flavour}\\$" |', '| grep -E -- "^[0-9.]+-[0-9]+-${flavour}\\$" |')
text = text.replace('here=$(cd "$(dirname "$0")" && pwd)', f'here={os.environ["VM_DIR"]}')
open(sys.argv[2], "w").write(text)
PY
  chmod +x "$standard_vm"
fi

# Count the junit report's tests; fail on any failure, error or skip.
check_junit() {
  "$py" - "$1" "$2" <<'PY'
import sys, xml.etree.ElementTree as ET
path, label = sys.argv[1], sys.argv[2]
try:
    root = ET.parse(path).getroot()
except (OSError, ET.ParseError) as err:
    sys.exit(f"socketcan stage FAILED: {label}: no junit report ({err})")
suite = root if root.tag == "testsuite" else root.find("testsuite")
n = {k: int(suite.get(k, 0)) for k in ("tests", "failures", "errors", "skipped")}
if n["tests"] == 0 or n["failures"] or n["errors"] or n["skipped"]:
    sys.exit(f"socketcan stage FAILED: {label}: {n} (no test may fail, error or skip)")
print(n["tests"])
PY
}

# Only the files that use the marker are collected: in the guest every import is slow.
mapfile -t marked < <(grep -rlE --include='*.py' 'mark\.socketcan' tests | sort)
[ ${#marked[@]} -gt 0 ] || fail "no test file uses the socketcan marker"
if [ $# -gt 0 ]; then targets=("$@"); else targets=("${marked[@]}"); fi
logs=$repo/.vcan-vm/socketcan-logs
rm -rf "$logs" .vcan-vm/rt-guest; mkdir -p "$logs"
pytest_in_guest=("$py" -m pytest -p no:cacheprovider -p no:hypothesispytest
  -m socketcan --durations=0 --rootdir "$repo" -c "$repo/pyproject.toml")
# doctor's check in the PREEMPT_RT guest runs alongside the standard guest. run-in-vcan-vm
# keeps its scratch in the current directory, so that guest gets a directory of its own; it
# sees the checkout read-only (the host's root), which is all the check needs.
rt_dir=$repo/.vcan-vm/rt-guest
mkdir -p "$rt_dir"
stamp() { date +%s.%N; }
load_at_start=$(cut -d' ' -f1-3 /proc/loadavg)
start=$(stamp)
(
  cd "$rt_dir"
  "$vm_dir/run-in-vcan-vm" --rt --timeout 900 -- env CPS_SOCKETCAN_REQUIRED=1 \
    CPS_SOCKETCAN_KERNEL=rt CPS_SOCKETCAN_LOG_DIR="$rt_dir/logs" "${pytest_in_guest[@]}" \
    --junitxml="$rt_dir/junit.xml" "$repo/tests/socketcan/test_socketcan_doctor.py" \
    > "$logs/rt-pytest.txt" 2>&1
  echo $? > "$rt_dir/rc"
  stamp > "$rt_dir/end"
) &
rt_pid=$!
set +e
"$standard_vm" --timeout 900 -- env CPS_SOCKETCAN_REQUIRED=1 CPS_SOCKETCAN_KERNEL=standard \
  CPS_SOCKETCAN_LOG_DIR="$logs/standard" "${pytest_in_guest[@]}" \
  --junitxml=.vcan-vm/socketcan-standard.xml "${targets[@]}"
rc_standard=$?
standard_end=$(stamp)
cp .vcan-vm/out "$logs/standard-pytest.txt" 2>/dev/null
wait $rt_pid
set -e
end=$(stamp)
rc_rt=$(cat "$rt_dir/rc" 2>/dev/null || echo 125)
cp -r "$rt_dir/logs" "$logs/rt" 2>/dev/null || true
echo "--- PREEMPT_RT guest (doctor) ---"; cat "$logs/rt-pytest.txt"
[ "$rc_standard" = 0 ] || fail "standard guest: exit $rc_standard (logs: $logs/standard)"
[ "$rc_rt" = 0 ] || fail "PREEMPT_RT guest: exit $rc_rt (logs: $logs/rt-pytest.txt, $logs/rt)"
tests_standard=$(check_junit .vcan-vm/socketcan-standard.xml "standard guest")
tests_rt=$(check_junit "$rt_dir/junit.xml" "PREEMPT_RT guest")
# The host's load average (1, 5, 15 min) at start and end: the guests' seconds depend on it.
"$py" - "$tests_standard" "$tests_rt" "$start" "$standard_end" "$(cat "$rt_dir/end")" \
  "$end" "$load_at_start" "$(cut -d' ' -f1-3 /proc/loadavg)" "$logs/standard/lone/flood.json" <<'PY'
import json, sys
t = [float(x) for x in sys.argv[3:7]]
try:
    flood = json.load(open(sys.argv[9]))
except (OSError, ValueError):
    flood = None  # the flood test did not run (a PYTEST ARGS selection)
print(json.dumps({
    "stage": "socketcan", "tests_standard_guest": int(sys.argv[1]),
    "tests_rt_guest": int(sys.argv[2]), "standard_guest_s": round(t[1] - t[0], 1),
    "rt_guest_s": round(t[2] - t[0], 1), "guest_stage_s": round(t[3] - t[0], 1),
    "host_load_at_start": [float(x) for x in sys.argv[7].split()],
    "host_load_at_end": [float(x) for x in sys.argv[8].split()],
    "host_cpus": __import__("os").cpu_count(), "flood": flood}))
PY
