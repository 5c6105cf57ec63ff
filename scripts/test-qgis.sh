#!/usr/bin/env bash
# Test the QGIS plugin headless (idempotent): installs QGIS (Debian's 3.22) and pytest for the
# system Python, builds the engine's environment (scripts/install.sh, for the dvfgeo executable),
# builds the plugin ZIP, then runs tests/qgis/ with /usr/bin/python3. Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
log() { echo "[test-qgis] $*" >&2; }

APT_PACKAGES=(qgis python3-qgis python3-pytest)
missing=()
for p in "${APT_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  log "apt-get install ${missing[*]}"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}" >/dev/null
fi

bash scripts/install.sh
bash scripts/build-plugin.sh

PY=/usr/bin/python3
export QT_QPA_PLATFORM=offscreen
export XDG_RUNTIME_DIR=${XDG_RUNTIME_DIR:-$(mktemp -d)}
"$PY" -c "import qgis.core" || { log "QGIS's Python bindings do not import in $PY"; exit 1; }
# The engine is found by the plugin in <repo>/.venv/bin/dvfgeo (or $DVFGEO_EXECUTABLE / PATH).
exec "$PY" -m pytest -q -p no:cacheprovider tests/qgis "$@"
