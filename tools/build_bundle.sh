#!/usr/bin/env bash
# Build an offline bundle: a wheelhouse of cps-controller and every dependency pinned in
# tools/lock/bundle.txt (runtime and the bench extra), plus config/, dbc/, the systemd unit,
# the install script, the lock and the deployment guide.
# Run on a machine with PyPI (and the same Python minor version and architecture as the
# industrial PC, since numpy etc. ship binary wheels):
#   tools/build_bundle.sh [OUT_DIR]            -> OUT_DIR/cps-controller-VERSION.tar.gz
# Set PYTHON to choose the interpreter (default python3). CPS_COMPILE=1 builds the project's
# wheel compiled (setup.py; needs gcc and the Python headers).
#
# Reproducible: two builds of the same tree with the same Python give the same bytes
# (tests/test_bundle.py). Dependencies are the locked files themselves, hashes checked, binary
# wheels only; the project's wheel is built from a clean copy of the source in a venv of the
# build tools locked in tools/lock/build.txt; every timestamp is SOURCE_DATE_EPOCH (default: the
# last commit's time), and tar/gzip record no order, owner, time or name of their own.
# Regenerate the locks with tools/lock.sh (docs/deployment.md, "The lock").
set -euo pipefail
case "${1:-}" in -h | --help) sed -n '2,/^set -/{/^set -/d;s/^# \{0,1\}//;p;}' "$0"; exit 0 ;; esac
root="$(cd "$(dirname "$0")/.." && pwd)"
out="${1:-$root/dist}"
python="${PYTHON:-python3}"
lock="$root/tools/lock/bundle.txt"
build_lock="$root/tools/lock/build.txt"
case "${EXTRAS:-}" in
    "" | bench) ;;  # the lock always carries the bench extra
    *) echo "build_bundle.sh: EXTRAS=$EXTRAS: the bundle holds exactly tools/lock/bundle.txt" \
            "(runtime and bench); add an extra to tools/lock.sh and regenerate the lock" >&2
       exit 2 ;;
esac
version="$("$python" -c 'import tomllib,sys; print(tomllib.load(open(sys.argv[1],"rb"))["project"]["version"])' "$root/pyproject.toml")"
name="cps-controller-$version"
if [ -z "${SOURCE_DATE_EPOCH:-}" ]; then
    SOURCE_DATE_EPOCH="$(git -C "$root" log -1 --format=%ct 2>/dev/null || echo 315532800)"
fi
export SOURCE_DATE_EPOCH  # read by the wheel builder for every zip entry's time
export LC_ALL=C           # one sort order for every listing below
stage="$(mktemp -d)"
trap 'rm -rf "$stage"' EXIT
bundle="$stage/$name"
mkdir -p "$bundle/wheelhouse"

# 1. Dependencies: exactly the locked files, hashes checked by pip. Binary wheels only: a wheel
#    built here from an sdist would carry this machine's build, not a fixed file.
"$python" -m pip download --quiet --no-deps --only-binary=:all: --require-hashes \
    --dest "$bundle/wheelhouse" -r "$lock"

# 2. The project's wheel, from a clean copy of the source: a build/ or *.egg-info left in the
#    tree by an earlier build would otherwise end up in the wheel. Built without isolation in a
#    venv of the locked build tools (isolation would take the newest setuptools of the day).
src="$stage/src"
mkdir -p "$src"
tar -C "$root" --exclude=__pycache__ --exclude='*.egg-info' --exclude='*.so' -cf - \
    pyproject.toml setup.py README.md src tools/buildsys dbc config | tar -C "$src" -xf -
"$python" -m venv "$stage/build-venv"
if [ "${CPS_COMPILE:-0}" = "1" ]; then
    cp "$build_lock" "$stage/build-requirements.txt"
else
    # A pure build needs only setuptools and wheel (with its packaging): their entries.
    awk '/^[^ #]/ { split($1, pin, "=="); keep = (pin[1] ~ /^(setuptools|wheel|packaging)$/) }
         keep && !/^ *#/' "$build_lock" > "$stage/build-requirements.txt"
fi
"$stage/build-venv/bin/python" -m pip install --quiet --no-deps --require-hashes \
    -r "$stage/build-requirements.txt"
# The compiled build's objects name their source and header files (the copy, and mypyc's
# runtime in the build venv): map the random stage path to a fixed one.
export CFLAGS="${CFLAGS:-} -ffile-prefix-map=$stage=/cps-build"
(cd "$src" && "$stage/build-venv/bin/python" -m pip wheel --quiet --no-deps --no-index \
    --no-build-isolation --wheel-dir "$bundle/wheelhouse" .)

# 3. The rest of the bundle.
cp -r "$root/config" "$root/dbc" "$bundle/"
mkdir -p "$bundle/docs" "$bundle/systemd"
cp "$root/docs/deployment.md" "$bundle/docs/"
cp "$root/tools/systemd/cps-controller.service" "$bundle/systemd/"
cp "$root/tools/install_bundle.sh" "$root/tools/setup_vcan.sh" "$bundle/"
cp "$lock" "$bundle/requirements.lock"
"$python" -c 'import sys,platform; print(f"python {platform.python_version()} {platform.machine()}")' > "$bundle/BUILT_FOR"
(cd "$bundle/wheelhouse" && sha256sum ./*.whl > ../SHA256SUMS)

# 4. A deterministic archive: fixed modes and times, names sorted, no owner, gzip without the
#    file name and time it would otherwise record.
find "$bundle" -type d -exec chmod 0755 {} +
find "$bundle" -type f -exec chmod 0644 {} +
chmod 0755 "$bundle/install_bundle.sh" "$bundle/setup_vcan.sh"
mkdir -p "$out"
tar -C "$stage" --sort=name --format=gnu --mtime="@$SOURCE_DATE_EPOCH" --owner=0 --group=0 \
    --numeric-owner -cf - "$name" | gzip -9 -n > "$out/$name.tar.gz"
echo "$out/$name.tar.gz"
