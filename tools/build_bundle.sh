#!/usr/bin/env bash
# Build an offline bundle: a wheelhouse of cps-controller and every runtime dependency, plus
# config/, dbc/, the systemd unit, the install script and the deployment guide.
# Run on a machine with internet (and the same Python minor version and architecture as the
# industrial PC, since numpy etc. ship binary wheels):
#   tools/build_bundle.sh [OUT_DIR]            -> OUT_DIR/cps-controller-VERSION.tar.gz
# Set PYTHON to choose the interpreter (default python3). EXTRAS=bench adds python-can-remote.
# CPS_COMPILE=1 builds the project's wheel compiled (setup.py; needs gcc and the Python headers).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
out="${1:-$root/dist}"
python="${PYTHON:-python3}"
extras="${EXTRAS:-}"
version="$("$python" -c 'import tomllib,sys; print(tomllib.load(open(sys.argv[1],"rb"))["project"]["version"])' "$root/pyproject.toml")"
name="cps-controller-$version"
stage="$(mktemp -d)"
trap 'rm -rf "$stage"' EXIT
bundle="$stage/$name"
mkdir -p "$bundle/wheelhouse"
target="$root"
if [ -n "$extras" ]; then target="$root[$extras]"; fi
# pip wheel resolves and builds the project and all its dependencies into one folder.
"$python" -m pip wheel --quiet --wheel-dir "$bundle/wheelhouse" "$target"
cp -r "$root/config" "$root/dbc" "$bundle/"
mkdir -p "$bundle/docs" "$bundle/systemd"
cp "$root/docs/deployment.md" "$bundle/docs/"
cp "$root/tools/systemd/cps-controller.service" "$bundle/systemd/"
cp "$root/tools/install_bundle.sh" "$root/tools/setup_vcan.sh" "$bundle/"
"$python" -c 'import sys,platform; print(f"python {platform.python_version()} {platform.machine()}")' > "$bundle/BUILT_FOR"
(cd "$bundle/wheelhouse" && sha256sum ./*.whl > ../SHA256SUMS)
mkdir -p "$out"
tar -C "$stage" -czf "$out/$name.tar.gz" "$name"
echo "$out/$name.tar.gz"
