#!/usr/bin/env bash
# Test the QGIS plugin headless (idempotent): installs QGIS (Debian's 3.22) and, beside the system
# Python that has QGIS's bindings, a small environment (.venv-qgis, system site packages) with
# pytest-qgis; builds the engine's environment (scripts/install.sh, for the dvfgeo executable)
# and the plugin ZIP, then runs tests/qgis/. Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
log() { echo "[test-qgis] $*" >&2; }

bash scripts/apt-install.sh qgis python3-qgis python3-pytest python3-venv
PYTEST_QGIS=5.0.2
if ! .venv-qgis/bin/python -c "import pytest_qgis, qgis.core" 2>/dev/null \
        || [ "$(.venv-qgis/bin/python -c 'import importlib.metadata as m; print(m.version("pytest-qgis"))' 2>/dev/null)" != "$PYTEST_QGIS" ]; then
    log "creating .venv-qgis (system Python + pytest-qgis $PYTEST_QGIS)"
    rm -rf .venv-qgis
    /usr/bin/python3 -m venv --system-site-packages .venv-qgis
    .venv-qgis/bin/pip install -q --disable-pip-version-check "pytest-qgis==$PYTEST_QGIS"
fi

bash scripts/install.sh
bash scripts/build-plugin.sh

PY=.venv-qgis/bin/python
export QT_QPA_PLATFORM=offscreen
export XDG_RUNTIME_DIR=${XDG_RUNTIME_DIR:-$(mktemp -d)}
"$PY" -c "import qgis.core" || { log "QGIS's Python bindings do not import in $PY"; exit 1; }
# pytest-qgis keeps QGIS's settings in <rootdir>/.qgis-settings: start every run from fresh ones.
rm -rf .qgis-settings
# The engine is found by the plugin in <repo>/.venv/bin/dvfgeo (or $DVFGEO_EXECUTABLE / PATH).
exec "$PY" -m pytest -q -p no:cacheprovider tests/qgis "$@"
