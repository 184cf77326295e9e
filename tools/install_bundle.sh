#!/usr/bin/env bash
# Install an offline bundle on a machine without internet (run inside the unpacked bundle):
#   tar xzf cps-controller-VERSION.tar.gz && cd cps-controller-VERSION && sudo ./install_bundle.sh
# PREFIX (default /opt/cps-controller) gets a venv from the wheelhouse only (--no-index): exactly
# the dependencies pinned in requirements.lock (tools/lock/bundle.txt, hashes checked by pip),
# then the project's own wheel (checked against SHA256SUMS), then `pip check`; the
# config and dbc folders; PREFIX/config/machine.toml is created from CONFIG (default
# config/paper_simulation.toml) if absent - beside the shipped files, so its relative dbc_file
# and map_file paths stay valid; the systemd unit is installed unless NO_SYSTEMD=1.
set -euo pipefail
case "${1:-}" in -h | --help) sed -n '2,/^set -/{/^set -/d;s/^# \{0,1\}//;p;}' "$0"; exit 0 ;; esac
here="$(cd "$(dirname "$0")" && pwd)"
prefix="${PREFIX:-/opt/cps-controller}"
python="${PYTHON:-python3}"
config="${CONFIG:-config/paper_simulation.toml}"
(cd "$here/wheelhouse" && sha256sum --quiet -c ../SHA256SUMS)
mkdir -p "$prefix"
"$python" -m venv "$prefix/venv"
pip=("$prefix/venv/bin/python" -m pip --disable-pip-version-check)
"${pip[@]}" install --quiet --no-index --find-links "$here/wheelhouse" --no-deps --require-hashes \
    -r "$here/requirements.lock"
"${pip[@]}" install --quiet --no-index --no-deps "$here"/wheelhouse/cps_controller-*.whl
# The project's requirements must all be met by the locked set (a lock older than pyproject.toml
# would leave one out): pip check names what is missing or at the wrong version.
"${pip[@]}" check
# Copy the shipped files without overwriting a machine.toml edited on site.
mkdir -p "$prefix/config"
cp -r "$here/dbc" "$here/docs" "$prefix/"
(cd "$here/config" && find . -type f ! -name machine.toml -exec cp --parents {} "$prefix/config/" \;)
machine="$prefix/config/machine.toml"
if [ ! -e "$machine" ]; then
    cp "$here/$config" "$machine"
fi
"$prefix/venv/bin/cps-controller" config check "$machine" > /dev/null
if [ "${NO_SYSTEMD:-0}" != "1" ]; then
    id -u cps >/dev/null 2>&1 || useradd --system --no-create-home --shell /usr/sbin/nologin cps
    mkdir -p /var/lib/cps-controller && chown cps:cps /var/lib/cps-controller
    install -m 0644 "$here/systemd/cps-controller.service" /etc/systemd/system/
    systemctl daemon-reload
    echo "installed; start with: systemctl enable --now cps-controller"
fi
"$prefix/venv/bin/cps-controller" doctor --config "$machine"
