#!/usr/bin/env bash
# Install everything (idempotent), then run the test suite: the engine's tests in .venv, then
# the QGIS plugin's tests in Debian's headless QGIS (scripts/test-qgis.sh, which installs it).
# Extra arguments go to pytest and run only the engine's tests; DVFGEO_SKIP_QGIS=1 skips QGIS.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh
if [ $# -gt 0 ]; then
  exec .venv/bin/python -m pytest -q "$@"
fi
.venv/bin/python -m pytest -q --ignore=tests/qgis
if [ -z "${DVFGEO_SKIP_QGIS:-}" ]; then
  bash scripts/test-qgis.sh
fi
