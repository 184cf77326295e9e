#!/usr/bin/env bash
# Regenerate the hash-pinned locks of the offline bundle (docs/deployment.md, "The lock"):
#   tools/lock/bundle.txt  every runtime dependency and the bench extra (python-can-remote):
#                          the wheelhouse of tools/build_bundle.sh, what install_bundle.sh installs
#   tools/lock/build.txt   what builds the project's own wheel (setuptools, wheel; mypy and the
#                          runtime dependencies for CPS_COMPILE=1), same pins as bundle.txt
# Needs PyPI and pip-tools (LOCK_COMPILER, default pip-compile on PATH), run with the Python the
# industrial PC has (3.11): markers and numpy's versions depend on it. Add --upgrade to move
# every pin to the newest release the version ranges in pyproject.toml allow; without it the
# pins stay and only what pyproject.toml no longer allows changes.
set -euo pipefail
case "${1:-}" in -h | --help) sed -n '2,/^set -/{/^set -/d;s/^# \{0,1\}//;p;}' "$0"; exit 0 ;; esac
root="$(cd "$(dirname "$0")/.." && pwd)"
compile="${LOCK_COMPILER:-pip-compile}"  # not PIP_*: pip reads those as its options
cd "$root"
export CUSTOM_COMPILE_COMMAND="tools/lock.sh"
common=(--quiet --generate-hashes --allow-unsafe --strip-extras --no-emit-index-url
        --no-emit-find-links --no-emit-trusted-host --newline lf)
"$compile" "${common[@]}" "$@" --extra bench --output-file tools/lock/bundle.txt pyproject.toml
# The compiled build's backend asks for mypy and the runtime dependencies (tools/buildsys).
CPS_COMPILE=1 "$compile" "${common[@]}" "$@" --build-deps-for wheel --only-build-deps \
    --constraint tools/lock/bundle.txt --output-file tools/lock/build.txt pyproject.toml
