#!/usr/bin/env bash
# Test the QGIS plugin headless (idempotent): installs QGIS (Debian's 3.22) and pytest for the
# system Python, builds the engine's environment (scripts/install.sh, for the dvfgeo executable),
# builds the plugin ZIP, then runs tests/qgis/ with /usr/bin/python3. Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
log() { echo "[test-qgis] $*" >&2; }

bash scripts/apt-install.sh qgis python3-qgis python3-pytest

bash scripts/install.sh
bash scripts/build-plugin.sh

PY=/usr/bin/python3
export QT_QPA_PLATFORM=offscreen
export XDG_RUNTIME_DIR=${XDG_RUNTIME_DIR:-$(mktemp -d)}
"$PY" -c "import qgis.core" || { log "QGIS's Python bindings do not import in $PY"; exit 1; }
# The engine is found by the plugin in <repo>/.venv/bin/dvfgeo (or $DVFGEO_EXECUTABLE / PATH).
exec "$PY" -m pytest -q -p no:cacheprovider tests/qgis "$@"
